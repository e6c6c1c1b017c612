"""The head camera's render window (systems/roi_rgbd_camera.py): which way a box is rendered,
that a pixel sees the ray its intrinsics say, and that a box rendered through the aimed
camera is the full frame's box: the same depth, the same tag pose, colour equal up to
resampling at edges. Rendered with the real RenderEngineVtk."""
import copy

import numpy as np
import pytest
from pydrake.geometry import RenderEngineVtkParams
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo

from apps.bench_camera import BENCH_TAG_ID, bench_scenario
from diagrams.camera import AddTagDetector, HEAD_CAMERA, head_camera_config, tag_frame_offset
from diagrams.station import MakeStation, station_plant
from diagrams.scenario import load_scenario
from systems.pinhole import boxes_to_vector, clip_roi, intrinsics_matrix
from systems.roi_rgbd_camera import RENDER_SIZE_QUANTUM_PX, frame_plan, render_plan
from systems.tag_detector import vector_to_pose
from test_camera_detector import bench, facing, place_tag  # noqa: F401 (the fixture)

INFO = CameraInfo(width=640, height=480, focal_x=504.0, focal_y=504.0, center_x=319.5, center_y=239.5)


def test_a_box_off_the_centre_is_aimed_and_one_around_it_is_rendered_directly():
    centred = render_plan((280, 200, 80, 70), INFO, aim=True)
    assert centred.aimed is None and centred.region == (280, 195, 80, 80)  # 70 px grown to 16 × 5
    off = render_plan((523, 187, 66, 60), INFO, aim=True)
    assert off.aimed is not None and off.region == (523, 187, 66, 60), "the box itself, not grown"
    W, H = off.aimed.info.width(), off.aimed.info.height()
    assert W % RENDER_SIZE_QUANTUM_PX == 0 and H % RENDER_SIZE_QUANTUM_PX == 0 and W * H <= 96 * 96
    assert render_plan((523, 187, 66, 60), INFO, aim=False).aimed is None, "a headlit scene: direct"
    # barely off the centre: growing it costs less than half again, so it stays direct
    assert render_plan((325, 245, 120, 100), INFO, aim=True).aimed is None
    for nothing in ([0, 0, 0, 0], [700, 10, 50, 50], [np.nan, 0, 10, 10]):
        assert render_plan(nothing, INFO, aim=True).region == (0, 0, 640, 480)
    assert clip_roi((-5.5, 470.2, 20, 30), INFO) == (0, 470, 15, 10)


def test_a_frame_renders_one_window_per_box_merging_the_overlapping_and_the_direct_ones():
    left, right = (40, 60, 60, 50), (520, 300, 70, 60)
    plans = frame_plan(boxes_to_vector([left, right], 3), INFO, aim=True)
    assert [p.region for p in plans] == [left, right] and all(p.aimed is not None for p in plans)
    # two overlapping boxes: their union, once
    plans = frame_plan(boxes_to_vector([(40, 60, 60, 50), (80, 90, 40, 40)], 2), INFO, aim=True)
    assert [p.region for p in plans] == [(40, 60, 80, 70)]
    # two boxes around the centre: one direct window; an aimed box inside it is not rendered again
    assert render_plan((340, 200, 12, 12), INFO, aim=True).aimed is not None
    plans = frame_plan(boxes_to_vector([(300, 200, 30, 30), (330, 250, 20, 20), (340, 200, 12, 12)], 3),
                       INFO, aim=True)
    assert len(plans) == 1 and plans[0].aimed is None
    (u0, v0, w, h), = [p.region for p in plans]
    assert u0 <= 300 and v0 <= 200 and u0 + w >= 350 and v0 + h >= 270
    assert [p.region for p in frame_plan(np.zeros(8), INFO, aim=True)] == [(0, 0, 640, 480)]
    assert [p.region for p in frame_plan(None, INFO, aim=True)] == [(0, 0, 640, 480)]
    with pytest.raises(ValueError, match="3 boxes do not fit a region_of_interest of 2"):
        boxes_to_vector([left, right, left], 2)


def test_the_dishwasher_detector_asks_for_a_box_per_tag_and_the_camera_renders_each():
    """After its first search the dishwasher's detector tracks the tags it saw, one box each,
    and the camera renders those boxes, not one box spanning them."""
    scenario = load_scenario(task="dishwasher")
    station, detector, context = _station(scenario)
    dc = detector.GetMyContextFromRoot(context)
    detector.ExecuteForcedEvents(dc)                                 # the whole-frame search
    seen = [t.id for t in scenario.tags if detector.GetOutputPort(f"tag_{t.id}.tau").Eval(dc)[0] == 0.0]
    assert len(seen) >= 2, seen
    context.SetTime(detector.period)
    mode, boxes, _ = detector.plan_frame(dc)
    assert mode == "track" and len(boxes) == len(seen)
    camera = station.GetSubsystemByName(f"rgbd_sensor_{HEAD_CAMERA}")
    regions = camera.regions(camera.GetMyContextFromRoot(context))
    rendered = sum(w * h for _, _, w, h in regions)
    u0, v0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    u1, v1 = max(b[0] + b[2] for b in boxes), max(b[1] + b[3] for b in boxes)
    assert rendered < 0.5 * (u1 - u0) * (v1 - v0), (regions, boxes)
    detector.ExecuteForcedEvents(dc)
    for tag_id in seen:
        assert detector.GetOutputPort(f"tag_{tag_id}.tau").Eval(dc)[0] == 0.0, tag_id


def _station(scenario):
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario))
    detector = AddTagDetector(builder, station, scenario)
    context = builder.Build().CreateDefaultContext()
    return station, detector, context


def _plane_depth(X_CT, K, uv):
    """Depth along the optical axis of the plane of tag pose X_CT, at pixels uv ((N, 2))."""
    n, p0 = X_CT.rotation().matrix()[:, 2], X_CT.translation()
    rays = np.linalg.solve(K, np.c_[uv, np.ones(len(uv))].T).T
    return (n @ p0) / (rays @ n)


@pytest.mark.parametrize("offset, aimed", [((0.05, 0.02), False), ((0.3, 0.2), True)])
def test_pixels_see_the_rays_of_the_intrinsics_and_aimed_boxes_are_the_full_frames(bench, offset, aimed):
    """Tracking frame of the bench tag, near the centre (direct) and off it (aimed): the depth
    at each pixel is the tag plane's along K⁻¹ [u, v, 1]; the aimed box's colour and depth
    equal the full frame's up to resampling, and the tracked pose is as accurate."""
    X_CT = facing(0.9, tilt_deg=20.0, spin_deg=30.0, offset=offset)
    place_tag(bench, X_CT)
    station, context = bench["station"], bench["context"]
    camera = station.GetSubsystemByName(f"rgbd_sensor_{HEAD_CAMERA}")
    assert camera.aims
    cc, sc = camera.GetMyContextFromRoot(context), station.GetMyContextFromRoot(context)
    K = intrinsics_matrix(camera.intrinsics)
    full = {}
    roi = station.GetInputPort(f"{HEAD_CAMERA}.region_of_interest")
    roi.FixValue(sc, np.zeros(4))                                   # the whole frame
    full["rgb"] = station.GetOutputPort(f"{HEAD_CAMERA}.rgb_image").Eval(sc).data.copy()
    full["depth"] = station.GetOutputPort(f"{HEAD_CAMERA}.depth_image").Eval(sc).data[:, :, 0].copy()
    corners = (K @ np.array([X_CT @ c for c in 0.05 * np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])]).T).T
    corners = corners[:, :2] / corners[:, 2:]
    (u0, v0), (u1, v1) = corners.min(0) - 12, corners.max(0) + 12
    roi.FixValue(sc, [u0, v0, u1 - u0, v1 - v0])                    # the tag's box, as the detector asks
    plan, = camera.plan(cc)
    assert (plan.aimed is not None) == aimed
    rgb = station.GetOutputPort(f"{HEAD_CAMERA}.rgb_image").Eval(sc).data
    depth = station.GetOutputPort(f"{HEAD_CAMERA}.depth_image").Eval(sc).data[:, :, 0]
    bu, bv, bw, bh = plan.region
    # the tag's inner square: a plane; its depth along each pixel's ray
    c = corners.mean(0)
    uv = np.array([(int(c[0]) + du, int(c[1]) + dv) for du in range(-8, 9, 4) for dv in range(-8, 9, 4)])
    expected = _plane_depth(X_CT, K, uv)
    assert np.allclose(full["depth"][uv[:, 1], uv[:, 0]], expected, atol=2e-5)
    assert np.allclose(depth[uv[:, 1], uv[:, 0]], expected, atol=(2e-4 if aimed else 2e-5))
    d_rgb = np.abs(rgb[bv:bv + bh, bu:bu + bw, :3].astype(int) - full["rgb"][bv:bv + bh, bu:bu + bw, :3].astype(int)).max(axis=2)
    d_depth = np.abs(depth[bv:bv + bh, bu:bu + bw] - full["depth"][bv:bv + bh, bu:bu + bw])
    # colour: resampling softens the tag's edges (measured: mean 4.4 levels, 0.3 % of the box
    # over 64 levels, for this close, tilted tag); everything else is the full frame's
    assert np.median(d_rgb) == 0 and np.mean(d_rgb) < 6.0 and np.mean(d_rgb > 64) < 0.01
    assert np.mean(d_depth < 1e-3) > 0.97, "depth: the same surfaces"


def test_the_tracked_pose_through_an_aimed_box_is_as_accurate_as_the_full_frames(bench):
    """A tracking detector on a second bench station: its whole-frame search and its aimed
    tracking frame both pose the tag within 0.5 mm and 0.5°."""
    X_WT = bench["X_WC"] @ facing(0.9, tilt_deg=20.0, spin_deg=30.0, offset=(0.3, 0.2))
    station, detector, context = _station(bench_scenario())
    plant = station_plant(station)
    plant.SetFreeBodyPose(plant.GetMyContextFromRoot(context), plant.GetBodyByName("plate"),
                          X_WT @ tag_frame_offset().inverse())
    dc = detector.GetMyContextFromRoot(context)
    camera = station.GetSubsystemByName(f"rgbd_sensor_{HEAD_CAMERA}")
    context.SetTime(1.0)
    detector.ExecuteForcedEvents(dc)                                # the whole-frame search
    searched = vector_to_pose(detector.GetOutputPort(f"tag_{BENCH_TAG_ID}.pose").Eval(dc))
    context.SetTime(1.0 + detector.period)
    plan, = camera.plan(camera.GetMyContextFromRoot(context))
    assert plan.aimed is not None, "the tracking frame is aimed"
    detector.ExecuteForcedEvents(dc)
    assert detector.GetOutputPort(f"tag_{BENCH_TAG_ID}.tau").Eval(dc)[0] == 0.0
    tracked = vector_to_pose(detector.GetOutputPort(f"tag_{BENCH_TAG_ID}.pose").Eval(dc))
    for X in (searched, tracked):
        assert np.linalg.norm(X.translation() - X_WT.translation()) < 5e-4
        assert np.degrees((X.rotation().inverse() @ X_WT.rotation()).ToAngleAxis().angle()) < 0.5


def test_a_headlit_renderer_is_rendered_directly():
    """A scenario that gives its own engine parameters without lights gets Drake's headlight,
    which turns with the camera: no aimed windows then."""
    scenario = bench_scenario()
    config = copy.deepcopy(head_camera_config(scenario))
    config.renderer_class = RenderEngineVtkParams()
    scenario.cameras = {HEAD_CAMERA: config}
    station, _, _ = _station(scenario)
    assert not station.GetSubsystemByName(f"rgbd_sensor_{HEAD_CAMERA}").aims
