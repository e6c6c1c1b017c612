"""AprilTag 36h11 detector on the head RGB-D camera: world poses of the tags and τ_tag.

The policy and the demonstrator see the scene only through this system (docs/camera.md, paper
§III-A): tags are detected in the colour image (OpenCV's aruco AprilTag 36h11 dictionary),
their 3-D pose comes from the depth image, and camera → world goes through the robot's
*estimated* kinematics (a robot-only plant fed with `robot_state`), never ground truth.

Pose of one tag (systems/tag_pose.estimate_tag_pose):
  1. aruco corners of the black square in the colour image (sub-pixel: line fits to its
     contour);
  2. the depth pixels inside the square, back-projected, and a robust plane fit (least
     squares, then iteratively reweighted against outliers such as an occluding hand's
     edge);
  3. each corner's viewing ray intersected with that plane: four 3-D corners, whose metric
     position does not depend on the tag's apparent size (corner-based PnP alone is biased
     at range: a half-pixel error on a 25 px tag is 2 % of its distance);
  4. the tag frame fitted to the four corners (Kabsch), its normal being the plane's.
  When too few depth pixels are valid (out of the depth range), the tag counts as unseen.

Where it looks (the region of interest, ROI): each frame the detector reads only a box
around each tag it has seen (overlapping boxes merged), at its last world pose projected
through the current estimated camera pose (grown by a margin for its motion in a frame), and
the depth image only when a tag was found there. While some tag has gone unseen for `search_after`, one frame
every `search_period` is read whole, so a tag that moved while unseen is found again; for a
tag lost after it was seen (a hand over it), whose last place the tracking box still reads
every frame, that period doubles after each search that misses, up to SEARCH_PERIOD_MAX, until
every tag is back in view. Before any tag has been seen, only those search frames are read.
The simulated camera renders only the boxes (systems/roi_rgbd_camera.py); a real camera's
full frame is cropped at the same boxes, so the detector reads the same scene in both.

System (discrete update at the camera rate, everything in its state, no hidden globals):
  inputs   color_image (ImageRgba8U), depth_image (ImageDepth32F, m), robot_state
           ([q, v] of the robot model, floating base first: the station's robot.state_estimated)
  outputs  tag_<id>.pose  [x, y, z, qw, qx, qy, qz] latest world pose (held while unseen;
                          [0, 0, 0, 1, 0, 0, 0] before the first detection)
           tag_<id>.tau   [seconds since the last detection], clamped at `max_tau` (20 s),
                          `max_tau` before the first detection
           region_of_interest  4 per tag: [u0, v0, width, height] of each box the next
                          frame reads, in pixels, unused rows 0 (all 0: the whole frame);
                          wire it to the camera's region_of_interest input so that only
                          these boxes are rendered
"""
from __future__ import annotations

import typing

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageRgba8U

from common import signals, timing
from systems.apriltag import check_tag_id
from systems.plant_scratch import DeclarePlantScratchCache
from systems.poses import pose_to_vector, vector_to_pose
from systems.pinhole import (box_inside, boxes_to_vector, clip_roi, full_frame, intrinsics_matrix,
                             merge_overlapping)
from systems.tag_pose import (detect_tags, find_tag_corners, make_aruco_detector,  # noqa: F401 (re-exported)
                              projected_box, shared_aruco_detector, tag_poses_from_corners)

MAX_TAU = 20.0  # s, the clamp of τ_tag (paper Table I)
POSE_SIZE = 7
_STATE_PER_TAG = POSE_SIZE + 2  # pose, time of the last detection, detected-once flag
# A tag's box grows by this fraction of its projected size, at least ROI_MARGIN_PX pixels:
# room for a pushed box or a swaying head between two frames. Measured in the scripted
# loops, the box predicted from a tag's last pose (through the current camera estimate) lies
# within 1.6 % of the tag's size of the box it is then seen at in reach and T-box, 2.9 % in
# the dishwasher (drawers pushed); a lost tag is searched for in whole frames (SEARCH_AFTER).
# docs/performance.md §Camera render.
ROI_MARGIN = 0.10
ROI_MARGIN_PX = 8
SEARCH_AFTER = 0.1  # s unseen before whole frames are searched for a tag
SEARCH_PERIOD = 0.5  # s between two whole-frame searches
# A tag lost after it was seen (a hand over it) is looked for in its tracking box every frame;
# the whole-frame searches for it then slow down, doubling up to this period, until it is back.
SEARCH_PERIOD_MAX = 2.0
# A tracking box is read with one adaptive-threshold window sized from the tag it expects,
# where aruco's default runs three (3, 13, 23 px) for tags of unknown size: a seventh to a
# third of the decoding's CPU and the same tags found, for corners a little less exact than
# the 3 px window's (docs/performance.md §Tag detection). Tags expected smaller than this (the
# quad's short side; modules < 4.8 px) keep the three: there one window misses ~1 % of the
# tags that the 3 px window finds.
MIN_TRACKED_SIDE_PX = 48.0
THRESHOLD_WINDOW_RANGE = (7, 23)  # px, odd: the tracking windows' bounds
_NO_POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


class FramePlan(typing.NamedTuple):
    """What one frame reads (TagDetector.plan_frame)."""

    mode: str                                  # "search", "track" or "idle"
    boxes: typing.Tuple[typing.Tuple[int, int, int, int], ...]  # (u0, v0, w, h) each
    windows: typing.Tuple[typing.Optional[int], ...]  # each box's threshold window (None: aruco's)


_IDLE = FramePlan("idle", (), ())


def _box_window(merged, boxes, windows) -> typing.Optional[int]:
    """The threshold window of a merged box: its tags' one window, or None (aruco's default
    windows) when they expect different ones."""
    mine = {w for b, w in zip(boxes, windows) if box_inside(b, merged)}
    return mine.pop() if len(mine) == 1 else None


def tracking_threshold_window(side_px: float) -> typing.Optional[int]:
    """The adaptive-threshold window (odd, pixels) for a tag expected at `side_px` pixels
    (the short side of its projected box), or None (aruco's default windows) below
    MIN_TRACKED_SIDE_PX. About two of the tag's ten modules: dark and light cells both fall
    inside, so the local mean sits between them."""
    if not side_px >= MIN_TRACKED_SIDE_PX:
        return None
    lo, hi = THRESHOLD_WINDOW_RANGE
    return min(max(int(round(side_px / 5.0)) | 1, lo), hi)


class TagDetector(LeafSystem):
    """Detects the configured AprilTags at the camera rate; see the module docstring.

    plant: a robot-only MultibodyPlant (finalized) whose [q, v] is `robot_state`;
    camera_frame: the frame of `plant` the camera is mounted on, X_FC the colour camera's
    pose in it (depth registered to colour); info: the colour intrinsics;
    tags: [(id, size)]."""

    def __init__(self, plant: MultibodyPlant, camera_frame, X_FC: RigidTransform, info: CameraInfo,
                 tags: typing.Sequence[typing.Tuple[int, float]], *, period: float = 1.0 / 30.0,
                 max_tau: float = MAX_TAU, depth_range=(0.25, 5.46)):
        super().__init__()
        ids = []
        for k, (tag_id, size) in enumerate(tags):
            tag_id = check_tag_id(tag_id, f"tags[{k}]")
            if tag_id in ids:
                raise ValueError(f"tags[{k}]: tag id {tag_id} is configured twice")
            if not size > 0:
                raise ValueError(f"tags[{k}]: size must be > 0 m, got {size}")
            ids.append(tag_id)
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        self._ids = ids
        self._sizes = {int(i): float(s) for i, s in tags}
        self._plant = plant
        self._frame = camera_frame
        self._X_FC = X_FC
        self._info = info
        self._max_tau = float(max_tau)
        self._depth_range = tuple(depth_range)
        self.period = float(period)

        w, h = info.width(), info.height()
        self._color_port = self.DeclareAbstractInputPort("color_image", Value(ImageRgba8U(w, h)))
        self._depth_port = self.DeclareAbstractInputPort("depth_image", Value(ImageDepth32F(w, h)))
        nx = plant.num_positions() + plant.num_velocities()
        self._state_port = self.DeclareVectorInputPort("robot_state", nx)

        # per tag: pose, time of the last detection, detected-once flag; then the period of the
        # whole-frame searches for tags lost after being seen, and the time of the last
        # whole-frame search (-inf: none yet)
        x0 = np.zeros(_STATE_PER_TAG * len(ids) + 2)
        for k in range(len(ids)):
            x0[k * _STATE_PER_TAG:k * _STATE_PER_TAG + POSE_SIZE] = _NO_POSE
        x0[-2:] = SEARCH_PERIOD, -np.inf
        self._state_index = self.DeclareDiscreteState(x0)
        self._K = intrinsics_matrix(info)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        # A detection on demand (tests): ExecuteForcedEvents(context). It marks the state's
        # dependents out of date first, so the frame is rendered anew; bench camera times frames
        # with EvalUniquePeriodicDiscreteUpdate instead, as the simulator runs them.
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        for k, tag_id in enumerate(ids):
            self.DeclareVectorOutputPort(
                signals.tag_pose(tag_id), POSE_SIZE, lambda c, o, k=k: self._calc_pose(c, o, k),
                prerequisites_of_calc={self.xd_ticket()})
            self.DeclareVectorOutputPort(
                signals.tag_tau(tag_id), 1, lambda c, o, k=k: self._calc_tau(c, o, k),
                prerequisites_of_calc={self.xd_ticket(), self.time_ticket()})

        self._X_WC_cache = DeclarePlantScratchCache(self, "X_WC", plant, self._calc_X_WC,
                                                    {self._state_port.ticket()})
        # the next frame's plan, once per (state, time, robot state): the camera reads it on
        # the region_of_interest port, the update to decide what to read
        self._plan_cache = self.DeclareCacheEntry(
            "frame plan", ValueProducer(allocate=lambda: Value[object](_IDLE),
                                        calc=lambda c, v: v.set_value(self._plan_frame(c))),
            prerequisites_of_calc={self.xd_ticket(), self.time_ticket(), self._state_port.ticket()})
        self.DeclareVectorOutputPort(
            "region_of_interest", 4 * len(ids), lambda c, o: o.SetFromVector(self._roi_vector(c)),
            prerequisites_of_calc={self._plan_cache.ticket()})

    @property
    def tag_ids(self) -> typing.List[int]:
        return list(self._ids)

    def plan_frame(self, context) -> "FramePlan":
        """What the next frame reads: a FramePlan "search" (the whole frame), "track" (a box
        around each tag in view, overlapping ones merged, each with the threshold window of the
        tags it expects) or "idle" when no tag has been seen yet and no search is due, or none
        of those seen projects into the image."""
        return self._plan_cache.Eval(context)

    def _plan_frame(self, context):
        x = context.get_discrete_state(self._state_index).value()
        t = context.get_time()
        seen = [x[k * _STATE_PER_TAG + POSE_SIZE + 1] > 0.5 for k in range(len(self._ids))]
        last = [x[k * _STATE_PER_TAG + POSE_SIZE] for k in range(len(self._ids))]
        missing = [not s_ or t - l > SEARCH_AFTER + 1e-9 for s_, l in zip(seen, last)]
        period = SEARCH_PERIOD if any(m and not s_ for m, s_ in zip(missing, seen)) else x[-2]
        if any(missing) and t - x[-1] >= period - 1e-9:
            return FramePlan("search", (full_frame(self._info),), (None,))
        if not any(seen):
            return _IDLE
        X_CW = self._camera_pose(context).inverse()
        boxes, windows = [], []
        for k, tag_id in enumerate(self._ids):
            if seen[k]:
                X_WT = vector_to_pose(x[k * _STATE_PER_TAG:k * _STATE_PER_TAG + POSE_SIZE])
                b = projected_box(X_CW @ X_WT, self._sizes[tag_id], self._K)
                if b is None:
                    continue
                u0, v0, u1, v1 = b
                m_u = max(ROI_MARGIN_PX, ROI_MARGIN * (u1 - u0))
                m_v = max(ROI_MARGIN_PX, ROI_MARGIN * (v1 - v0))
                box = clip_roi((u0 - m_u, v0 - m_v, u1 - u0 + 2 * m_u, v1 - v0 + 2 * m_v), self._info)
                if box is not None:
                    boxes.append(box)
                    windows.append(tracking_threshold_window(min(u1 - u0, v1 - v0)))
        if not boxes:
            return _IDLE
        merged = tuple(merge_overlapping(boxes))
        return FramePlan("track", merged, tuple(_box_window(m, boxes, windows) for m in merged))

    def _roi_vector(self, context) -> np.ndarray:
        plan = self.plan_frame(context)
        return boxes_to_vector(plan.boxes if plan.mode == "track" else (), len(self._ids))

    def _calc_X_WC(self, context, scratch):
        self._plant.SetPositions(scratch.plant_context,
                                 self._state_port.Eval(context)[:self._plant.num_positions()])
        scratch.value = self._frame.CalcPoseInWorld(scratch.plant_context) @ self._X_FC

    def _camera_pose(self, context) -> RigidTransform:
        """X_WC from this context's estimated robot state (robot-only kinematics), computed
        once per state."""
        return self._X_WC_cache.Eval(context).value

    def _image(self, context, port, name: str, kind):
        """The image on `port` (pulling it renders it), checked against the camera's size."""
        img = port.Eval(context)
        w, h = self._info.width(), self._info.height()
        if not isinstance(img, kind):
            raise ValueError(f"TagDetector input {name}: expected {kind.__name__}, "
                             f"got {type(img).__name__}")
        if (img.width(), img.height()) != (w, h):
            raise ValueError(f"TagDetector input {name}: expected a {w}×{h} image (the "
                             f"camera's size), got {img.width()}×{img.height()}")
        return img.data

    def _update(self, context, discrete_state):
        x = np.array(context.get_discrete_state(self._state_index).value())
        mode, boxes, windows = self.plan_frame(context)
        if mode == "idle":  # nothing to look at: the camera renders nothing
            discrete_state.get_mutable_vector(self._state_index).SetFromVector(x)
            return
        t = context.get_time()
        if mode == "search":
            x[-1] = t
        rgb = self._image(context, self._color_port, "color_image", ImageRgba8U)
        found = {}
        with timing.timed("tag_detection"):
            for box, window in zip(boxes, windows):
                for i, c in find_tag_corners(rgb, self._info, self._sizes, shared_aruco_detector(window), box).items():
                    found.setdefault(i, c)
        detections = {}
        if found:  # the depth image is read (rendered) only where a tag was found
            depth = self._image(context, self._depth_port, "depth_image", ImageDepth32F)
            with timing.timed("tag_detection"):
                detections = tag_poses_from_corners(found, depth, self._info, self._sizes, self._depth_range)
        if len(detections) == len(self._ids):
            x[-2] = SEARCH_PERIOD  # all back in view: the next loss is searched for at once
        elif mode == "search":
            x[-2] = min(2.0 * x[-2], SEARCH_PERIOD_MAX)
        if detections:
            X_WC = self._camera_pose(context)
            for k, tag_id in enumerate(self._ids):
                if tag_id in detections:
                    s = k * _STATE_PER_TAG
                    x[s:s + POSE_SIZE] = pose_to_vector(X_WC @ detections[tag_id].X_CT, qw_nonnegative=True)
                    x[s + POSE_SIZE] = t
                    x[s + POSE_SIZE + 1] = 1.0
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(x)

    def _calc_pose(self, context, output: BasicVector, k: int):
        s = k * _STATE_PER_TAG
        output.SetFromVector(context.get_discrete_state(self._state_index).value()[s:s + POSE_SIZE])

    def _calc_tau(self, context, output: BasicVector, k: int):
        x = context.get_discrete_state(self._state_index).value()
        s = k * _STATE_PER_TAG
        if x[s + POSE_SIZE + 1] < 0.5:
            tau = self._max_tau
        else:
            tau = float(np.clip(context.get_time() - x[s + POSE_SIZE], 0.0, self._max_tau))
        output.SetFromVector([tau])
