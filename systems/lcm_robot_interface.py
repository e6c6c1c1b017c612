"""The hardware-interface protocol (LCM): its messages' names, encoders and checks, a plain
module read by both ends (no Drake system): the station's decoders (systems/state_watchdog.py,
wrench_decoder.py, camera_decoder.py, command_guard.py) and the simulated robot driver
(systems/command_receiver.py, state_publisher.py, camera_info_publisher.py).

Protocol (Drake's lcmtypes, so no message compilation is needed):
- `TALOS_STATE` (lcmt_robot_state) from the robot's state estimator: one entry per
  coordinate, named `q:<name>` for the 29 positions (base_qw, base_qx, base_qy, base_qz,
  base_x, base_y, base_z, then the joints) and `v:<name>` for the 28 velocities (base_wx,
  base_wy, base_wz, base_vx, base_vy, base_vz, then the joints); the station's vector holds
  them in the model's order (STATE_JOINTS). Matching is by name, so the
  sender's order does not matter. A message that lacks or repeats a coordinate, has the
  wrong size, a non-finite value or a base quaternion off unit norm is rejected (check_state),
  never raised: systems/state_watchdog.py holds the last valid state and flags it.
- `TALOS_COMMAND` (lcmt_robot_state): the 22 joint position commands, named as the joints,
  and three integers (float32, exact below 2**24): `meta:boot`, the boot id of the robot
  side the controller started against (echoed from its first state), `meta:session`, the
  controller's own id, and `meta:seq`, the command's sequence number (modulo SEQ_MODULUS).
  The state carries `meta:boot` too: a robot side accepts only commands echoing its own boot
  (a controller that began after it) from one session, in sequence (command_receiver.py).
- `TALOS_WRENCHES` (lcmt_robot_state) from the robot's force-torque sensors: 24 entries
  named `<effector>:<tx|ty|tz|fx|fy|fz>` (WRENCH_NAMES), the wrench applied by the world on
  the robot about the effector frame's origin, in the world frame (the simulation's
  EffectorContactWrenches convention); an effector without a sensor sends zeros. A bad
  message is rejected and the last valid wrenches held (systems/wrench_decoder.py).
- `HEAD_CAMERA_INFO` (lcmt_robot_state): the colour intrinsics, entries CAMERA_INFO_NAMES
  (width, height in px; fx, fy, cx, cy), so the detector never assumes a camera.
- `TALOS_ESTOP` (lcmt_robot_state): entry `estop`; >= 0.5 (or not finite, or a message that
  does not decode or lacks it) latches the e-stop. A message with `estop` 0 and `release` 1
  is the release (estop_action), which takes effect only after a fresh valid state.
Channel names are the scenario's `hardware.channels` (diagrams/scenario.py); docs/hardware.md.
"""
from __future__ import annotations

import secrets
import typing

import numpy as np
from drake import lcmt_robot_state
from pydrake.systems.sensors import CameraInfo

from systems.robot_model import EFFECTORS, JOINTS

BASE_Q = ["base_qw", "base_qx", "base_qy", "base_qz", "base_x", "base_y", "base_z"]
BASE_V = ["base_wx", "base_wy", "base_wz", "base_vx", "base_vy", "base_vz"]
# The joints in the robot model's coordinate order (torso, arms, legs), the order of q and v
# in robot.state_estimated (tests/test_hardware_loop.py checks it against the model).
STATE_JOINTS = JOINTS[12:] + JOINTS[:12]
STATE_NAMES = [f"q:{n}" for n in BASE_Q + STATE_JOINTS] + [f"v:{n}" for n in BASE_V + STATE_JOINTS]
WRENCH_NAMES = [f"{e}:{c}" for e in EFFECTORS for c in ("tx", "ty", "tz", "fx", "fy", "fz")]
CAMERA_INFO_NAMES = ["width", "height", "fx", "fy", "cx", "cy"]
ESTOP_NAME = "estop"
RELEASE_NAME = "release"
META_BOOT, META_SESSION, META_SEQ = "meta:boot", "meta:session", "meta:seq"
COMMAND_META = (META_BOOT, META_SESSION, META_SEQ)
SEQ_MODULUS = 2 ** 24  # float32 holds every integer below it: 9.3 h of commands at 500 Hz
QUATERNION_TOLERANCE = 1e-2  # |‖q_base‖ − 1| above this: the state message is malformed


def new_id() -> int:
    """A random boot or session id, an integer in 1 .. SEQ_MODULUS - 1 (exact in float32)."""
    return secrets.randbelow(SEQ_MODULUS - 1) + 1


def encode_state(x: np.ndarray, utime: int = 0, boot: int | None = None) -> lcmt_robot_state:
    """A robot state vector (the station's robot.state_estimated layout) as a message, with
    the robot side's boot id `meta:boot` unless None."""
    values = dict(zip(STATE_NAMES, np.asarray(x, float)))
    return encode_named(values | ({} if boot is None else {META_BOOT: boot}), utime)


def encode_command(q: np.ndarray, utime: int = 0, *, boot: int = 0, session: int = 0, seq: int = 0) -> lcmt_robot_state:
    """22 joint position commands (robot_model.JOINTS order) as a TALOS_COMMAND message, with
    the boot id it answers, the controller's session id and its sequence number."""
    meta = {META_BOOT: boot, META_SESSION: session, META_SEQ: int(seq) % SEQ_MODULUS}
    return encode_named(dict(zip(JOINTS, np.asarray(q, float))) | meta, utime)


def check_named_message(msg: lcmt_robot_state, names: list, channel: str) -> typing.Tuple[np.ndarray | None, str]:
    """(the values in `names` order, "") when `msg` holds exactly those names once each, all
    finite; else (None, why). Never raises: a hostile or broken sender is reported, not obeyed."""
    x, _, why = check_with_meta(msg, names, channel)
    return x, why


def check_with_meta(msg: lcmt_robot_state, names: list, channel: str, required=(), optional=()) \
        -> typing.Tuple[np.ndarray | None, dict, str]:
    """check_named_message, besides the `meta:` entries: those in `required` must be there,
    those in `optional` may, each once, finite and an integer; any other is refused. Returns
    (values, {meta name: int}, "") or (None, {}, why)."""
    count, got_names, values = int(msg.num_joints), list(msg.joint_name), list(msg.joint_position)
    if count != len(got_names) or count != len(values):
        return None, {}, f"{channel}: {count} entries but {len(got_names)} names and {len(values)} values"
    meta = {}
    for k in [k for k, name in enumerate(got_names) if name.startswith("meta:")]:
        name, value = got_names[k], values[k]
        if name not in required and name not in optional:
            return None, {}, f"{channel}: unknown entry {name!r}"
        if name in meta or not np.isfinite(value) or value != int(value) or value < 0:
            return None, {}, f"{channel}: {name} repeated or not an integer >= 0 ({value})"
        meta[name] = int(value)
    missing = [m for m in required if m not in meta]
    if missing:
        return None, {}, f"{channel}: lacks {missing}"
    if meta:
        keep = [k for k, name in enumerate(got_names) if not name.startswith("meta:")]
        got_names, values = [got_names[k] for k in keep], [values[k] for k in keep]
        count = len(keep)
    x, why = _check_names(count, got_names, values, names, channel)
    return x, (meta if x is not None else {}), why


def _check_names(count: int, got_names: list, values: list, names: list, channel: str):
    n = len(names)
    if count == 0 and not got_names:
        return None, f"{channel}: empty message (expected {n} named entries)"
    if count != n or len(got_names) != n or len(values) != n:
        return None, (f"{channel}: wrong size: {count} entries ({len(got_names)} names, "
                      f"{len(values)} values), expected {n}")
    index = {name: k for k, name in enumerate(got_names)}
    missing = [name for name in names if name not in index]
    if missing or len(index) != n:
        what = f"lacks {missing[:3]}{'...' if len(missing) > 3 else ''}" if missing else "repeats a name"
        return None, f"{channel}: {what} (expected every name of systems/lcm_robot_interface once)"
    x = np.array([values[index[name]] for name in names], float)
    bad = [names[k] for k in np.flatnonzero(~np.isfinite(x))]
    if bad:
        return None, f"{channel}: non-finite {bad[:3]}{'...' if len(bad) > 3 else ''}"
    return x, ""


def check_state(msg: lcmt_robot_state, channel: str = "TALOS_STATE") -> typing.Tuple[np.ndarray | None, str]:
    """A TALOS_STATE message as the 57-vector, or (None, why): every coordinate present once,
    finite, the base quaternion of unit norm (to QUATERNION_TOLERANCE; then normalised); an
    entry `meta:boot` may be there besides (state_boot)."""
    x, _, why = check_with_meta(msg, STATE_NAMES, channel, optional=(META_BOOT,))
    if x is not None:
        norm = np.linalg.norm(x[:4])
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            return None, f"{channel}: base quaternion norm {norm:.4f}, expected 1"
        x[:4] /= norm  # float32 on the wire
    return x, why


def state_boot(msg: lcmt_robot_state) -> int:
    """The robot side's boot id a (checked) state message carries, 0 when it has none."""
    names = list(msg.joint_name)
    return int(msg.joint_position[names.index(META_BOOT)]) if META_BOOT in names else 0


def check_command(msg: lcmt_robot_state, channel: str = "TALOS_COMMAND") -> typing.Tuple[np.ndarray | None, dict, str]:
    """A TALOS_COMMAND message as (22 joint targets in JOINTS order, {meta: int}, "") or
    (None, {}, why): every joint once, finite, and the three COMMAND_META entries."""
    return check_with_meta(msg, JOINTS, channel, required=COMMAND_META)


def estop_action(msg: lcmt_robot_state | None) -> str:
    """What a TALOS_ESTOP message asks: "stop" when `estop` is >= 0.5 or not finite, and for
    anything that is not a readable e-stop message (undecodable, no `estop` entry: the safety
    channel fails safe); "release" when `estop` < 0.5 and `release` >= 0.5; else "clear" (a
    heartbeat, no change)."""
    if msg is None:
        return "stop"
    names, values = list(msg.joint_name), list(msg.joint_position)
    if ESTOP_NAME not in names or len(names) != len(values):
        return "stop"
    estop = values[names.index(ESTOP_NAME)]
    if not np.isfinite(estop) or estop >= 0.5:
        return "stop"
    release = values[names.index(RELEASE_NAME)] if RELEASE_NAME in names else 0.0
    return "release" if np.isfinite(release) and release >= 0.5 else "clear"


def decode_state(msg: lcmt_robot_state) -> np.ndarray:
    """The 57-vector of a TALOS_STATE message; ValueError naming what is wrong (tests, tools)."""
    x, why = check_state(msg)
    if x is None:
        raise ValueError(why)
    return x


def encode_wrenches(wrenches: dict, utime: int = 0) -> lcmt_robot_state:
    """{effector: 6-vector [torque, force]} as a TALOS_WRENCHES message."""
    values = [v for e in EFFECTORS for v in np.asarray(wrenches.get(e, np.zeros(6)), float)]
    return encode_named(dict(zip(WRENCH_NAMES, values)), utime)


def encode_named(values: dict, utime: int = 0) -> lcmt_robot_state:
    """{name: value} as an lcmt_robot_state (the e-stop and camera-info channels)."""
    msg = lcmt_robot_state()
    msg.utime = int(utime)
    msg.num_joints = len(values)
    msg.joint_name = list(values)
    msg.joint_position = [float(v) for v in values.values()]
    return msg


def encode_camera_info(info: CameraInfo, utime: int = 0) -> lcmt_robot_state:
    """The colour camera's intrinsics as a CAMERA_INFO message (CAMERA_INFO_NAMES)."""
    return encode_named(dict(zip(CAMERA_INFO_NAMES, (info.width(), info.height(), info.focal_x(),
                                                      info.focal_y(), info.center_x(), info.center_y()))), utime)


def decode_camera_info(msg: lcmt_robot_state, channel: str = "HEAD_CAMERA_INFO") -> CameraInfo:
    """A CAMERA_INFO message as Drake's CameraInfo; ValueError naming what is wrong."""
    x, why = check_named_message(msg, CAMERA_INFO_NAMES, channel)
    if x is None:
        raise ValueError(why)
    w, h, fx, fy, cx, cy = x
    if not (w >= 1 and h >= 1 and w == int(w) and h == int(h) and fx > 0 and fy > 0):
        raise ValueError(f"{channel}: expected integer width, height >= 1 and fx, fy > 0, got {x.tolist()}")
    try:
        return CameraInfo(int(w), int(h), fx, fy, cx, cy)
    except Exception as e:  # Drake checks the centre lies inside the image
        raise ValueError(f"{channel}: {' '.join(str(e).split())}") from None


def utime_of(context) -> int:
    """The context's time as an LCM utime (µs)."""
    return int(round(context.get_time() * 1e6))
