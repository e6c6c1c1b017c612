"""The station: every task's scene loads and Talos stands; scenarios randomise from a seed."""
import numpy as np
import pytest

from apps.sim import run_sim
from common import metrics
from systems import push_model
from diagrams.scenario import load_scenario
from diagrams.station import MakeStation, SampleScene, station_plant
from diagrams.tasks import task_names


@pytest.mark.slow
@pytest.mark.parametrize("task", task_names())
def test_robot_stands_five_seconds(task):
    figures = run_sim(task=task, mode="stand", duration=5.0, meshcat=None)
    assert figures["fell"] is False
    assert figures["base_drift_m"] < 0.005
    assert figures["hydroelastic_contacts"] >= 2
    assert 0.98 <= figures["foot_force_over_weight"] <= 1.02


# The exported ports as documented (diagrams/station.py's docstring, README "The station",
# diagrams/camera.ExportCameraPorts, diagrams/hardware_station.py's docstring): name ->
# (input?, size of a vector port or the value type of an abstract one, which station:
# "both", "sim" only or "hardware" only).
def _documented_ports():
    from pydrake.geometry import QueryObject
    from pydrake.multibody.plant import ContactResults
    from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

    ports = {"robot.joint_position_command": (True, 22, "both"),
             "head_camera.region_of_interest": (True, 4, "sim"),
             "robot.state_estimated": (False, (7 + 22) + (6 + 22), "both"),
             "contact_results": (False, ContactResults, "sim"),
             "query_object": (False, QueryObject, "sim"),
             "body_poses": (False, list, "sim"),
             "sim.plant_positions": (False, None, "sim"),  # every position of the plant
             "head_camera.rgb_image": (False, ImageRgba8U, "both"),
             "head_camera.depth_image": (False, ImageDepth32F, "both"),
             # the safety flags and what was really sent (docs/hardware.md)
             "head_camera.capture_time": (False, 1, "hardware"),
             "robot.state_valid": (False, 1, "hardware"),
             "watchdog.status": (False, 19, "hardware"),  # systems/state_watchdog.WATCHDOG_FIELDS
             "wrenches.status": (False, 3, "hardware"),
             "command_guard.status": (False, 13, "hardware"),  # systems/command_guard.GUARD_FIELDS
             "robot.joint_position_command_sent": (False, 22, "hardware")}
    for eff in ("left_foot", "right_foot", "left_hand", "right_hand"):
        ports[f"{eff}.wrench_measured"] = (False, 6, "both")
    return ports


def _check_ports(station, documented, *, plant_positions=None):
    from pydrake.systems.framework import PortDataType

    have = {}
    for i in range(station.num_input_ports()):
        have[station.get_input_port(i).get_name()] = (True, station.get_input_port(i))
    for i in range(station.num_output_ports()):
        have[station.get_output_port(i).get_name()] = (False, station.get_output_port(i))
    assert set(have) == set(documented)
    for name, (is_input, kind, _) in documented.items():
        port = have[name][1]
        assert have[name][0] == is_input, name
        if kind is None:
            kind = plant_positions
        if isinstance(kind, int):
            assert port.get_data_type() == PortDataType.kVectorValued and port.size() == kind, name
        else:
            assert port.get_data_type() == PortDataType.kAbstractValued, name
            assert isinstance(port.Allocate().get_value(), kind), name


def test_station_exports_the_same_port_names_as_documented():
    from pydrake.math import RigidTransform

    scenario = load_scenario(task="reach")
    scenario.lcm_url = "memq://"
    documented = _documented_ports()
    sim = MakeStation(scenario)
    plant = station_plant(sim)
    _check_ports(sim, {k: v for k, v in documented.items() if v[2] != "hardware"},
                 plant_positions=plant.num_positions())
    ctx = sim.CreateDefaultContext()
    poses = sim.GetOutputPort("body_poses").Eval(ctx)
    assert len(poses) == plant.num_bodies() and all(isinstance(X, RigidTransform) for X in poses)
    for name in ("head_camera.rgb_image", "head_camera.depth_image"):
        image = sim.GetOutputPort(name).Eval(ctx)
        assert (image.width(), image.height()) == (640, 480), name
    # The hardware interface: the same names, sizes and types, less the simulation-only ones.
    hardware = MakeStation(scenario, hardware=True)
    _check_ports(hardware, {k: v for k, v in documented.items() if v[2] != "sim"})
    hctx = hardware.CreateDefaultContext()
    assert np.allclose(hardware.GetOutputPort("robot.state_estimated").Eval(hctx),
                       sim.GetOutputPort("robot.state_estimated").Eval(ctx), atol=1e-9)


# Uncompressed too: Drake 1.51's LcmImageArrayToImages copies only the first quarter of an
# uncompressed Depth32F image (bytes vs pixels); the station's CameraDecoder
# (systems/lcm_robot_interface.py) decodes the message itself.
@pytest.mark.parametrize("compress", [True, False])
def test_hardware_camera_images_over_lcm_feed_the_tag_detector(compress):
    """A frame of the simulated head camera, published as lcmt_image_array on HEAD_CAMERA,
    comes out of the hardware station pixel for pixel, and the TagDetector finds the tag in it."""
    from pydrake.lcm import DrakeLcm
    from pydrake.multibody.parsing import GetScopedFrameByName
    from drake import lcmt_image_array
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.lcm import LcmPublisherSystem
    from pydrake.systems.sensors import ImageToLcmImageArrayT, PixelType

    from diagrams.camera import MakeTagDetector, tag_frame_offset
    from diagrams.hardware_station import MakeHardwareInterface
    from systems.tag_detector import vector_to_pose

    scenario = load_scenario(task="reach")
    sim = MakeStation(scenario)
    ctx = sim.CreateDefaultContext()
    rgb = sim.GetOutputPort("head_camera.rgb_image").Eval(ctx)
    depth = sim.GetOutputPort("head_camera.depth_image").Eval(ctx)
    state = sim.GetOutputPort("robot.state_estimated").Eval(ctx)

    lcm = DrakeLcm("memq://")
    hardware = MakeHardwareInterface(scenario, initial_state=np.asarray(state), lcm=lcm)
    hctx = hardware.CreateDefaultContext()
    # The camera's side: images → lcmt_image_array → HEAD_CAMERA.
    builder = DiagramBuilder()
    encoder = builder.AddSystem(ImageToLcmImageArrayT(do_compress=compress))
    encoder.DeclareImageInputPort[PixelType.kRgba8U]("color")
    encoder.DeclareImageInputPort[PixelType.kDepth32F]("depth")
    publisher = builder.AddSystem(LcmPublisherSystem.Make(
        channel="HEAD_CAMERA", lcm_type=lcmt_image_array, lcm=lcm, use_cpp_serializer=True))
    builder.Connect(encoder.get_output_port(), publisher.get_input_port())
    camera = builder.Build()
    cctx = camera.CreateDefaultContext()
    encoder.GetInputPort("color").FixValue(encoder.GetMyContextFromRoot(cctx), rgb)
    encoder.GetInputPort("depth").FixValue(encoder.GetMyContextFromRoot(cctx), depth)
    received = []
    lcm.Subscribe("HEAD_CAMERA", lambda data: received.append(lcmt_image_array.decode(data)))
    camera.ForcedPublish(cctx)
    lcm.HandleSubscriptions(0)
    assert len(received) == 1 and received[0].num_images == 2
    sub = hardware.GetSubsystemByName("camera_decoder")  # it reads its channel at its tick
    sctx = sub.GetMyMutableContextFromRoot(hctx)
    sub.CalcForcedUnrestrictedUpdate(sctx, sctx.get_mutable_state())  # as the tick would
    got_rgb = hardware.GetOutputPort("head_camera.rgb_image").Eval(hctx)
    got_depth = hardware.GetOutputPort("head_camera.depth_image").Eval(hctx)
    assert np.array_equal(got_rgb.data, rgb.data)
    assert np.array_equal(got_depth.data, depth.data, equal_nan=True)

    detector = MakeTagDetector(scenario)
    dctx = detector.CreateDefaultContext()
    detector.GetInputPort("color_image").FixValue(dctx, got_rgb)
    detector.GetInputPort("depth_image").FixValue(dctx, got_depth)
    detector.GetInputPort("robot_state").FixValue(dctx, hardware.GetOutputPort("robot.state_estimated").Eval(hctx))
    detector.ExecuteForcedEvents(dctx)
    tid = scenario.tags[0].id
    assert detector.GetOutputPort(f"tag_{tid}.tau").Eval(dctx)[0] == 0.0
    plant = station_plant(sim)
    X_true = GetScopedFrameByName(plant, scenario.tags[0].frame).CalcPoseInWorld(
        plant.GetMyContextFromRoot(ctx)) @ tag_frame_offset()
    X = vector_to_pose(detector.GetOutputPort(f"tag_{tid}.pose").Eval(dctx))
    assert np.linalg.norm(X.translation() - X_true.translation()) < 0.01


def test_randomisation_is_seeded_and_out_of_distribution_excludes_training_range():
    scenario = load_scenario(task="reach")
    a, b, c = (SampleScene(scenario, s)["reach_platforms"] for s in (1, 1, 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    inner = scenario.randomization[0].in_distribution
    scenario.distribution = "out"
    for seed in range(50):
        x = SampleScene(scenario, seed)["reach_platforms"]
        assert np.any((x < inner.min) | (x > inner.max))


def test_platform_moves_with_the_seed():
    scenario = load_scenario(task="reach")
    poses = []
    for seed in (3, 4):
        plant = station_plant(MakeStation(scenario, seed=seed))
        context = plant.CreateDefaultContext()
        poses.append(plant.GetFrameByName("left_top").CalcPoseInWorld(context).translation())
    assert np.linalg.norm(poses[0] - poses[1]) > 1e-3


def test_fall_and_drift_metrics():
    t = np.linspace(0, 1, 50)
    upright = np.tile([1.0, 0, 0, 0], (50, 1))
    standing = np.c_[0.001 * t, 0 * t, 1.0 + 0 * t]
    assert not metrics.fell(standing, upright)
    assert metrics.base_drift(standing) == pytest.approx(0.001)
    falling = standing.copy()
    falling[:, 2] -= 0.5 * t
    assert metrics.fell(falling, upright)
    tilted = upright.copy()
    tilted[-1] = [np.cos(np.radians(25)), np.sin(np.radians(25)), 0, 0]  # 50 deg about x
    assert metrics.fell(standing, tilted)


def test_overlap_distance_of_box_outlines():
    on = np.array([0.6, 0.0, 0.75, 1, 0, 0, 0])
    assert push_model.overlap_distance("tbox", on, on) == pytest.approx(0.0, abs=1e-9)
    far = on.copy()
    far[0] += 1.0
    assert push_model.overlap_distance("tbox", far, on) == pytest.approx(1.0)
    yaw = np.pi / 2
    turned = np.r_[on[:3], np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    assert 0.3 < push_model.overlap_distance("tbox", turned, on) < 1.0
    best = push_model.best_overlap_distance("tbox", np.stack([far, on, far]), on, stride=1)
    assert list(best) == pytest.approx([1.0, 0.0, 0.0])


def test_box_outlines_match_the_models():
    import re
    from systems.robot_model import MODELS_DIR
    for shape in ("tbox", "ubox"):
        sdf = open(f"{MODELS_DIR}/scenes/{shape}.sdf").read()
        boxes = re.findall(r'<collision name="\w+"><pose>([-\d. ]+)</pose><geometry><box><size>([-\d. ]+)</size>', sdf)
        got = sorted((float(p.split()[0]), float(p.split()[1]), float(s.split()[0]), float(s.split()[1])) for p, s in boxes)
        assert got == sorted(push_model.BOX_RECTANGLES[shape])
