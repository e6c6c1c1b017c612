"""The simulated camera driver's intrinsics publisher (diagrams/robot_driver.py; the
HEAD_CAMERA_INFO message of systems/lcm_robot_interface.py)."""
from __future__ import annotations

from pydrake.systems.framework import LeafSystem

from systems.lcm_robot_interface import encode_camera_info, utime_of


class CameraInfoPublisher(LeafSystem):
    """Publishes the camera's intrinsics (a CameraInfo) on `channel` every `period`, as a
    camera driver does (a late subscriber gets them within a period)."""

    def __init__(self, *, lcm, channel: str, info, period: float):
        super().__init__()
        self._lcm, self._channel, self._info = lcm, channel, info
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context):
        self._lcm.Publish(self._channel, encode_camera_info(self._info, utime_of(context)).encode())
