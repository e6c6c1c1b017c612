"""Trajectory post-processing between the policy and the whole-body controller (paper §III-D).

Pure numpy (no Drake, no torch), so the same code runs in the simulated diagram, on the robot
and in tests:

- `resample`: the policy's 5 Hz knots → 100 Hz commands, linear (slerp for orientations),
  exact at the knots;
- `lowpass_zero_phase`: a first-order exponential filter run forward then backward over the
  whole (known) trajectory, which removes flow-sampling noise without delay;
- `blend`: the 0.5 s linear transition from the trajectory being executed into a new one;
  `hold` and `sample_blend` give that executed trajectory as one when it is the held command
  (before the first trajectory) or a blend still in progress;
- `ContactHysteresis`: γ → contact switch command with thresholds and a τ_eff condition
  (paper §III-B).

A trajectory here is a dict with 'time' (N,) absolute seconds, '<eff>.pose_command' (N, 7)
world poses [x, y, z, qw, qx, qy, qz] and '<eff>.gamma' (N,) for contact effectors.
"""
from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from policies.features import matrix_from_rotvec, matrix_to_quat, quat_to_matrix, rotvec_from_matrix


def _quat_slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    q0, q1 = np.atleast_2d(q0), np.atleast_2d(q1)
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shortest path
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    sin = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1 - s, np.sin((1 - s) * theta) / sin)
    w1 = np.where(small, s, np.sin(s * theta) / sin)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def sample_pose(times: np.ndarray, poses: np.ndarray, t) -> np.ndarray:
    """Linear position / slerp orientation of (N, 7) poses at times t (clamped to the ends)."""
    t = np.atleast_1d(np.asarray(t, float))
    tc = np.clip(t, times[0], times[-1])
    i = np.clip(np.searchsorted(times, tc, side="right") - 1, 0, len(times) - 2)
    s = ((tc - times[i]) / np.maximum(times[i + 1] - times[i], 1e-12))[:, None]
    pos = (1 - s) * poses[i, :3] + s * poses[i + 1, :3]
    quat = _quat_slerp(poses[i, 3:], poses[i + 1, 3:], s)
    return np.concatenate([pos, quat], axis=1)


def _slerp4(q0: list, q1: list, s: float) -> list:
    """_quat_slerp of two quaternions given as lists, in plain floats."""
    dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if dot < 0:
        q1, dot = [-x for x in q1], -dot  # shortest path
    theta = math.acos(min(dot, 1.0))
    if theta < 1e-6:
        w0, w1 = 1 - s, s
    else:
        sin = math.sin(theta)
        w0, w1 = math.sin((1 - s) * theta) / sin, math.sin(s * theta) / sin
    q = [w0 * a + w1 * b for a, b in zip(q0, q1)]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [x / norm for x in q]


def _pose_at(times: np.ndarray, poses: np.ndarray, t: float) -> list:
    """sample_pose at one time, as a list of 7 floats: the same formulas in plain floats,
    ~15× faster on a single time (the stitcher samples two trajectories at 100 Hz)."""
    t = min(max(t, times[0]), times[-1])
    i = min(max(int(np.searchsorted(times, t, side="right")) - 1, 0), len(times) - 2)
    t0, t1 = float(times[i]), float(times[i + 1])
    s = (t - t0) / max(t1 - t0, 1e-12)
    a, b = poses[i].tolist(), poses[i + 1].tolist()
    return [(1 - s) * a[k] + s * b[k] for k in range(3)] + _slerp4(a[3:], b[3:], s)


def sample_scalar(times: np.ndarray, values: np.ndarray, t) -> np.ndarray:
    return np.interp(np.atleast_1d(np.asarray(t, float)), times, values)


def resample(traj: dict, rate: float = 100.0) -> dict:
    """Knots → `rate` Hz samples over the same time span (exact at the knots)."""
    times = traj["time"]
    n = int(round((times[-1] - times[0]) * rate)) + 1
    t = times[0] + np.arange(n) / rate
    out = {"time": t}
    for key, value in traj.items():
        if key.endswith(".pose_command"):
            out[key] = sample_pose(times, value, t)
        elif key.endswith(".gamma"):
            out[key] = sample_scalar(times, value, t)
    return out


def lowpass_zero_phase(x: np.ndarray, *, dt: float, cutoff_hz: float) -> np.ndarray:
    """First-order exponential filter forward then backward along axis 0 (no phase lag).

    The filter acts on the deviation from the straight line between the first and the last
    sample, with both ends pinned, so a trajectory keeps its start (the current command) and
    its end point exactly."""
    x = np.asarray(x, float)
    if len(x) < 3:
        return x.copy()
    alpha = 1.0 - np.exp(-2 * np.pi * cutoff_hz * dt)
    s = np.linspace(0.0, 1.0, len(x)).reshape((-1,) + (1,) * (x.ndim - 1))
    line = x[0] + s * (x[-1] - x[0])
    y = x - line
    for k in range(1, len(y) - 1):  # forward
        y[k] = y[k - 1] + alpha * (y[k] - y[k - 1])
    for k in range(len(y) - 2, 0, -1):  # backward
        y[k] = y[k + 1] + alpha * (y[k] - y[k + 1])
    return y + line


def smooth(traj: dict, *, cutoff_hz: float = 2.0) -> dict:
    """Zero-phase low-pass of a resampled trajectory (orientations in the tangent space)."""
    dt = float(traj["time"][1] - traj["time"][0]) if len(traj["time"]) > 1 else 0.01
    out = {"time": traj["time"]}
    for key, value in traj.items():
        if key.endswith(".pose_command"):
            R0 = quat_to_matrix(value[0, 3:])
            rv = rotvec_from_matrix(R0.T @ quat_to_matrix(value[:, 3:]))
            pos = lowpass_zero_phase(value[:, :3], dt=dt, cutoff_hz=cutoff_hz)
            rv = lowpass_zero_phase(rv, dt=dt, cutoff_hz=cutoff_hz)
            out[key] = np.concatenate([pos, matrix_to_quat(R0 @ matrix_from_rotvec(rv))], axis=1)
        elif key.endswith(".gamma"):
            out[key] = lowpass_zero_phase(value, dt=dt, cutoff_hz=cutoff_hz)
    return out


def blend(old: dict | None, new: dict, t: float, *, t_switch: float, duration: float = 0.5) -> dict:
    """Command at time t: `old` blending linearly into `new` over [t_switch, t_switch + duration].

    Both are sampled at t (each holds its end value past its last sample); before the switch
    or without an old trajectory the result is simply one of them."""
    t = float(t)
    s = 1.0 if old is None else float(np.clip((t - t_switch) / duration, 0.0, 1.0))
    out = {}
    for key in new:
        if key == "time":
            continue
        if key.endswith(".pose_command"):
            b = _pose_at(new["time"], new[key], t)
            if s < 1.0:
                a = _pose_at(old["time"], old[key], t)
                b = [(1 - s) * a[k] + s * b[k] for k in range(3)] + _slerp4(a[3:], b[3:], s)
            out[key] = np.array(b)
        else:
            b = float(np.interp(t, new["time"], new[key]))
            if s < 1.0:
                b = (1 - s) * float(np.interp(t, old["time"], old[key])) + s * b
            out[key] = b
    return out


def hold(command: dict, t: float) -> dict:
    """The trajectory that holds `command` (pose and γ entries) from t on."""
    out = {"time": np.array([t, t + 1.0])}
    for key, value in command.items():
        if key.endswith(".pose_command"):
            out[key] = np.tile(np.asarray(value, float), (2, 1))
        elif key.endswith(".gamma"):
            out[key] = np.full(2, float(value))
    return out


def sample_blend(old: dict, new: dict, times: np.ndarray, *, t_switch: float, duration: float = 0.5) -> dict:
    """`blend(old, new, ...)` sampled at `times`, as a trajectory."""
    samples = [blend(old, new, float(t), t_switch=t_switch, duration=duration) for t in times]
    return {"time": np.asarray(times, float)} | {key: np.array([x[key] for x in samples]) for key in samples[0]}


@dc.dataclass
class ContactHysteresis:
    """γ → contact switch command (paper §III-B):
    enable when c = 0, γ ≥ enable and τ_eff ≥ tau_min; disable when c = 1, γ ≤ disable and
    τ_eff ≥ tau_min; otherwise keep c. The paper prints tau_min = 20 s with τ clamped at 20 s;
    the default here lets a reach trial switch 2 s after its start or its last switch."""

    enable: float = 0.8
    disable: float = 0.2
    tau_min: float = 2.0

    def __call__(self, c_prev: float, gamma: float, tau: float) -> float:
        if not np.isfinite(gamma):
            return c_prev
        if c_prev < 0.5 and gamma >= self.enable and tau >= self.tau_min:
            return 1.0
        if c_prev >= 0.5 and gamma <= self.disable and tau >= self.tau_min:
            return 0.0
        return c_prev


def valid_trajectory(traj: dict, *, workspace_min, workspace_max) -> str | None:
    """None if usable, else why not: non-finite values or poses outside the workspace box."""
    for key, value in traj.items():
        if not np.all(np.isfinite(value)):
            return f"{key} holds NaN or inf"
        if key.endswith(".pose_command"):
            p = value[:, :3]
            if np.any(p < workspace_min) or np.any(p > workspace_max):
                return f"{key} leaves the workspace {list(workspace_min)}..{list(workspace_max)}"
    return None
