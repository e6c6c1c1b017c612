"""The head camera's full colour frames at the camera's rate, for the dataset's video feature.

The station's camera (systems/roi_rgbd_camera.py) renders only the box the tag detector
reads, so a recording of its output would hold mostly black pixels. This recorder renders the
whole colour frame itself from the same mounting and intrinsics, on its own periodic tick at
the camera's rate, and keeps every frame with its time. It exists only when a recording asks
for the video (`run.py collect --record-camera`): without it nothing renders more.

The frames live in the Context (abstract state), like everything a system carries between
ticks. Drake copies abstract state on every update; a `FrameLog` copies only its list of
references, since a recorded frame never changes (docs/architecture.md §Conventions: state
in the Context). Each frame is kept PNG-compressed (lossless): a raw 640×480 frame is 0.9 MB,
28 MB per simulated second at 30 Hz, which a 300 s T-box episode could not hold in memory.

  input  query_object   SceneGraph's QueryObject
  (no output: `frames(context)` returns the recorded times and images)
"""
from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.geometry import ColorRenderCamera, FrameId, QueryObject, RenderCameraCore
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from common import timing
from systems.pinhole import render_info


PNG_LEVEL = 1  # zlib level: the fastest; the rendered scene's flat colours compress well anyway


class PngImages(Sequence):
    """A read-only sequence of RGB uint8 images held as PNG bytes, decoded on access (the
    last one kept: a video holds each image over several dataset frames)."""

    def __init__(self, encoded):
        self._encoded = list(encoded)
        self._last = (None, None)

    def __len__(self):
        return len(self._encoded)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return PngImages(self._encoded[k])
        k = range(len(self._encoded))[k]  # negative indices, and IndexError past the end
        if self._last[0] != k:
            bgr = cv2.imdecode(np.frombuffer(self._encoded[k], np.uint8), cv2.IMREAD_COLOR)
            rgb = np.ascontiguousarray(bgr[:, :, ::-1])
            rgb.flags.writeable = False
            self._last = (k, rgb)
        return self._last[1]


def png_encode(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    if not ok:
        raise RuntimeError("CameraFrameRecorder: PNG encoding of a frame failed")
    return buf.tobytes()


class FrameLog:
    """Recorded (time, PNG-encoded image) pairs; the frames never change, so copies share them."""

    def __init__(self, times=(), images=()):
        self.times, self.images = list(times), list(images)

    def __deepcopy__(self, memo):
        return FrameLog(self.times, self.images)


class CameraFrameRecorder(LeafSystem):
    """Renders the full colour frame of `color_camera` (mounted at X_PB on the SceneGraph
    frame `parent_frame`) every `period` s from t = 0 and records it as RGB uint8 (h, w, 3)."""

    def __init__(self, parent_frame: FrameId, X_PB: RigidTransform, color_camera: ColorRenderCamera,
                 *, period: float):
        super().__init__()
        if not period > 0:
            raise ValueError(f"CameraFrameRecorder: period must be > 0, got {period}")
        self._parent, self._X_PB = parent_frame, X_PB
        core = color_camera.core()  # rendered in the head camera's pixel convention (systems/pinhole.py)
        core = RenderCameraCore(core.renderer_name(), render_info(core.intrinsics()), core.clipping(),
                                core.sensor_pose_in_camera_body())
        self._camera = ColorRenderCamera(core, False)  # never shown in a window
        self._query = self.DeclareAbstractInputPort("query_object", Value(QueryObject()))
        self._log = self.DeclareAbstractState(AbstractValue.Make(FrameLog()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._record)

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) of the recorded images."""
        info = self._camera.core().intrinsics()
        return info.height(), info.width()

    def _record(self, context, state):
        with timing.timed("camera_recording"):
            image = self._query.Eval(context).RenderColorImage(self._camera, self._parent, self._X_PB)
            png = png_encode(image.data[:, :, :3])
        old = context.get_abstract_state(self._log).get_value()
        state.get_mutable_abstract_state(self._log).set_value(
            FrameLog(old.times + [context.get_time()], old.images + [png]))

    def frames(self, context) -> tuple[np.ndarray, list]:
        """(times (N,), the N read-only RGB uint8 images (h, w, 3) recorded in `context`, as a
        sequence that decodes each on access: never all of them in memory at once)."""
        log = context.get_abstract_state(self._log).get_value()
        return np.asarray(log.times, float), PngImages(log.images)
