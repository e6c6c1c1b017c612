"""An RGB-D camera that renders only the image regions somebody asked for.

Software rendering on a CPU costs about 0.1 µs per colour pixel (anti-aliasing and shading
passes over the whole frame), so a 640×480 frame costs tens of milliseconds whatever it
shows. The tag detector reads only the pixels around the tags it tracks. This camera takes
that box (the region of interest, ROI) as an input and renders it one of two ways
(docs/camera.md §The render window):

- **direct**: one small image with the full camera's intrinsics shifted by the window's
  corner, so every rendered pixel is the full frame's pixel at the same place. Drake's
  CameraInfo needs the principal point strictly inside the image, so this window is the box
  grown to contain the image centre, then to a multiple of RENDER_SIZE_QUANTUM_PX in width
  and height (the render engine reallocates its framebuffers whenever the size changes,
  which a box that follows a moving tag would make it do at nearly every frame).
- **aimed**, when it renders at most half the direct window's pixels (a tag off the image
  centre): a virtual camera at the same optical centre, turned to face the box, renders it
  around its own principal point, and its pixels are mapped back onto the box
  (systems/aimed_window.py): colour resampled bilinearly, depth converted along each ray.
  It is the same scene seen from the same point, provided the lights do not turn with the
  camera, so the camera is built with `aim=True` only over world-fixed lights
  (diagrams/camera.py).

Pixels outside the rendered region are not rendered: colour (0, 0, 0, 0), depth NaN.
Several boxes (one per tag, as the detector asks) are rendered as that many windows: a box
around each tag, where one box around all of them would span most of the frame.

A real camera sends full frames; the detector crops them at the same box, so it reads the
same scene in simulation and on the robot (docs/camera.md).

  input  query_object         SceneGraph's QueryObject
  input  region_of_interest   4 per box (max_boxes of them): u0, v0, width, height in
                              pixels; a row of width or height <= 0 is unused; no box covering
                              a pixel of the image, or the port unconnected: the whole frame
  output color_image          ImageRgba8U of the full camera size
  output depth_image_32f      ImageDepth32F of the full camera size, metres
"""
from __future__ import annotations

import dataclasses as dc
import typing

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.geometry import (ColorRenderCamera, DepthRange, DepthRenderCamera, FrameId, QueryObject,
                              RenderCameraCore)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem, ValueProducer
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageRgba8U

from common import timing
from systems.aimed_window import AimedWindow, aimed_window, warp_color, warp_depth
from systems.pinhole import (RENDER_PIXEL_OFFSET, Roi, box_inside, clip_roi, full_frame, merge_overlapping,
                             render_info, vector_to_boxes)

# Window sides are multiples of this: the render engine reallocates its framebuffers when
# the size changes (~0.8 ms), which at 16 px happens ~1 frame in 30 in the reach and T-box
# loops (at 32 px as rarely, for a third more pixels per frame).
RENDER_SIZE_QUANTUM_PX = 16


def renderable_roi(roi: Roi, info: CameraInfo) -> Roi:
    """The box `roi` (integer pixels inside the image) grown to hold the renderer's principal
    point (`render_info`'s) strictly inside (a CameraInfo requirement)."""
    u0, v0, w, h = roi
    cx, cy = info.center_x() + RENDER_PIXEL_OFFSET, info.center_y() + RENDER_PIXEL_OFFSET
    u1 = min(info.width(), max(u0 + w, int(np.floor(cx)) + 1))
    v1 = min(info.height(), max(v0 + h, int(np.floor(cy)) + 1))
    u0 = max(0, min(u0, int(np.ceil(cx)) - 1))
    v0 = max(0, min(v0, int(np.ceil(cy)) - 1))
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


@dc.dataclass(frozen=True)
class RenderPlan:
    """How one frame is rendered: `region` (u0, v0, w, h) is the part of the image it fills;
    `aimed` the virtual camera that renders it, or None for a direct window (region itself)."""

    region: Roi
    aimed: typing.Optional[AimedWindow] = None


def render_plan(requested, info: CameraInfo, *, aim: bool) -> RenderPlan:
    """The plan for the requested box (None or a box covering no pixel: the whole frame)."""
    box = None if requested is None else clip_roi(requested, info)
    if box is None:
        return RenderPlan(full_frame(info))
    grown = renderable_roi(box, info)
    direct = RenderPlan(render_window(grown, info))
    if not aim or grown == box:  # the box holds the image centre: the direct window is the box
        return direct
    aimed = aimed_window(box, info, quantum=RENDER_SIZE_QUANTUM_PX)
    w, h = direct.region[2:]
    if 2 * aimed.info.width() * aimed.info.height() > w * h:
        return direct
    return RenderPlan(box, aimed)


def frame_plan(requested, info: CameraInfo, *, aim: bool) -> typing.Tuple[RenderPlan, ...]:
    """The windows of one frame for a region_of_interest vector (rows u0, v0, w, h; None, or
    no row covering a pixel: the whole frame). Overlapping boxes are rendered as their union;
    the direct windows, which all hold the image centre, as one; an aimed box inside it not
    again."""
    boxes = [] if requested is None else [b for b in (clip_roi(r, info) for r in vector_to_boxes(requested)) if b]
    if not boxes:
        return (RenderPlan(full_frame(info)),)
    plans = [render_plan(b, info, aim=aim) for b in merge_overlapping(boxes)]
    direct = [p.region for p in plans if p.aimed is None]
    if len(direct) > 1:  # all hold the image centre, so they overlap: their union is one box
        direct = [render_window(merge_overlapping(direct)[0], info)]
    aimed = [p for p in plans if p.aimed is not None and not any(box_inside(p.region, d) for d in direct)]
    return tuple([RenderPlan(d) for d in direct] + aimed)


class RoiRgbdCamera(LeafSystem):
    """Colour and registered depth of the ROIs on `region_of_interest`; see the module
    docstring. parent_frame: the SceneGraph frame the camera body B is mounted on, X_PB its
    pose there; the colour and depth sensors' poses in B are the cameras' own (registered).
    aim: render boxes off the image centre through a camera turned towards them; only
    where the renderer's lights are fixed in the world (a headlight would turn with it).
    max_boxes: how many boxes `region_of_interest` carries (4 numbers each)."""

    def __init__(self, parent_frame: FrameId, X_PB: RigidTransform, color_camera: ColorRenderCamera,
                 depth_camera: DepthRenderCamera, *, aim: bool = False, max_boxes: int = 1):
        super().__init__()
        self._parent = parent_frame
        self._X_PB = X_PB
        self._color_core = color_camera.core()
        self._depth_core = depth_camera.core()
        self._depth_range = depth_camera.depth_range()
        self._info = self._color_core.intrinsics()
        self._aim = aim
        w, h = self._info.width(), self._info.height()
        if (self._depth_core.intrinsics().width(), self._depth_core.intrinsics().height()) != (w, h):
            raise ValueError("RoiRgbdCamera: colour and depth must have the same size (registered)")
        if aim and not self._color_core.sensor_pose_in_camera_body().IsExactlyEqualTo(
                self._depth_core.sensor_pose_in_camera_body()):
            raise ValueError("RoiRgbdCamera: aim needs the colour and depth sensors at one pose "
                             "(one turned camera renders both)")
        self._query = self.DeclareAbstractInputPort("query_object", Value(QueryObject()))
        if max_boxes < 1:
            raise ValueError(f"RoiRgbdCamera: max_boxes must be >= 1, got {max_boxes}")
        self._roi = self.DeclareVectorInputPort("region_of_interest", 4 * max_boxes)
        # once per requested box: colour and depth of a frame share the plan (and its maps)
        self._plan = self.DeclareCacheEntry(
            "render plan", ValueProducer(allocate=lambda: Value[object](None),
                                         calc=lambda c, v: v.set_value(self._calc_plan(c))),
            prerequisites_of_calc={self._roi.ticket()})
        self.DeclareAbstractOutputPort("color_image", lambda: AbstractValue.Make(ImageRgba8U(w, h)),
                                       self._calc_color)
        self.DeclareAbstractOutputPort("depth_image_32f", lambda: AbstractValue.Make(ImageDepth32F(w, h)),
                                       self._calc_depth)

    @property
    def intrinsics(self) -> CameraInfo:
        return self._info

    @property
    def aims(self) -> bool:
        """Whether boxes off the image centre are rendered through an aimed camera."""
        return self._aim

    def plan(self, context) -> typing.Tuple[RenderPlan, ...]:
        """How this context's frame is rendered: its windows (see `frame_plan`)."""
        return self._plan.Eval(context)

    def regions(self, context) -> typing.List[Roi]:
        """The regions of the image this context's frame fills."""
        return [p.region for p in self.plan(context)]

    def _calc_plan(self, context) -> typing.Tuple[RenderPlan, ...]:
        requested = self._roi.Eval(context) if self._roi.HasValue(context) else None
        return frame_plan(requested, self._info, aim=self._aim)

    def _core(self, core: RenderCameraCore, plan: RenderPlan) -> RenderCameraCore:
        """The render core of the plan's window: the aimed camera's intrinsics and turned
        sensor pose, or the sub-window of the camera's own."""
        if plan.aimed is None:
            return RenderCameraCore(core.renderer_name(), render_info(window_info(self._info, plan.region)),
                                    core.clipping(), core.sensor_pose_in_camera_body())
        X_BV = core.sensor_pose_in_camera_body() @ RigidTransform(RotationMatrix(plan.aimed.R_CV))
        return RenderCameraCore(core.renderer_name(), render_info(plan.aimed.info), core.clipping(), X_BV)

    def _calc_color(self, context, output):
        query = self._query.Eval(context)
        plans = self.plan(context)
        with timing.timed("camera_render"):
            data = output.get_mutable_value().mutable_data
            data[:] = 0
            for plan in plans:
                u0, v0, w, h = plan.region
                camera = ColorRenderCamera(self._core(self._color_core, plan), False)
                window = query.RenderColorImage(camera, self._parent, self._X_PB).data
                data[v0:v0 + h, u0:u0 + w] = window if plan.aimed is None else warp_color(plan.aimed, window)

    def _calc_depth(self, context, output):
        query = self._query.Eval(context)
        plans = self.plan(context)
        with timing.timed("camera_render"):
            data = output.get_mutable_value().mutable_data
            data[:] = np.nan
            for plan in plans:
                u0, v0, w, h = plan.region
                data[v0:v0 + h, u0:u0 + w, 0] = self._render_depth(query, plan)

    def _render_depth(self, query, plan: RenderPlan) -> np.ndarray:
        """The depth (h, w) of one window, metres along the camera's axis."""
        if plan.aimed is None:
            camera = DepthRenderCamera(self._core(self._depth_core, plan), self._depth_range)
            return query.RenderDepthImage(camera, self._parent, self._X_PB).data[:, :, 0]
        # V measures depth along its own axis, z_V = z_C / z_scale: render the range that
        # holds [lo, hi] along every ray, then apply the camera's own range to z_C
        lo, hi = self._depth_range.min_depth(), self._depth_range.max_depth()
        scale_min, scale_max = plan.aimed.z_scale_range()
        camera = DepthRenderCamera(self._core(self._depth_core, plan),
                                   DepthRange(lo / float(scale_max), hi / float(scale_min)))
        z = warp_depth(plan.aimed, query.RenderDepthImage(camera, self._parent, self._X_PB).data)
        z[z < lo] = 0.0        # Drake's "too close"
        z[z > hi] = np.inf     # and "too far"
        return z
