"""The whole loop over LCM (docs/hardware.md): the controller diagram against either station,
the simulated robot driver, the runner and its CLI. memq:// only."""
import os
import re
import time

import numpy as np
import pytest
from drake import lcmt_image, lcmt_image_array, lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import CameraInfo

from apps.hardware import run_hardware
from common.errors import UserError
from diagrams.camera import MakeTagDetector
from diagrams.commanders import velocity_commander
from diagrams.hardware_station import HardwareLink, scenario_camera_info
from diagrams.loop_builder import build_loop
from diagrams.robot_driver import MakeRobotDriver
from diagrams.scenario import load_scenario
from diagrams.tasks import get_task
from systems.camera_decoder import CameraDecoder
from systems.lcm_robot_interface import STATE_JOINTS, decode_camera_info, decode_state, state_boot
from systems.tag_detector import detect_tags

import run

# what only one station has, on either side of the station's ports
SIM_ONLY = {"contact_results", "query_object", "body_poses", "sim.plant_positions", "head_camera.region_of_interest"}


def _station_wiring(diagram):
    """{(station port, other system, other port)} of every connection to or from the station,
    the recorder and the ground truth left out (what differs by design)."""
    station = diagram.GetSubsystemByName("station")
    out = set()
    for (in_sys, in_port), (out_sys, out_port) in diagram.connection_map().items():
        if out_sys is station:
            port, other, other_port = station.get_output_port(out_port).get_name(), in_sys, in_sys.get_input_port(in_port)
        elif in_sys is station:
            port, other, other_port = station.get_input_port(in_port).get_name(), out_sys, out_sys.get_output_port(out_port)
        else:
            continue
        if other.get_name().startswith("log[") or other.get_name() == "ground_truth" or port in SIM_ONLY:
            continue
        out.add((port, other.get_name(), other_port.get_name()))
    return out


def test_the_loop_builds_against_both_stations_with_identical_controller_side_ports(memq_scenario, nominal_state):
    commander = velocity_commander(get_task("reach").demonstrator_source(memq_scenario, 0))
    sim_loop = build_loop(memq_scenario, seed=0, add_commander=commander)
    measured = nominal_state.copy()  # the robot does not stand exactly in the nominal posture
    measured[7 + STATE_JOINTS.index("arm_right_4_joint")] -= 0.05
    measured[4] += 0.01
    link = HardwareLink(DrakeLcm("memq://"), (measured, 0), CameraInfo(320, 240, 252.0, 252.0, 159.5, 119.5))
    hw_loop = build_loop(memq_scenario, seed=0, add_commander=commander, hardware=link)
    assert _station_wiring(sim_loop.diagram) == _station_wiring(hw_loop.diagram)
    assert ("robot.joint_position_command", "seiko_controller", "robot.joint_position_command") in \
        _station_wiring(hw_loop.diagram)
    # ground truth and the simulation's plant record only in simulation; safety flags only on hardware
    assert "truth.right_hand.pose" in sim_loop.recorder.names and "sim.plant_q" in sim_loop.recorder.names
    assert not any(n.startswith(("truth.", "sim.")) for n in hw_loop.recorder.names)
    assert "watchdog.status" in hw_loop.recorder.names
    # SEIKO ticks at the station's rate: 500 Hz on the robot, the plant step in simulation
    assert hw_loop.parts.whole_body.retargeting.params.dt == memq_scenario.hardware.control_period
    assert sim_loop.parts.whole_body.retargeting.params.dt == memq_scenario.plant_config.time_step
    # the detector takes the intrinsics the robot sent, not the scenario's 640×480
    det = hw_loop.parts.detector
    assert det.GetInputPort("color_image").Allocate().get_value().width() == 320
    # SEIKO starts from the measured posture, the hands' commands where the hands are
    context = hw_loop.diagram.CreateDefaultContext()
    hw_loop.diagram.ExecuteInitializationEvents(context)
    retarget = hw_loop.parts.whole_body.retargeting
    assert np.allclose(retarget.state(retarget.GetMyContextFromRoot(context)).q, measured[:29])
    poses = retarget.GetOutputPort("right_hand.pose_retargeted").Eval(retarget.GetMyContextFromRoot(context))
    assert np.allclose(poses[:3], hw_loop.parts.start_poses["right_hand"].translation(), atol=1e-9)


def test_the_simulated_driver_sends_state_compressed_images_with_capture_time_and_intrinsics(memq_scenario):
    lcm = DrakeLcm("memq://")
    got = {"state": [], "info": [], "images": [], "bytes": []}
    lcm.Subscribe("TALOS_STATE", lambda d: got["state"].append(lcmt_robot_state.decode(d)))
    lcm.Subscribe("HEAD_CAMERA_INFO", lambda d: got["info"].append(lcmt_robot_state.decode(d)))
    lcm.Subscribe("HEAD_CAMERA", lambda d: got["images"].append(lcmt_image_array.decode(d)) or got["bytes"].append(len(d)))
    driver = MakeRobotDriver(memq_scenario, lcm=lcm, seed=0, boot=77)
    sim = Simulator(driver.diagram)
    sim.Initialize()
    sim.AdvanceTo(0.1)
    lcm.HandleSubscriptions(0)
    assert len(got["state"]) >= 10
    utimes = [m.utime for m in got["state"]]
    step_us = round(memq_scenario.plant_config.time_step * 1e6)
    assert utimes == sorted(utimes) and utimes[1] - utimes[0] == step_us  # the robot's clock, per plant step
    x = decode_state(got["state"][-1])
    assert abs(x[6] - 1.0) < 0.1 and state_boot(got["state"][-1]) == 77  # standing, its boot id
    info = decode_camera_info(got["info"][0])
    expected = scenario_camera_info(memq_scenario)
    assert (info.width(), info.height(), info.focal_x()) == (expected.width(), expected.height(), expected.focal_x())
    frames = got["images"]
    assert len(frames) == 4  # 30 Hz: at 0, 33, 67 and 100 ms
    assert [f.header.utime for f in frames] == [0, 33333, 66666, 100000]  # stamped with the capture time
    assert {i.width for i in frames[0].images} == {expected.width()}
    assert {i.compression_method for i in frames[0].images} == {lcmt_image.COMPRESSION_METHOD_ZLIB}
    assert max(got["bytes"]) < 200_000  # compressed: a whole 640×480 RGBA8 + depth frame is 2.4 MB raw
    # the controller side decodes them (the real renderer's image, the real tag detection)
    wire = DrakeLcm("memq://")
    decoder = CameraDecoder(expected.width(), expected.height(), lcm=wire)
    context = decoder.CreateDefaultContext()
    wire.Publish("HEAD_CAMERA", frames[1].encode())
    decoder.CalcForcedUnrestrictedUpdate(context, context.get_mutable_state())
    rgb = decoder.GetOutputPort("color_image").Eval(context).data
    depth = decoder.GetOutputPort("depth_image").Eval(context).data
    assert decoder.GetOutputPort("capture_time").Eval(context)[0] == pytest.approx(1 / 30, abs=1e-6)
    assert list(decoder.GetOutputPort("camera.status").Eval(context)) == [1, 0, len(frames[1].encode())]
    found = detect_tags(rgb, depth, info, {t.id: t.size for t in memq_scenario.tags})
    assert list(found) == [memq_scenario.tags[0].id] and 0.5 < found[memq_scenario.tags[0].id].X_CT.translation()[2] < 1.5


def test_the_camera_decoder_and_detector_take_the_sent_intrinsics(memq_scenario):
    info = CameraInfo(320, 240, 252.0, 252.0, 159.5, 119.5)
    det = MakeTagDetector(memq_scenario, intrinsics=info)
    assert det.GetInputPort("depth_image").Allocate().get_value().height() == 240
    lcm = DrakeLcm("memq://")
    decoder = CameraDecoder(320, 240, lcm=lcm)
    context = decoder.CreateDefaultContext()
    msg = lcmt_image_array()
    image = lcmt_image()
    image.width, image.height, image.row_stride = 640, 480, 2560  # not the size CAMERA_INFO said
    image.pixel_format, image.channel_type = lcmt_image.PIXEL_FORMAT_RGBA, lcmt_image.CHANNEL_TYPE_UINT8
    image.data = bytes(640 * 480 * 4)
    image.size = len(image.data)
    msg.num_images, msg.images = 1, [image]
    lcm.Publish("HEAD_CAMERA", msg.encode())
    decoder.CalcForcedUnrestrictedUpdate(context, context.get_mutable_state())
    img = decoder.GetOutputPort("color_image").Eval(context)  # blank, never raised
    assert (img.width(), img.height()) == (320, 240)
    assert decoder.GetOutputPort("capture_time").Eval(context)[0] == 0.0  # the message was read


@pytest.fixture(scope="module")
def stand_runs():
    base = dict(task="reach", mode="stand", lcm_url="memq://", sim_robot=True, realtime=None)
    return run_hardware(duration=0.6, **base), run_hardware(duration=0.6, drop_state_after=0.2, **base)


def test_the_hardware_stand_over_the_simulated_driver(stand_runs):
    f, _ = stand_runs
    assert f["fell"] is False and not f["watchdog_tripped"] and f["receipt_clock"] == "lockstep"
    assert f["commands_sent"] > 200 and f["states_received"] > 60  # 500 Hz out, one state per 8 ms plant step in
    assert f["max_state_age_ms"] <= 50 and f["first_command_step_rad"] <= 0.01
    assert f["rejected_states"] == 0 and f["undecodable_messages"] == 0 and f["overruns"] == 0
    assert f["max_command_step_rad"] <= 0.004 + 1e-6
    d = f["driver"]  # the robot side took every command from this controller and never held
    assert d["commands_received"] > 200 and d["commands_rejected"] == 0 and d["timeouts"] == 0


def test_the_watchdog_trips_when_the_driver_goes_silent_and_the_held_command_stands(stand_runs):
    _, f = stand_runs
    assert f["watchdog_tripped"] is True and f["fell"] is False
    assert f["max_state_age_ms"] > 300  # no state for the last 0.4 s
    assert f["commands_sent"] > 250  # the held command keeps going out


@pytest.mark.parametrize("argv, words", [
    (["--lcm-url", "memq://", "--task", "reach"], "--sim-robot"),
    (["--lcm-url", "memq://", "--task", "reach", "--drop-state-after", "1"], "--sim-robot"),
    (["--lcm-url", "memq://", "--task", "reach", "--sim-robot", "--mode", "stand", "--policy", "models"], "--policy"),
    (["--lcm-url", "memq://", "--task", "reach", "--sim-robot", "--duration", "-1"], "--duration"),
    (["--lcm-url", "memq:/", "--task", "reach", "--sim-robot"], "--lcm-url"),
    (["--lcm-url", "memq://x", "--task", "reach", "--sim-robot"], "--lcm-url"),
])
def test_bad_hardware_arguments_are_one_error_line(argv, words, capsys):
    assert run.main(["hardware", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and words in err[0]


def test_bad_hardware_scenario_fields_are_refused(tmp_path):
    path = tmp_path / "reach.yaml"
    text = open(os.path.join(os.path.dirname(__file__), "..", "diagrams", "scenarios", "reach.yaml")).read()
    path.write_text(text + "hardware:\n  control_period: -0.002\n")
    with pytest.raises(UserError, match="hardware.control_period"):
        load_scenario(filename=str(path))
    path.write_text(text + "hardware:\n  channels: {state: TALOS_COMMAND}\n")
    with pytest.raises(UserError, match="distinct"):
        load_scenario(filename=str(path))


def test_no_test_uses_a_network_address_other_than_memq():
    here = os.path.dirname(os.path.abspath(__file__))
    pattern = re.compile(r"\b(udpm|udp|tcp|tcpq|mpudpm)://", re.IGNORECASE)
    offenders = []
    for name in sorted(os.listdir(here)):
        if not name.endswith(".py") or name == os.path.basename(__file__):
            continue
        with open(os.path.join(here, name)) as f:
            offenders += [f"{name}:{k + 1}" for k, line in enumerate(f) if pattern.search(line)]
    assert offenders == [], f"tests must use memq:// only: {offenders}"


def test_the_runner_waits_for_the_camera_info_while_the_robot_side_starts_and_says_so(memq_scenario, monkeypatch,
                                                                                      capsys):
    """A driver that sends states but (still starting its camera) no camera info: the wait
    goes on past hardware.first_message_timeout, says what it waits for, and ends with one
    error naming the channel after hardware.DRIVER_STARTUP_S (here shortened)."""
    import apps.hardware as hardware

    monkeypatch.setattr(hardware, "DRIVER_STARTUP_S", 1.5)
    monkeypatch.setattr(hardware, "WAIT_REPORT_PERIOD", 0.4)
    scenario = load_scenario(task="reach")
    scenario.hardware.first_message_timeout = 0.5
    lcm, clock = DrakeLcm("memq://"), hardware.LockstepClock()
    lockstep = hardware.Lockstep(MakeRobotDriver(scenario, lcm=lcm, seed=0, camera=False, clock=clock), 0.002, clock)
    listener = hardware.Listener(lcm, scenario.hardware.channels, clock)
    start = time.monotonic()
    with pytest.raises(UserError, match="no valid HEAD_CAMERA_INFO message within"):
        hardware.wait_for_first_messages(lcm, listener, scenario, need_camera=True, step=lockstep.step_driver)
    assert time.monotonic() - start >= 1.5 and listener.first_state is not None
    said = [line for line in capsys.readouterr().err.splitlines() if line.startswith("hardware: waiting for")]
    assert len(said) >= 2 and all("HEAD_CAMERA_INFO (the robot side is starting" in line for line in said)
