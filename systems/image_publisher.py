"""The head camera's frames on LCM, compressed (the robot side: diagrams/robot_driver.py).

Uncompressed, a 640×480 RGBA8 colour image and its float32 depth image are 2.4 MB a frame,
74 MB/s at 30 Hz: more than a robot's network gives a camera, and UDP multicast drops
fragments of such datagrams under load. Drake's ImageToLcmImageArrayT compresses with zlib,
but float32 depth hardly compresses (measured on a frame of the reach scene: 1.2 MB → 459 kB
in 72 ms). This publisher sends the depth in millimetres as uint16 (0: no return; 1 mm is
finer than the detector's plane fit needs) and both images zlib-compressed at level 1: the
same frame is 13 kB of colour and 12 kB of depth, 5 ms to compress (docs/hardware.md
§Images). systems/camera_decoder.decode_image reads them back.
"""
from __future__ import annotations

import zlib

import numpy as np
from drake import lcmt_image, lcmt_image_array
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

ZLIB_LEVEL = 1  # the fastest: level 6 compresses this scene 30 % better at 2.6× the time


def depth_to_millimetres(depth: np.ndarray) -> np.ndarray:
    """float32 metres as uint16 millimetres, 0 where there is no return (not finite, <= 0)."""
    d = np.asarray(depth, np.float32)
    ok = np.isfinite(d) & (d > 0)
    return np.where(ok, np.clip(np.rint(np.where(ok, d, 0) * 1000.0), 1, 65535), 0).astype(np.uint16)


def compressed_image(data: np.ndarray, width: int, height: int, pixel_format: int, channel_type: int,
                     utime: int, frame_name: str) -> lcmt_image:
    """One image as an lcmt_image, its pixels zlib-compressed."""
    image = lcmt_image()
    image.header.utime, image.header.frame_name = utime, frame_name
    image.width, image.height = width, height
    image.row_stride = data.nbytes // height
    image.pixel_format, image.channel_type = pixel_format, channel_type
    image.bigendian = False
    image.compression_method = lcmt_image.COMPRESSION_METHOD_ZLIB
    image.data = zlib.compress(np.ascontiguousarray(data).tobytes(), ZLIB_LEVEL)
    image.size = len(image.data)
    return image


class CompressedImagePublisher(LeafSystem):
    """Inputs color_image (ImageRgba8U) and depth_image (ImageDepth32F, m). Every `period`
    publishes them on `channel` of `lcm` as one lcmt_image_array (RGBA8, uint16 depth in mm,
    both zlib), the header and each image stamped with the capture time (the context's)."""

    def __init__(self, *, lcm, channel: str, period: float, width: int, height: int):
        super().__init__()
        self._lcm, self._channel = lcm, channel
        self._color = self.DeclareAbstractInputPort("color_image", Value(ImageRgba8U(width, height)))
        self._depth = self.DeclareAbstractInputPort("depth_image", Value(ImageDepth32F(width, height)))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def message(self, context) -> lcmt_image_array:
        """The frame of `context` as the message that is published."""
        utime = int(context.get_time() * 1e6)  # truncated, as Drake's ImageToLcmImageArrayT
        color = self._color.Eval(context)
        depth = self._depth.Eval(context)
        w, h = color.width(), color.height()
        msg = lcmt_image_array()
        msg.header.utime = utime
        msg.images = [
            compressed_image(color.data, w, h, lcmt_image.PIXEL_FORMAT_RGBA, lcmt_image.CHANNEL_TYPE_UINT8,
                             utime, "color"),
            compressed_image(depth_to_millimetres(depth.data), depth.width(), depth.height(),
                             lcmt_image.PIXEL_FORMAT_DEPTH, lcmt_image.CHANNEL_TYPE_UINT16, utime, "depth")]
        msg.num_images = len(msg.images)
        return msg

    def _publish(self, context):
        self._lcm.Publish(self._channel, self.message(context).encode())
