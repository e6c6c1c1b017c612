"""The hardware station's camera input (diagrams/hardware_station.py): HEAD_CAMERA image
arrays (lcmt_image_array, as systems/image_publisher.py sends them) decoded and checked, so
that what is on the wire never raises in the controller (docs/hardware.md §Safety)."""
from __future__ import annotations

import logging
import typing
import zlib

import numpy as np
from drake import lcmt_image, lcmt_image_array
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from systems.lcm_wire import LcmWire

log = logging.getLogger(__name__)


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
    dtype, channels = kind
    row = width * channels * np.dtype(dtype).itemsize
    if not row <= image.row_stride <= 2 * row:
        return None, f"row stride {image.row_stride}, expected {row} (at most twice that)"
    if image.compression_method == lcmt_image.COMPRESSION_METHOD_ZLIB:
        try:  # never more than the image can hold (a hostile stream could inflate without end)
            data = zlib.decompressobj().decompress(data, image.row_stride * height)
        except zlib.error as e:
            return None, f"zlib: {e}"
    elif image.compression_method != lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED:
        return None, f"compression {image.compression_method} unsupported"
    if len(data) < image.row_stride * height:
        return None, f"{len(data)} bytes for {height} rows of stride {image.row_stride}, expected rows of {row}"
    rows = np.frombuffer(data, np.uint8)[:image.row_stride * height].reshape(height, image.row_stride)[:, :row]
    array = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(">") if image.bigendian else dtype)
    array = array.reshape(height, width, channels)
    if dtype is np.uint16:
        array = np.where(array == 0, np.inf, array / 1000.0)  # mm; 0 = no return
    return array.astype(np.float32) if channels == 1 else array, ""


class _Held:
    """A received message held in the Context's abstract state. Immutable by convention, so
    a copy is the same object: Drake copies abstract state at every update, and the generic
    deepcopy of an image message would copy its lists at 500 Hz."""

    __slots__ = ("msg",)

    def __init__(self, msg=None):
        self.msg = msg

    def __deepcopy__(self, memo):
        return self


class CameraDecoder(LeafSystem):
    """Subscribes to the camera channel of `lcm` (LcmWire, lcmt_image_array). Outputs
    color_image (ImageRgba8U) and depth_image (ImageDepth32F, m) of the camera's size
    (CAMERA_INFO), capture_time (1: the latest message's utime in s, -1 before the first) and
    camera.status (3: messages received, messages that did not decode, bytes). The latest message
    that decodes is held; an image in it that is missing or not as decode_image expects gives
    a blank one (the detector then sees no tag and holds its poses) instead of raising on the
    wire's content. Ticks every `period`; a forced unrestricted update ticks it on demand."""

    def __init__(self, width: int, height: int, *, lcm, channel: str = "HEAD_CAMERA", period: float = 0.002):
        super().__init__()
        self._size = (int(width), int(height))
        self._wire = LcmWire(lcm, channel, lcmt_image_array, capacity=8)  # 30 Hz frames: a few at most
        self._held = self.DeclareAbstractState(AbstractValue.Make(_Held()))
        self._x = self.DeclareDiscreteState([0.0, 0.0, 0.0, 0.0, -np.inf])  # the status, cursor, last log
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)
        tickets = {self.abstract_state_ticket(self._held)}
        for name, kind, fmt in (("color_image", ImageRgba8U, lcmt_image.PIXEL_FORMAT_RGBA),
                                ("depth_image", ImageDepth32F, lcmt_image.PIXEL_FORMAT_DEPTH)):
            self.DeclareAbstractOutputPort(name, lambda kind=kind: Value(kind(*self._size)),
                                           lambda c, o, kind=kind, fmt=fmt: o.set_value(self._image(c, kind, fmt)),
                                           prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("capture_time", 1, lambda c, o: o.SetAtIndex(0, self._time(c)),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("camera.status", 3,
                                     lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[:3]),
                                     prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, state):
        x = np.array(context.get_discrete_state(self._x).value())
        taken = self._wire.take(x[3])
        x[3] = taken.cursor
        latest = None
        for _, msg, size in taken.messages:
            x[0], x[2] = x[0] + 1, x[2] + size
            if msg is None:
                x[1] += 1
                x[4] = self._wire.log_undecodable("camera decoder", x[1], x[4], context.get_time())
            else:
                latest = msg
        if latest is not None:
            state.get_mutable_abstract_state(self._held).set_value(_Held(latest))
        state.get_mutable_discrete_state(self._x).SetFromVector(x)

    def _msg(self, context):
        return context.get_abstract_state(self._held).get_value().msg

    def _time(self, context) -> float:
        msg = self._msg(context)
        return msg.header.utime * 1e-6 if msg is not None and msg.num_images else -1.0

    def _image(self, context, kind, fmt):
        out = kind(*self._size)
        msg = self._msg(context)
        for image in ([] if msg is None else msg.images):
            if image.pixel_format == fmt:
                array, _ = decode_image(image, *self._size)
                if array is not None:
                    out.mutable_data[:] = array
                break
        return out
