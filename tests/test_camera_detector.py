"""Head tag camera: tags rendered by RenderEngineVtk are detected with cm/deg accuracy from
the depth image, τ_tag grows while a tag is unseen and resets on re-detection, bad inputs
get errors that name them."""
import os

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import GetScopedFrameByName
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from apps.bench_camera import BENCH_TAG_ID, BENCH_TAG_SIZE, bench_scenario
from common.errors import UserError
from diagrams.camera import (AddTagDetector, MakeTagDetector, head_camera_config,
                             tag_frame_offset)
from diagrams.loop_builder import holding_command
from diagrams.scenario import load_scenario
from diagrams.station import MakeStation, station_plant
from diagrams.tasks import task_names
from systems.roi_rgbd_camera import RENDER_SIZE_QUANTUM_PX, renderable_roi
from systems.tag_detector import MAX_TAU, detect_tags, vector_to_pose


@pytest.fixture(scope="module")
def bench():
    """The bench scene (standing robot, a tag on a free plate) with its detector."""
    scenario = bench_scenario()
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario))
    # whole frames: the tests move the tag anywhere between two frames
    detector = AddTagDetector(builder, station, scenario, region_of_interest=False)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(context)
    config = head_camera_config(scenario)
    X_WC = GetScopedFrameByName(plant, config.X_PB.base_frame).CalcPoseInWorld(pc) @ \
        config.X_PB.GetDeterministicValue()
    return dict(scenario=scenario, station=station, detector=detector, context=context,
                plant=plant, pc=pc, X_WC=X_WC, dc=detector.GetMyContextFromRoot(context),
                plate=plant.GetBodyByName("plate"))


def place_tag(b, X_CT: RigidTransform) -> RigidTransform:
    """Puts the bench tag at X_CT in the true camera frame; returns its true world pose."""
    X_WT = b["X_WC"] @ X_CT
    b["plant"].SetFreeBodyPose(b["pc"], b["plate"], X_WT @ tag_frame_offset().inverse())
    return X_WT


def facing(distance, tilt_deg=0.0, spin_deg=0.0, offset=(0.0, 0.0)) -> RigidTransform:
    """A tag `distance` ahead of the camera, facing it, tilted and spun."""
    R = RotationMatrix.MakeXRotation(np.pi) @ RotationMatrix(RollPitchYaw(
        np.radians([tilt_deg, 0.0, spin_deg])))
    return RigidTransform(R, [offset[0], offset[1], distance])


def detect_at(b, t):
    """One frame at time t (after the fixture's previous frames: a tag placed anew is found
    by the detector's whole-frame search)."""
    t += b.setdefault("clock", 0.0)
    b["clock"] = t
    b["context"].SetTime(t)
    b["detector"].ExecuteForcedEvents(b["dc"])
    d = b["detector"]
    pose = d.GetOutputPort(f"tag_{BENCH_TAG_ID}.pose").Eval(b["dc"])
    tau = d.GetOutputPort(f"tag_{BENCH_TAG_ID}.tau").Eval(b["dc"])[0]
    return vector_to_pose(pose), tau


# Far tags are placed above the image centre: 1.9 m down the optical axis is under the floor.
@pytest.mark.parametrize("distance, tilt, spin, up", [(0.7, 20.0, 30.0, 0.04), (1.9, 35.0, -110.0, 0.5)])
def test_rendered_tag_pose_within_1cm_and_3deg(bench, distance, tilt, spin, up):
    X_WT = place_tag(bench, facing(distance, tilt, spin, offset=(0.05, -up)))
    X, tau = detect_at(bench, 1.0)
    assert tau == 0.0, "the tag in full view was not detected"
    assert np.linalg.norm(X.translation() - X_WT.translation()) < 0.01
    angle = (X.rotation().inverse() @ X_WT.rotation()).ToAngleAxis().angle()
    assert np.degrees(angle) < 3.0


def test_depth_removes_the_range_bias_of_corner_pnp(bench):
    """At 1.9 m the depth-based pose is far better than the corners' PnP alone."""
    import cv2

    X_WT = place_tag(bench, facing(1.9, 10.0, 15.0, offset=(0.0, -0.5)))
    X, tau = detect_at(bench, 2.0)
    sc = bench["station"].GetMyContextFromRoot(bench["context"])
    rgb = bench["station"].GetOutputPort("head_camera.rgb_image").Eval(sc).data
    depth = bench["station"].GetOutputPort("head_camera.depth_image").Eval(sc).data
    info = head_camera_config(bench["scenario"]).MakeCameras()[0].core().intrinsics()
    dets = detect_tags(rgb, depth, info, {BENCH_TAG_ID: BENCH_TAG_SIZE})
    s = BENCH_TAG_SIZE / 2
    model = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]])
    K = np.array([[info.focal_x(), 0, info.center_x()], [0, info.focal_y(), info.center_y()], [0, 0, 1]])
    ok, _, tvec = cv2.solvePnP(model, dets[BENCH_TAG_ID].corners_px, K, None,
                               flags=cv2.SOLVEPNP_IPPE_SQUARE)
    assert ok
    true_C = (bench["X_WC"].inverse() @ X_WT).translation()
    err_depth = np.linalg.norm(X.translation() - X_WT.translation())
    err_pnp = np.linalg.norm(tvec.ravel() - true_C)
    assert err_depth < 0.01 and err_depth < err_pnp


def test_tau_grows_while_unseen_holds_the_pose_and_resets(bench):
    d = MakeTagDetector(bench["scenario"])
    ctx = d.CreateDefaultContext()
    pose_port, tau_port = d.GetOutputPort(f"tag_{BENCH_TAG_ID}.pose"), d.GetOutputPort(f"tag_{BENCH_TAG_ID}.tau")
    # Before any detection: τ = 20 s, pose = identity at the origin.
    assert tau_port.Eval(ctx)[0] == MAX_TAU
    assert np.array_equal(pose_port.Eval(ctx), [0, 0, 0, 1, 0, 0, 0])

    sc = bench["station"].GetMyContextFromRoot(bench["context"])
    state = bench["station"].GetOutputPort("robot.state_estimated").Eval(sc)
    d.GetInputPort("robot_state").FixValue(ctx, state)

    def frame(visible: bool):
        place_tag(bench, facing(1.0, 15.0, 40.0) if visible else
                  RigidTransform([0.0, 0.0, -3.0]))  # behind the camera: out of view
        rgb = bench["station"].GetOutputPort("head_camera.rgb_image").Eval(sc)
        depth = bench["station"].GetOutputPort("head_camera.depth_image").Eval(sc)
        d.GetInputPort("color_image").FixValue(ctx, rgb)
        d.GetInputPort("depth_image").FixValue(ctx, depth)

    frame(True)
    ctx.SetTime(1.0)
    d.ExecuteForcedEvents(ctx)
    seen_pose = np.array(pose_port.Eval(ctx))
    assert tau_port.Eval(ctx)[0] == 0.0
    ctx.SetTime(1.25)
    assert tau_port.Eval(ctx)[0] == pytest.approx(0.25)

    frame(False)
    for t in (2.0, 3.5):
        ctx.SetTime(t)
        d.ExecuteForcedEvents(ctx)
        assert tau_port.Eval(ctx)[0] == pytest.approx(t - 1.0)
        assert np.array_equal(pose_port.Eval(ctx), seen_pose), "the last pose must be held"
    ctx.SetTime(60.0)
    d.ExecuteForcedEvents(ctx)
    assert tau_port.Eval(ctx)[0] == MAX_TAU  # clamped

    frame(True)
    ctx.SetTime(61.0)
    d.ExecuteForcedEvents(ctx)
    assert tau_port.Eval(ctx)[0] == 0.0


def test_camera_to_world_uses_the_estimated_robot_state_not_ground_truth(bench):
    """Shift the *estimated* floating base by 10 cm: the world pose moves with it."""
    X_WT = place_tag(bench, facing(1.0, 10.0, 20.0))
    sc = bench["station"].GetMyContextFromRoot(bench["context"])
    d = MakeTagDetector(bench["scenario"])
    ctx = d.CreateDefaultContext()
    d.GetInputPort("color_image").FixValue(ctx, bench["station"].GetOutputPort("head_camera.rgb_image").Eval(sc))
    d.GetInputPort("depth_image").FixValue(ctx, bench["station"].GetOutputPort("head_camera.depth_image").Eval(sc))
    state = np.array(bench["station"].GetOutputPort("robot.state_estimated").Eval(sc))
    state[4:7] += [0.10, 0.0, 0.0]  # base position (after the quaternion)
    d.GetInputPort("robot_state").FixValue(ctx, state)
    d.ExecuteForcedEvents(ctx)
    X = vector_to_pose(d.GetOutputPort(f"tag_{BENCH_TAG_ID}.pose").Eval(ctx))
    assert np.allclose(X.translation() - X_WT.translation(), [0.10, 0.0, 0.0], atol=0.005)


def test_detector_runs_at_the_detection_rate_in_closed_loop():
    """Reach station, posture hold, 0.3 s: the platform tag is detected on every frame the
    detector reads (the scenario's tag_detection_rate, 10 Hz, of the 30 Hz head camera), so
    τ never exceeds one detection period."""
    scenario = load_scenario(task="reach")
    assert head_camera_config(scenario).fps == 30.0  # the documented head camera (Femto Bolt-class)
    fps = scenario.tag_detection_rate
    assert fps == 10.0
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario))
    plant = station_plant(station)
    hold = builder.AddSystem(ConstantVectorSource(holding_command(plant, scenario)))
    builder.Connect(hold.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    detector = AddTagDetector(builder, station, scenario)
    sim = Simulator(builder.Build())
    tau_port = detector.GetOutputPort("tag_0.tau")
    samples = []  # (t, τ) after every simulator step

    def monitor(root):
        samples.append((root.get_time(), tau_port.Eval(detector.GetMyContextFromRoot(root))[0]))
        return EventStatus.Succeeded()

    sim.set_monitor(monitor)
    sim.AdvanceTo(0.3)
    t, tau = np.array(samples).T
    assert t[0] == 0.0 and tau[0] == MAX_TAU  # at initialisation, before the first frame
    t, tau = t[1:], tau[1:]
    assert len(t) > 30 and t[0] > 0 and t[-1] == pytest.approx(0.3)
    assert np.all(tau >= 0.0) and tau.max() <= 1.0 / fps + 1e-6, "a frame read went undetected"
    # the detection times (t - τ): one per frame read, 1/rate apart, from t = 0
    detections = np.unique(np.round(t - tau, 6))
    assert detections[0] == 0.0 and len(detections) == int(0.3 * fps + 1e-6)
    assert np.allclose(np.diff(detections), 1.0 / fps, atol=1e-6)
    ctx = sim.get_context()
    dc = detector.GetMyContextFromRoot(ctx)
    X = vector_to_pose(detector.GetOutputPort("tag_0.pose").Eval(dc))
    pc = plant.GetMyContextFromRoot(ctx)
    X_true = GetScopedFrameByName(plant, "reach_platforms::tag_site").CalcPoseInWorld(pc) @ tag_frame_offset()
    assert np.linalg.norm(X.translation() - X_true.translation()) < 0.01


@pytest.mark.slow
def test_every_task_station_exports_the_camera_and_its_tags_are_in_view():
    for task in task_names():
        scenario = load_scenario(task=task)
        station = MakeStation(scenario)
        ctx = station.CreateDefaultContext()
        rgb = station.GetOutputPort("head_camera.rgb_image").Eval(ctx)
        depth = station.GetOutputPort("head_camera.depth_image").Eval(ctx)
        assert (rgb.width(), rgb.height()) == (640, 480) and isinstance(depth, ImageDepth32F)
        info = head_camera_config(scenario).MakeCameras()[0].core().intrinsics()
        found = detect_tags(rgb.data, depth.data, info, {t.id: t.size for t in scenario.tags})
        # The first tag of every task is seen from the initial posture (the dishwasher's
        # lower drawer tag is hidden by the open upper drawer until that one is closed).
        assert scenario.tags[0].id in found, task


def test_dishwasher_lower_drawer_tag_shows_once_the_upper_drawer_is_closed():
    scenario = load_scenario(task="dishwasher")
    station = MakeStation(scenario)
    plant = station_plant(station)
    ctx = station.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(ctx)
    info = head_camera_config(scenario).MakeCameras()[0].core().intrinsics()
    sizes = {t.id: t.size for t in scenario.tags}

    def seen():
        rgb = station.GetOutputPort("head_camera.rgb_image").Eval(ctx).data
        depth = station.GetOutputPort("head_camera.depth_image").Eval(ctx).data
        return set(detect_tags(rgb, depth, info, sizes))

    assert seen() == {3, 4}  # the open upper drawer hides the lower drawer's tag
    plant.GetJointByName("upper_drawer_slide").set_translation(pc, 0.0)
    assert seen() == {3, 4, 5}
    plant.GetJointByName("lower_drawer_slide").set_translation(pc, 0.0)
    assert seen() == {3, 4, 5}


# --- bad inputs -------------------------------------------------------------------------

def test_wrong_image_size_is_an_error_naming_the_port(bench):
    d = MakeTagDetector(bench_scenario())
    ctx = d.CreateDefaultContext()
    d.GetInputPort("robot_state").FixValue(ctx, np.zeros(d.GetInputPort("robot_state").size()))
    d.GetInputPort("color_image").FixValue(ctx, ImageRgba8U(320, 240))
    d.GetInputPort("depth_image").FixValue(ctx, ImageDepth32F(640, 480))
    with pytest.raises(ValueError, match=r"color_image.*640×480.*320×240"):
        d.ExecuteForcedEvents(ctx)
    # the depth image is read where a tag is seen: a colour frame with the tag in view
    place_tag(bench, facing(1.0))
    sc = bench["station"].GetMyContextFromRoot(bench["context"])
    d.GetInputPort("color_image").FixValue(ctx, bench["station"].GetOutputPort("head_camera.rgb_image").Eval(sc))
    d.GetInputPort("depth_image").FixValue(ctx, ImageDepth32F(640, 400))
    with pytest.raises(ValueError, match=r"depth_image.*640×480.*640×400"):
        d.ExecuteForcedEvents(ctx)


def test_wrong_image_type_is_an_error_naming_it():
    info = head_camera_config(bench_scenario()).MakeCameras()[0].core().intrinsics()
    depth = np.zeros((480, 640, 1), np.float32)
    with pytest.raises(ValueError, match=r"color_image.*uint8.*float64"):
        detect_tags(np.zeros((480, 640, 4)), depth, info, {0: 0.1})
    with pytest.raises(ValueError, match=r"depth_image.*float32.*uint16"):
        detect_tags(np.zeros((480, 640, 4), np.uint8), depth.astype(np.uint16), info, {0: 0.1})
    # In a diagram, a colour image wired to the depth input is refused naming both ports.
    scenario = bench_scenario()
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario))
    detector = builder.AddNamedSystem("tag_detector", MakeTagDetector(scenario))
    with pytest.raises(RuntimeError, match=r"head_camera.rgb_image.*depth_image"):
        builder.Connect(station.GetOutputPort("head_camera.rgb_image"), detector.GetInputPort("depth_image"))


@pytest.mark.parametrize("tags, field", [
    ("[{id: 587, frame: 'reach_platforms::tag_site'}]", r"tags\[0\]\.id: 587 is not an AprilTag"),
    ("[{id: -1, frame: 'reach_platforms::tag_site'}]", r"tags\[0\]\.id: -1 is not an AprilTag"),
    ("[{id: 0, frame: 'reach_platforms::tag_site'}, {id: 0, frame: 'reach_platforms::left_top'}]",
     r"tags\[1\]\.id: tag id 0 is declared twice"),
    ("[{id: 1, frame: 'reach_platforms::no_such_frame'}]", r"tags\[0\]\.frame.*no_such_frame"),
])
def test_bad_tag_in_a_scenario_is_a_user_error_naming_the_field(tmp_path, tags, field):
    with open(os.path.join(os.path.dirname(__file__), "..", "diagrams", "scenarios", "reach.yaml")) as f:
        text = f.read().split("\ntags:")[0]
    path = tmp_path / "bad.yaml"
    path.write_text(text + f"\ntags: {tags}\n")
    with pytest.raises(UserError, match=field):
        MakeStation(load_scenario(filename=str(path)))


def test_cli_reports_a_bad_tag_id_in_one_line(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "bad.yaml"
    path.write_text("task: reach\ntags:\n- {id: 4000, frame: 'reach_platforms::tag_site'}\n")
    root = os.path.join(os.path.dirname(__file__), "..")
    r = subprocess.run([sys.executable, "run.py", "sim", "--task", "reach", "--scenario", str(path),
                        "--no-meshcat", "--duration", "0.1"], cwd=root, capture_output=True, text=True)
    assert r.returncode == 2
    assert "tags[0].id: 4000 is not an AprilTag tag36h11 id" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args, message", [
    (["--save-frame", "/no/such/dir/frame.png"], "--save-frame: '/no/such/dir/frame.png': directory '/no/such/dir' does not exist"),
    (["--save-frame", "frame.jpg"], "must end in .png"),
    (["--placements", "0"], "--placements: expected an integer ≥ 1, got 0"),
])
def test_bench_camera_bad_arguments_fail_fast_in_one_line(args, message):
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), "..")
    import resource

    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run([sys.executable, "run.py", "bench", "camera", *args], cwd=root,
                       capture_output=True, text=True, timeout=60)
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    assert message in lines[0] and "Traceback" not in r.stderr
    # fast: refused while parsing, before a renderer or a sweep starts (each costs seconds)
    assert (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime) < 5


def test_the_camera_renders_only_the_detectors_box_and_its_pixels_are_the_full_frames():
    """Reach station: after the first (whole-frame) search, the detector asks for a box
    around the tag; the camera renders only that box, pixel for pixel the full frame's, and
    the tracked pose equals the whole-frame one."""
    scenario = load_scenario(task="reach")
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario))
    detector = AddTagDetector(builder, station, scenario)
    context = builder.Build().CreateDefaultContext()
    sc, dc = station.GetMyContextFromRoot(context), detector.GetMyContextFromRoot(context)
    roi = detector.GetOutputPort("region_of_interest")
    assert np.array_equal(roi.Eval(dc), [0, 0, 0, 0])  # nothing seen yet: the whole frame
    full_rgb = station.GetOutputPort("head_camera.rgb_image").Eval(sc).data.copy()
    detector.ExecuteForcedEvents(dc)
    searched = np.array(detector.GetOutputPort("tag_0.pose").Eval(dc))
    context.SetTime(detector.period)
    b0, c0, bw, bh = (int(x) for x in roi.Eval(dc))
    camera = station.GetSubsystemByName("rgbd_sensor_head_camera")
    (u0, v0, w, h), = camera.regions(camera.GetMyContextFromRoot(context))
    assert u0 <= b0 and v0 <= c0 and b0 + bw <= u0 + w and c0 + bh <= v0 + h, "the window holds the box"
    q = RENDER_SIZE_QUANTUM_PX
    _, _, gw, gh = renderable_roi((b0, c0, bw, bh), camera.intrinsics)  # the box grown to the centre
    assert w % q == 0 and h % q == 0 and w - gw < q and h - gh < q, "grown to the size quantum"
    assert 0 < w * h < 0.1 * 640 * 480, "the tracking window is a small part of the frame"
    rgb = station.GetOutputPort("head_camera.rgb_image").Eval(sc).data
    depth = station.GetOutputPort("head_camera.depth_image").Eval(sc).data[:, :, 0]
    inside = np.zeros(depth.shape, bool)
    inside[v0:v0 + h, u0:u0 + w] = True
    assert np.all(np.isnan(depth[~inside])) and np.all(rgb[~inside] == 0), "only the window is rendered"
    # the same pixels as the full frame (the anti-aliasing pass may differ near the window's
    # edge, where it sees no neighbours, and an edge that passes through a pixel centre may
    # fall to either side: the window's projection is the frame's, rounded differently)
    diff = np.abs(rgb[v0:v0 + h, u0:u0 + w].astype(int) - full_rgb[v0:v0 + h, u0:u0 + w].astype(int)).max(axis=2)
    assert np.mean(diff > 2) < 0.01 and np.mean(diff[8:-8, 8:-8] > 2) < 0.002
    detector.ExecuteForcedEvents(dc)
    assert detector.GetOutputPort("tag_0.tau").Eval(dc)[0] == 0.0
    tracked = np.array(detector.GetOutputPort("tag_0.pose").Eval(dc))
    assert np.linalg.norm(tracked[:3] - searched[:3]) < 1e-3


def test_bench_frame_renders_each_image_once_and_detects():
    """bench camera's tracking frame, run as the simulator runs it: the box is rendered once
    in colour and once in depth (not again inside the detection), and the tag is found."""
    from common import timing
    from apps import bench_camera

    rig = bench_camera._sweep_rig(bench_scenario())
    X_CT = facing(1.0, tilt_deg=20.0, spin_deg=30.0, offset=(0.1, 0.05))
    bench_camera._see_placement(rig, X_CT, frames=0)  # acquisition, then tracking
    before = timing.totals().get("camera_render", (0.0, 0))[1]
    rig.context.SetTime(3 * rig.detector.period)
    bench_camera._detector_frame(rig)
    assert timing.totals()["camera_render"][1] - before == 2
    assert rig.tau_port.Eval(rig.dc)[0] == 0.0
    X_WT = rig.X_WC @ X_CT
    assert np.linalg.norm(vector_to_pose(rig.pose_port.Eval(rig.dc)).translation()
                          - X_WT.translation()) < 0.01


def test_searches_for_a_lost_tag_slow_down_and_a_never_seen_tag_is_searched_at_2_hz(bench):
    from systems.tag_detector import SEARCH_PERIOD, SEARCH_PERIOD_MAX

    d = MakeTagDetector(bench["scenario"])
    sc = bench["station"].GetMyContextFromRoot(bench["context"])
    d_ctx = {}

    def show(ctx, visible):
        place_tag(bench, facing(1.0, 15.0, 40.0) if visible else RigidTransform([0.0, 0.0, -3.0]))
        d.GetInputPort("color_image").FixValue(ctx, bench["station"].GetOutputPort("head_camera.rgb_image").Eval(sc))
        d.GetInputPort("depth_image").FixValue(ctx, bench["station"].GetOutputPort("head_camera.depth_image").Eval(sc))

    def searches(ctx, t0, t1):
        times = []
        for t in np.arange(t0, t1, 1 / 30):
            ctx.SetTime(t)
            if d.plan_frame(ctx)[0] == "search":
                times.append(t)
            d.ExecuteForcedEvents(ctx)
        return np.diff(times)

    for name in ("lost", "never"):
        d_ctx[name] = d.CreateDefaultContext()
        d.GetInputPort("robot_state").FixValue(d_ctx[name], bench["station"].GetOutputPort("robot.state_estimated").Eval(sc))
    ctx = d_ctx["lost"]
    show(ctx, True)
    searches(ctx, 1.0, 1.2)
    assert d.GetOutputPort(f"tag_{BENCH_TAG_ID}.tau").Eval(ctx)[0] < 0.1
    show(ctx, False)  # lost: every frame reads its box, whole frames ever more rarely
    gaps = searches(ctx, 1.2, 9.0)  # after the first search that misses: 1 s, then 2 s
    assert len(gaps) >= 3 and gaps == pytest.approx([2 * SEARCH_PERIOD] + [SEARCH_PERIOD_MAX] * (len(gaps) - 1), abs=0.04)
    show(ctx, True)  # back where it was: found in its box at once, and the period starts again
    searches(ctx, 9.0, 9.1)
    assert d.GetOutputPort(f"tag_{BENCH_TAG_ID}.tau").Eval(ctx)[0] < 0.1
    show(ctx, False)
    assert searches(ctx, 9.1, 11.0)[0] == pytest.approx(2 * SEARCH_PERIOD, abs=0.04)
    ctx = d_ctx["never"]
    show(ctx, False)
    assert searches(ctx, 0.0, 3.0) == pytest.approx([SEARCH_PERIOD] * 5, abs=0.04)


def test_threshold_windows_for_tracking_boxes():
    from systems.tag_detector import make_aruco_detector, tracking_threshold_window

    assert tracking_threshold_window(40.0) is None          # a small tag: aruco's three windows
    assert tracking_threshold_window(50.0) == 11
    assert tracking_threshold_window(70.0) == 15            # about two of its ten modules
    assert tracking_threshold_window(400.0) == 23
    with pytest.raises(ValueError, match="threshold_window"):
        make_aruco_detector(threshold_window=4)


@pytest.mark.parametrize("distance, tilt, spin, up", [(0.7, 20.0, 30.0, 0.04), (1.9, 35.0, -110.0, 0.5)])
def test_a_tracking_box_is_read_with_one_window_sized_from_its_tag(bench, distance, tilt, spin, up):
    """Once seen, the near tag's box is read with one threshold window from its projected size,
    the far (small) tag's and a search with aruco's three; in the box the one window finds
    the tag the three find, its corners within half a pixel."""
    from systems.tag_detector import find_tag_corners, make_aruco_detector

    d = MakeTagDetector(bench["scenario"])
    sc = bench["station"].GetMyContextFromRoot(bench["context"])
    ctx = d.CreateDefaultContext()
    d.GetInputPort("robot_state").FixValue(ctx, bench["station"].GetOutputPort("robot.state_estimated").Eval(sc))
    place_tag(bench, facing(distance, tilt, spin, offset=(0.05, -up)))
    rgb = bench["station"].GetOutputPort("head_camera.rgb_image").Eval(sc)
    d.GetInputPort("color_image").FixValue(ctx, rgb)
    d.GetInputPort("depth_image").FixValue(ctx, bench["station"].GetOutputPort("head_camera.depth_image").Eval(sc))
    ctx.SetTime(1.0)
    assert d.plan_frame(ctx).windows == (None,)             # the first frame: a search
    d.ExecuteForcedEvents(ctx)
    ctx.SetTime(1.0 + d.period)
    plan = d.plan_frame(ctx)
    assert plan.mode == "track" and len(plan.boxes) == 1
    window = plan.windows[0]
    assert (window is not None) == (distance < 1.0), window     # the far tag is small: the three
    if window is None:
        return
    info = head_camera_config(bench["scenario"]).MakeCameras()[0].core().intrinsics()
    sizes = {BENCH_TAG_ID: BENCH_TAG_SIZE}
    one = find_tag_corners(rgb.data, info, sizes, make_aruco_detector(window), plan.boxes[0])
    three = find_tag_corners(rgb.data, info, sizes, make_aruco_detector(), plan.boxes[0])
    assert set(one) == set(three) == {BENCH_TAG_ID}
    assert np.abs(one[BENCH_TAG_ID] - three[BENCH_TAG_ID]).max() < 0.5
