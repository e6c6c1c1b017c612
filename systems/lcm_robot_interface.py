"""Message translators of the hardware-interface station (LCM), same ports as the simulation.

Protocol (Drake's lcmtypes, so no message compilation is needed):
- `TALOS_STATE` (lcmt_robot_state) from the robot's state estimator: one entry per
  coordinate, named `q:<name>` for the 29 positions (base_qw, base_qx, base_qy, base_qz,
  base_x, base_y, base_z, then the joints) and `v:<name>` for the 28 velocities (base_wx,
  base_wy, base_wz, base_vx, base_vy, base_vz, then the joints); the station's vector holds
  them in the model's order (STATE_JOINTS). Matching is by name, so the
  sender's order does not matter. A message that lacks or repeats a coordinate, has the
  wrong size, a non-finite value or a base quaternion off unit norm is rejected (check_state),
  never raised: systems/state_watchdog.py holds the last valid state and flags it.
- `TALOS_COMMAND` (lcmt_robot_state): the 22 joint position commands, named as the joints.
- `TALOS_WRENCHES` (lcmt_robot_state) from the robot's force-torque sensors: 24 entries
  named `<effector>:<tx|ty|tz|fx|fy|fz>` (WRENCH_NAMES), the wrench applied by the world on
  the robot about the effector frame's origin, in the world frame (the simulation's
  EffectorContactWrenches convention); an effector without a sensor sends zeros. A bad
  message is rejected and the last valid wrenches held (WrenchDecoder).
- `HEAD_CAMERA_INFO` (lcmt_robot_state): the colour intrinsics, entries CAMERA_INFO_NAMES
  (width, height in px; fx, fy, cx, cy), so the detector never assumes a camera.
- `TALOS_ESTOP` (lcmt_robot_state): one entry `estop`; >= 0.5 freezes the command.
Channel names are the scenario's `hardware.channels` (diagrams/scenario.py); docs/hardware.md.
"""
from __future__ import annotations

import logging
import typing
import zlib

import numpy as np
from drake import lcmt_image, lcmt_image_array, lcmt_robot_state
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageRgba8U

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
QUATERNION_TOLERANCE = 1e-2  # |‖q_base‖ − 1| above this: the state message is malformed

log = logging.getLogger(__name__)


def _copy_robot_state(msg: lcmt_robot_state, memo=None) -> lcmt_robot_state:
    """A deep copy of an lcmt_robot_state: its fields are scalars and lists of immutable
    scalars, so copying the lists is enough. Drake clones a subscriber's abstract state at
    every message; Python's generic deepcopy of 57 names cost ~0.7 ms each time, most of
    the hardware loop's overhead (measured with cProfile, docs/hardware.md §Pacing)."""
    out = lcmt_robot_state()
    for name in lcmt_robot_state.__slots__:
        value = getattr(msg, name)
        setattr(out, name, list(value) if isinstance(value, (list, tuple)) else value)
    return out


lcmt_robot_state.__deepcopy__ = _copy_robot_state


def encode_state(x: np.ndarray, utime: int = 0) -> lcmt_robot_state:
    """A robot state vector (the station's robot.state_estimated layout) as a message."""
    return encode_named(dict(zip(STATE_NAMES, np.asarray(x, float))), utime)


def encode_command(q: np.ndarray, utime: int = 0) -> lcmt_robot_state:
    """22 joint position commands (robot_model.JOINTS order) as a TALOS_COMMAND message."""
    return encode_named(dict(zip(JOINTS, np.asarray(q, float))), utime)


def check_named_message(msg: lcmt_robot_state, names: list, channel: str) -> typing.Tuple[np.ndarray | None, str]:
    """(the values in `names` order, "") when `msg` holds exactly those names once each, all
    finite; else (None, why). Never raises: a hostile or broken sender is reported, not obeyed."""
    n = len(names)
    count, got_names, values = int(msg.num_joints), list(msg.joint_name), list(msg.joint_position)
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
    finite, the base quaternion of unit norm (to QUATERNION_TOLERANCE; then normalised)."""
    x, why = check_named_message(msg, STATE_NAMES, channel)
    if x is not None:
        norm = np.linalg.norm(x[:4])
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            return None, f"{channel}: base quaternion norm {norm:.4f}, expected 1"
        x[:4] /= norm  # float32 on the wire
    return x, why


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


class WrenchDecoder(LeafSystem):
    """Input lcmt_robot_state (abstract, TALOS_WRENCHES). Outputs <effector>.wrench_measured
    (6 each) and wrenches.status (2: [last message valid, messages rejected]).

    Every new message is checked (check_named_message: every entry, finite); a bad one is
    rejected and logged, the last valid wrenches held (zero until the first), so a NaN on
    the wire never reaches the controller (docs/hardware.md §Safety). Checked at `period`."""

    def __init__(self, period: float, channel: str = "TALOS_WRENCHES"):
        super().__init__()
        self._channel = channel
        self.DeclareAbstractInputPort("lcmt_robot_state", AbstractValue.Make(lcmt_robot_state()))
        n = len(WRENCH_NAMES)
        # [wrenches (24), utime of the last message looked at, last valid, rejected count]
        self._x = self.DeclareDiscreteState(np.concatenate([np.zeros(n), [-1.0, 1.0, 0.0]]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        for k, e in enumerate(EFFECTORS):
            self.DeclareVectorOutputPort(
                f"{e}.wrench_measured", 6,
                lambda c, o, k=k: o.SetFromVector(c.get_discrete_state(self._x).value()[6 * k:6 * k + 6]),
                prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("wrenches.status", 2,
                                     lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[n + 1:]),
                                     prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        x = np.array(context.get_discrete_state(self._x).value())
        n = len(WRENCH_NAMES)
        msg = self.get_input_port().Eval(context)
        if (msg.num_joints or msg.utime) and msg.utime != x[n]:  # a new message
            x[n] = msg.utime
            w, why = check_named_message(msg, WRENCH_NAMES, self._channel)
            if w is None:
                x[n + 1], x[n + 2] = 0.0, x[n + 2] + 1
                if x[n + 2] <= 5 or x[n + 2] % 500 == 0:
                    log.warning("%s rejected (%s); holding the last valid wrenches (%d rejected)",
                                self._channel, why, int(x[n + 2]))
            else:
                x[:n], x[n + 1] = w, 1.0
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)


def decode_image(image: lcmt_image, width: int, height: int) -> typing.Tuple[np.ndarray | None, str]:
    """An lcmt_image as an (height, width, 4) uint8 RGBA or (height, width, 1) float32 depth
    (m) array, or (None, why): the size must be the camera's, the format RGBA8, float32 depth
    (m) or uint16 depth (mm), uncompressed or zlib. (Drake's LcmImageArrayToImages copies a
    quarter of a float32 depth image in this version: measured, docs/hardware.md.)"""
    kinds = {(lcmt_image.PIXEL_FORMAT_RGBA, lcmt_image.CHANNEL_TYPE_UINT8): (np.uint8, 4),
             (lcmt_image.PIXEL_FORMAT_DEPTH, lcmt_image.CHANNEL_TYPE_FLOAT32): (np.float32, 1),
             (lcmt_image.PIXEL_FORMAT_DEPTH, lcmt_image.CHANNEL_TYPE_UINT16): (np.uint16, 1)}
    kind = kinds.get((image.pixel_format, image.channel_type))
    if kind is None:
        return None, f"pixel format {image.pixel_format} / channel type {image.channel_type} unsupported"
    if (image.width, image.height) != (width, height):
        return None, f"a {image.width}×{image.height} image, expected {width}×{height} (camera info)"
    data = bytes(image.data)
    if image.compression_method == lcmt_image.COMPRESSION_METHOD_ZLIB:
        data = zlib.decompress(data)
    elif image.compression_method != lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED:
        return None, f"compression {image.compression_method} unsupported"
    dtype, channels = kind
    row = width * channels * np.dtype(dtype).itemsize
    if image.row_stride < row or len(data) < image.row_stride * height:
        return None, f"{len(data)} bytes for {height} rows of stride {image.row_stride}, expected rows of {row}"
    rows = np.frombuffer(data, np.uint8)[:image.row_stride * height].reshape(height, image.row_stride)[:, :row]
    array = np.ascontiguousarray(rows).view(dtype.newbyteorder(">") if image.bigendian else dtype)
    array = array.reshape(height, width, channels)
    if dtype is np.uint16:
        array = np.where(array == 0, np.inf, array / 1000.0)  # mm; 0 = no return
    return array.astype(np.float32) if channels == 1 else array, ""


class CameraDecoder(LeafSystem):
    """Input lcmt_image_array (abstract, the camera channel). Outputs color_image
    (ImageRgba8U) and depth_image (ImageDepth32F, m) of the camera's size (CAMERA_INFO) and
    capture_time (1: the message's utime in s, -1 before the first). An image that is missing
    or not as decode_image expects gives a blank one (the detector then sees no tag and
    holds its poses) instead of raising on the wire's content."""

    def __init__(self, width: int, height: int):
        super().__init__()
        self._size = (int(width), int(height))
        self._in = self.DeclareAbstractInputPort("lcmt_image_array", AbstractValue.Make(lcmt_image_array()))
        for name, kind, fmt in (("color_image", ImageRgba8U, lcmt_image.PIXEL_FORMAT_RGBA),
                                ("depth_image", ImageDepth32F, lcmt_image.PIXEL_FORMAT_DEPTH)):
            self.DeclareAbstractOutputPort(name, lambda kind=kind: Value(kind(*self._size)),
                                           lambda c, o, kind=kind, fmt=fmt: o.set_value(self._image(c, kind, fmt)))
        self.DeclareVectorOutputPort("capture_time", 1, lambda c, o: o.SetAtIndex(0, self._time(c)))

    def _time(self, context) -> float:
        msg = self._in.Eval(context)
        return msg.header.utime * 1e-6 if msg.num_images else -1.0

    def _image(self, context, kind, fmt):
        out = kind(*self._size)
        for image in self._in.Eval(context).images:
            if image.pixel_format == fmt:
                array, _ = decode_image(image, *self._size)
                if array is not None:
                    out.mutable_data[:] = array
                break
        return out
