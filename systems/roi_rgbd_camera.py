"""An RGB-D camera that renders only the image regions somebody asked for.

Software rendering on a CPU costs about 0.1 µs per colour pixel (anti-aliasing and shading
passes over the whole frame), so a 640×480 frame costs tens of milliseconds whatever it
shows. The tag detector reads only the pixels around the tags it tracks. This camera takes
box (the region of interest, ROI) as an input and renders it as one small image with the
full camera's intrinsics shifted by the box's corner, so that every rendered pixel equals the
full frame's pixel at the same place (same pose, same focal lengths, same pixel centres).
Pixels outside the rendered window are not rendered: colour (0, 0, 0, 0), depth NaN.

Drake's CameraInfo needs the principal point strictly inside the image, so the box is grown
to contain it (the tags of the tasks lie near the image centre, where the camera is aimed).
The rendered window is the box grown to a multiple of RENDER_SIZE_QUANTUM_PX in width and
height: the render engine reallocates its framebuffers whenever the window's size changes,
which a box that follows a moving tag would make it do at nearly every frame (about 20 % of
a small window's render on llvmpipe). The extra pixels are the full frame's, like the rest.

A real camera sends full frames; the detector crops them at the same box, so it reads the
same pixels in simulation and on the robot (docs/camera.md).

  input  query_object         SceneGraph's QueryObject
  input  region_of_interest   4: u0, v0, width, height in pixels; a width or height <= 0,
                              or the port unconnected: the whole frame
  output color_image          ImageRgba8U of the full camera size
  output depth_image_32f      ImageDepth32F of the full camera size, metres
"""
from __future__ import annotations

import typing

import numpy as np
from pydrake.common.value import AbstractValue, Value

from pydrake.geometry import (ColorRenderCamera, DepthRenderCamera, FrameId, QueryObject,
                              RenderCameraCore)
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageRgba8U

from common import timing

Roi = typing.Tuple[int, int, int, int]  # u0, v0, width, height (pixels)

RENDER_SIZE_QUANTUM_PX = 32


def full_frame(info: CameraInfo) -> Roi:
    return (0, 0, info.width(), info.height())


def renderable_roi(roi, info: CameraInfo) -> Roi:
    """`roi` as integer pixels inside the image, grown to hold the principal point strictly
    inside (a CameraInfo requirement); the whole frame for an empty box."""
    u0, v0, w, h = (float(x) for x in roi)
    if not (w > 0 and h > 0) or not all(np.isfinite([u0, v0, w, h])):
        return full_frame(info)
    cx, cy = info.center_x(), info.center_y()
    u1 = min(info.width(), max(int(np.ceil(u0 + w)), int(np.floor(cx)) + 1))
    v1 = min(info.height(), max(int(np.ceil(v0 + h)), int(np.floor(cy)) + 1))
    u0 = max(0, min(int(np.floor(u0)), int(np.ceil(cx)) - 1))
    v0 = max(0, min(int(np.floor(v0)), int(np.ceil(cy)) - 1))
    return (u0, v0, u1 - u0, v1 - v0)


def render_window(roi: Roi, info: CameraInfo, quantum: int = RENDER_SIZE_QUANTUM_PX) -> Roi:
    """The window rendered for the box `roi` (a `renderable_roi`): grown about its centre to
    a multiple of `quantum` pixels in each direction (the image's size at most), shifted to
    stay inside the image; it contains `roi`, so it contains the principal point too."""
    u0, v0, w, h = roi

    def grow(start, size, limit):
        new = min(limit, -(-size // quantum) * quantum)
        start = start - (new - size) // 2
        return min(max(start, 0), limit - new), new

    u0, w = grow(u0, w, info.width())
    v0, h = grow(v0, h, info.height())
    return (u0, v0, w, h)


def window_info(info: CameraInfo, roi: Roi) -> CameraInfo:
    """Intrinsics of the sub-image `roi` of a camera: same focal lengths, principal point
    moved by the corner, so pixel (u, v) of the window is pixel (u0 + u, v0 + v) of the frame."""
    u0, v0, w, h = roi
    return CameraInfo(width=w, height=h, focal_x=info.focal_x(), focal_y=info.focal_y(),
                      center_x=info.center_x() - u0, center_y=info.center_y() - v0)


class RoiRgbdCamera(LeafSystem):
    """Colour and registered depth of the ROIs on `regions_of_interest`; see the module
    docstring. parent_frame: the SceneGraph frame the camera body B is mounted on, X_PB its
    pose there; the colour and depth sensors' poses in B are the cameras' own (registered)."""

    def __init__(self, parent_frame: FrameId, X_PB: RigidTransform, color_camera: ColorRenderCamera,
                 depth_camera: DepthRenderCamera):
        super().__init__()
        self._parent = parent_frame
        self._X_PB = X_PB
        self._color_core = color_camera.core()
        self._depth_core = depth_camera.core()
        self._depth_range = depth_camera.depth_range()
        self._info = self._color_core.intrinsics()
        w, h = self._info.width(), self._info.height()
        if (self._depth_core.intrinsics().width(), self._depth_core.intrinsics().height()) != (w, h):
            raise ValueError("RoiRgbdCamera: colour and depth must have the same size (registered)")
        self._query = self.DeclareAbstractInputPort("query_object", Value(QueryObject()))
        self._roi = self.DeclareVectorInputPort("region_of_interest", 4)
        self.DeclareAbstractOutputPort("color_image", lambda: AbstractValue.Make(ImageRgba8U(w, h)),
                                       self._calc_color)
        self.DeclareAbstractOutputPort("depth_image_32f", lambda: AbstractValue.Make(ImageDepth32F(w, h)),
                                       self._calc_depth)

    @property
    def intrinsics(self) -> CameraInfo:
        return self._info

    def roi(self, context) -> Roi:
        """The window this context renders: the requested box, grown as `render_window`
        says (the whole frame when the input is unconnected or the box empty)."""
        if not self._roi.HasValue(context):
            return full_frame(self._info)
        return render_window(renderable_roi(self._roi.Eval(context), self._info), self._info)

    def _calc_color(self, context, output):
        query = self._query.Eval(context)
        roi = self.roi(context)
        with timing.timed("camera_render"):
            data = output.get_mutable_value().mutable_data
            data[:] = 0
            u0, v0, w, h = roi
            core = RenderCameraCore(self._color_core.renderer_name(), window_info(self._info, roi),
                                    self._color_core.clipping(), self._color_core.sensor_pose_in_camera_body())
            window = query.RenderColorImage(ColorRenderCamera(core, False), self._parent, self._X_PB)
            data[v0:v0 + h, u0:u0 + w] = window.data

    def _calc_depth(self, context, output):
        query = self._query.Eval(context)
        roi = self.roi(context)
        with timing.timed("camera_render"):
            data = output.get_mutable_value().mutable_data
            data[:] = np.nan
            u0, v0, w, h = roi
            core = RenderCameraCore(self._depth_core.renderer_name(), window_info(self._info, roi),
                                    self._depth_core.clipping(), self._depth_core.sensor_pose_in_camera_body())
            window = query.RenderDepthImage(DepthRenderCamera(core, self._depth_range), self._parent, self._X_PB)
            data[v0:v0 + h, u0:u0 + w] = window.data
