"""Policy observation s_k and action a_k encoding (paper §III-B and Table I, docs/policies.md §Encoding).

numpy only: the recorder, the policy system and the stitcher use this module without torch.

Signals are named like the dataset columns and the diagram ports (quaternions are wxyz,
poses are in the world frame, times in seconds):

    left_hand.pose_command, right_hand.pose_command   (..., 7)  [x, y, z, qw, qx, qy, qz]
    right_hand.contact_command                        (...,) or (..., 1)  c ∈ {0, 1}
    right_hand.tau                                    (...,) or (..., 1)  s since last switch
    tag_<id>.pose                                     (..., 7)  latest detected tag pose
    tag_<id>.tau                                      (...,) or (..., 1)  s since last detection

State s_k, 20 + 10 × #tags numbers (order of `state_names`):

    per effector (left_hand, right_hand):   position (3), 6-D rotation (6)
    per contact effector (right_hand):      c (1), τ_eff clamped to [0, 20] (1)
    per tag (in the order of tag_ids):      position (3), 6-D rotation (6), τ_tag clamped (1)

The 6-D rotation is the first two columns of the rotation matrix, column after column
([R00, R10, R20, R01, R11, R21]; Zhou et al. 2019): continuous, unlike quaternions (q ~ -q)
or Euler angles, which is why the paper feeds it to the network.

Action a_k, shape (HORIZON=32, 13): step j is the command STRIDE × j frames (0.2 s × j at
100 Hz) after the current frame, 6.4 s in all. Per step:

    per effector: position difference p_future − p_current (3, world frame),
                  axis-angle of R_current^T R_future (3, in the current command's frame)
    per contact effector: γ = the future contact command (1, 0/1 in the data; the
                  network's continuous output goes through policies/stitching.py's
                  ContactHysteresis)

so step 0 is zero for the poses ("trajectories start at zero"). Beyond the end of an
episode the last frame is repeated (the robot holds its final command).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from common import signals
from common.errors import UserError

EFFECTORS = signals.HANDS                 # the effectors a policy drives
CONTACT_EFFECTORS = signals.SUPPORT_HANDS
FPS = 100                 # recording and high-level control rate
HORIZON = 32              # predicted steps
STRIDE = 20               # frames between two predicted steps: 100 Hz → 5 Hz
STEP_DT = STRIDE / FPS    # 0.2 s
TAU_MAX = 20.0            # clamp of τ_eff and τ_tag (paper: a "large upper bound")

POSE_DIM = 7
EFFECTOR_STATE_DIM = 9    # position 3 + 6-D rotation
CONTACT_STATE_DIM = 2     # c, τ_eff
TAG_STATE_DIM = 10        # position 3 + 6-D rotation + τ_tag
STATE_BASE_DIM = EFFECTOR_STATE_DIM * len(EFFECTORS) + CONTACT_STATE_DIM * len(CONTACT_EFFECTORS)
ACTION_DIM = 6 * len(EFFECTORS) + len(CONTACT_EFFECTORS)   # 13


# ----------------------------------------------------------------------------- names
def pose_column(effector: str) -> str:
    return signals.pose_command(effector)


def contact_column(effector: str) -> str:
    return signals.contact_command(effector)


def tau_column(effector: str) -> str:
    return signals.tau(effector)


def tag_pose_column(tag_id: int) -> str:
    return signals.tag_pose(int(tag_id))


def tag_tau_column(tag_id: int) -> str:
    return signals.tag_tau(int(tag_id))


def state_dim(n_tags: int) -> int:
    """20 + 10 × n_tags (paper Table I)."""
    return STATE_BASE_DIM + TAG_STATE_DIM * int(n_tags)


def n_tags_from_state_dim(dim: int) -> int:
    n, rest = divmod(int(dim) - STATE_BASE_DIM, TAG_STATE_DIM)
    if n < 0 or rest:
        raise UserError(f"state of dimension {dim}: expected 20 + 10 × #tags numbers")
    return n


def state_names(tag_ids: Sequence[int]) -> list[str]:
    """One name per state number, e.g. 'right_hand.rot6d.3', 'tag_0.tau'."""
    names = []
    for eff in EFFECTORS:
        names += [f"{eff}.{a}" for a in ("x", "y", "z")]
        names += [f"{eff}.rot6d.{i}" for i in range(6)]
    for eff in CONTACT_EFFECTORS:
        names += [f"{eff}.contact", signals.tau(eff)]
    for tid in tag_ids:
        names += [f"tag_{tid}.{a}" for a in ("x", "y", "z")]
        names += [f"tag_{tid}.rot6d.{i}" for i in range(6)]
        names.append(signals.tag_tau(tid))
    return names


def action_names() -> list[str]:
    """Names of the 13 numbers of one action step."""
    names = []
    for eff in EFFECTORS:
        names += [f"{eff}.d{a}" for a in ("x", "y", "z")]
        names += [f"{eff}.rotvec.{a}" for a in ("x", "y", "z")]
    names += [f"{eff}.gamma" for eff in CONTACT_EFFECTORS]
    return names


def state_layout(n_tags: int) -> dict[str, np.ndarray]:
    """Index arrays of the state's kinds of numbers (used for normalisation and augmentation)."""
    idx = np.arange(state_dim(n_tags))
    pos, rot, contact, tau_eff = [], [], [], []
    o = 0
    for _ in EFFECTORS:
        pos += list(idx[o:o + 3]); rot += list(idx[o + 3:o + 9]); o += 9
    for _ in CONTACT_EFFECTORS:
        contact.append(o); tau_eff.append(o + 1); o += 2
    tag_pos, tag_rot, tag_tau = [], [], []
    for _ in range(n_tags):
        tag_pos += list(idx[o:o + 3]); tag_rot += list(idx[o + 3:o + 9]); tag_tau.append(o + 9)
        o += 10
    as_idx = lambda v: np.asarray(v, dtype=np.int64)  # noqa: E731
    return {"effector_position": as_idx(pos), "effector_rot6d": as_idx(rot),
            "contact": as_idx(contact), "tau_eff": as_idx(tau_eff),
            "tag_position": as_idx(tag_pos), "tag_rot6d": as_idx(tag_rot),
            "tag_tau": as_idx(tag_tau)}


# ----------------------------------------------------------------------------- rotations
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz quaternions (normalised here) → (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices → (..., 4) unit wxyz quaternions with w ≥ 0.

    Shepperd's method: build the quaternion from the largest of w², x², y², z², which keeps
    it accurate near 180° where the trace-only formula loses all precision.
    """
    r = np.asarray(r, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    cands = np.stack([
        np.stack([1 + m00 + m11 + m22, r[..., 2, 1] - r[..., 1, 2],
                  r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1),
        np.stack([r[..., 2, 1] - r[..., 1, 2], 1 + m00 - m11 - m22,
                  r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], -1),
        np.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0],
                  1 - m00 + m11 - m22, r[..., 1, 2] + r[..., 2, 1]], -1),
        np.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0],
                  r[..., 1, 2] + r[..., 2, 1], 1 - m00 - m11 + m22], -1),
    ], -2)                                                  # (..., 4 candidates, 4)
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def rot6d_from_matrix(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) → (..., 6): first column then second column."""
    r = np.asarray(r)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def matrix_from_rot6d(d6: np.ndarray) -> np.ndarray:
    """(..., 6) → (..., 3, 3) by Gram–Schmidt (exact inverse of rot6d_from_matrix)."""
    d6 = np.asarray(d6, dtype=np.float64)
    a1, a2 = d6[..., :3], d6[..., 3:6]
    with np.errstate(invalid="ignore", divide="ignore"):
        b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
        b2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
        b2 = b2 / np.linalg.norm(b2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def rotvec_from_matrix(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) → (..., 3) axis-angle (log map), angle in [0, π].

    Through the quaternion: θ = 2 atan2(|v|, w) is accurate at every angle, and
    θ/|v| → 2/w as |v| → 0 avoids the 0/0 at identity.
    """
    q = matrix_to_quat(r)
    w, v = q[..., :1], q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    small = s < 1e-8
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(small, 2.0 / np.where(w == 0, 1.0, w), 2.0 * np.arctan2(s, w) / np.where(small, 1.0, s))
    return v * k


def matrix_from_rotvec(rv: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle → (..., 3, 3) (exp map, through the quaternion)."""
    rv = np.asarray(rv, dtype=np.float64)
    th = np.linalg.norm(rv, axis=-1, keepdims=True)
    small = th < 1e-8
    # sin(θ/2)/θ with its Taylor limit 1/2 − θ²/48 near zero.
    k = np.where(small, 0.5 - th * th / 48.0, np.sin(th / 2) / np.where(small, 1.0, th))
    q = np.concatenate([np.cos(th / 2), rv * k], axis=-1)
    return quat_to_matrix(q)


# ----------------------------------------------------------------------------- state
def _scalar(x, name: str) -> np.ndarray:
    """Accept (...,) or (..., 1) for one-number signals; return (...,)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim >= 1 and a.shape[-1] == 1:
        a = a[..., 0]
    return a


def _pose(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-1:] != (POSE_DIM,):
        raise UserError(f"signal '{name}' of shape {a.shape}: expected (..., 7) "
                        "[x, y, z, qw, qx, qy, qz]")
    return a


def _get(signals: Mapping, name: str):
    try:
        return signals[name]
    except KeyError:
        raise UserError(f"signal '{name}' missing: the policy state needs it") from None


def encode_pose(pose: np.ndarray) -> np.ndarray:
    """(..., 7) pose → (..., 9): position + 6-D rotation."""
    return np.concatenate([pose[..., :3], rot6d_from_matrix(quat_to_matrix(pose[..., 3:]))], -1)


def encode_state(signals: Mapping[str, np.ndarray], *, tag_ids: Sequence[int]) -> np.ndarray:
    """Encode s_k from named signals (one frame, shapes (7,)/(1,)/(), or T frames, (T, ...)).

    Returns float64 (..., 20 + 10 × len(tag_ids)). τ are clamped to [0, 20]. Non-finite
    inputs give non-finite outputs (the policy refuses them with a clear error).
    """
    parts = []
    for eff in EFFECTORS:
        parts.append(encode_pose(_pose(_get(signals, pose_column(eff)), pose_column(eff))))
    for eff in CONTACT_EFFECTORS:
        c = _scalar(_get(signals, contact_column(eff)), contact_column(eff))
        tau = np.clip(_scalar(_get(signals, tau_column(eff)), tau_column(eff)), 0.0, TAU_MAX)
        parts += [c[..., None], tau[..., None]]
    for tid in tag_ids:
        parts.append(encode_pose(_pose(_get(signals, tag_pose_column(tid)), tag_pose_column(tid))))
        tau = np.clip(_scalar(_get(signals, tag_tau_column(tid)), tag_tau_column(tid)), 0.0, TAU_MAX)
        parts.append(tau[..., None])
    shapes = {p.shape[:-1] for p in parts}
    if len(shapes) != 1:
        raise UserError(f"policy signals with different leading shapes {sorted(shapes)}: "
                        "expected one frame or the same number of frames for every signal")
    return np.concatenate(parts, axis=-1)


def _decode_pose(x9: np.ndarray) -> np.ndarray:
    return np.concatenate([x9[..., :3], matrix_to_quat(matrix_from_rot6d(x9[..., 3:9]))], -1)


def decode_state(state: np.ndarray, *, tag_ids: Sequence[int]) -> dict[str, np.ndarray]:
    """Inverse of encode_state (τ come back clamped; quaternions with w ≥ 0)."""
    s = np.asarray(state, dtype=np.float64)
    if s.shape[-1] != state_dim(len(tag_ids)):
        raise UserError(f"state of dimension {s.shape[-1]}: expected {state_dim(len(tag_ids))} "
                        f"for {len(tag_ids)} tag(s)")
    out, o = {}, 0
    for eff in EFFECTORS:
        out[pose_column(eff)] = _decode_pose(s[..., o:o + 9]); o += 9
    for eff in CONTACT_EFFECTORS:
        out[contact_column(eff)] = s[..., o].copy(); out[tau_column(eff)] = s[..., o + 1].copy()
        o += 2
    for tid in tag_ids:
        out[tag_pose_column(tid)] = _decode_pose(s[..., o:o + 9])
        out[tag_tau_column(tid)] = s[..., o + 9].copy(); o += 10
    return out


# ----------------------------------------------------------------------------- action
def chunk_indices(length: int, *, horizon: int = HORIZON, stride: int = STRIDE) -> np.ndarray:
    """(length, horizon) frame indices k + stride × j, padded with the last frame."""
    k = np.arange(length)[:, None] + stride * np.arange(horizon)[None, :]
    return np.minimum(k, length - 1)


def relative_actions(cur_pos: np.ndarray, cur_rot: np.ndarray, fut_pos: np.ndarray,
                     fut_rot: np.ndarray, fut_contact: np.ndarray) -> np.ndarray:
    """Build action steps from current and future commands (the core of the encoding).

    cur_pos (..., E, 3), cur_rot (..., E, 3, 3), fut_pos (..., H, E, 3), fut_rot
    (..., H, E, 3, 3), fut_contact (..., H, C) → (..., H, 6E + C).
    """
    dp = fut_pos - cur_pos[..., None, :, :]
    rel = np.swapaxes(cur_rot, -1, -2)[..., None, :, :, :] @ fut_rot
    rv = rotvec_from_matrix(rel)
    per_eff = np.concatenate([dp, rv], axis=-1)                    # (..., H, E, 6)
    flat = per_eff.reshape(per_eff.shape[:-2] + (-1,))
    return np.concatenate([flat, fut_contact], axis=-1)


def encode_actions(signals: Mapping[str, np.ndarray], *, horizon: int = HORIZON,
                   stride: int = STRIDE) -> np.ndarray:
    """All action chunks of one episode: (T, ...) signals → (T, horizon, 13) float64."""
    poses = np.stack([_pose(_get(signals, pose_column(e)), pose_column(e)) for e in EFFECTORS], -2)
    contact = np.stack([_scalar(_get(signals, contact_column(e)), contact_column(e))
                        for e in CONTACT_EFFECTORS], -1)
    if poses.ndim != 3:
        raise UserError("encode_actions needs whole episodes: signals of shape (T, ...)")
    idx = chunk_indices(poses.shape[0], horizon=horizon, stride=stride)
    pos, rot = poses[..., :3], quat_to_matrix(poses[..., 3:])
    return relative_actions(pos, rot, pos[idx], rot[idx], contact[idx])


def decode_action(action: np.ndarray, current: np.ndarray | Mapping[str, np.ndarray]
                  ) -> dict[str, np.ndarray]:
    """Relative trajectory (horizon, 13) → absolute commands (what the stitcher consumes).

    `current` is the state vector the action was predicted from (only its effector part is
    used), or a mapping with the current '<effector>.pose_command' poses.
    Returns {'time': (H,) s from now, '<effector>.pose_command': (H, 7) world poses wxyz,
    '<contact effector>.gamma': (H,) continuous contact command}.
    """
    a = np.asarray(action, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != ACTION_DIM:
        raise UserError(f"action of shape {a.shape}: expected (horizon, {ACTION_DIM})")
    if isinstance(current, Mapping):
        cur = {e: _pose(_get(current, pose_column(e)), pose_column(e)) for e in EFFECTORS}
    else:
        s = np.asarray(current, dtype=np.float64)
        n_tags_from_state_dim(s.shape[-1])     # validates the dimension
        cur = {e: _decode_pose(s[9 * i:9 * i + 9]) for i, e in enumerate(EFFECTORS)}
    out = {"time": STEP_DT * np.arange(a.shape[0])}
    for i, eff in enumerate(EFFECTORS):
        p0, r0 = cur[eff][:3], quat_to_matrix(cur[eff][3:])
        pos = p0 + a[:, 6 * i:6 * i + 3]
        rot = r0 @ matrix_from_rotvec(a[:, 6 * i + 3:6 * i + 6])
        out[pose_column(eff)] = np.concatenate([pos, matrix_to_quat(rot)], axis=-1)
    for j, eff in enumerate(CONTACT_EFFECTORS):
        out[f"{eff}.gamma"] = a[:, 6 * len(EFFECTORS) + j].copy()
    return out
