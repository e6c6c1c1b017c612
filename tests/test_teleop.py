"""Teleop interface: velocity commands integrate into pose commands; τ_eff counts switches."""
import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from systems.contact_timer import ContactTimer
from systems.meshcat_teleop import MeshcatTeleop
from systems.velocity_integrator import VelocityCommandIntegrator, vector_to_pose


def _integrate(twist, request, duration):
    b = DiagramBuilder()
    X0 = RigidTransform(RollPitchYaw(0, 0, 0), [0.3, 0.2, 0.9])
    integ = b.AddSystem(VelocityCommandIntegrator(initial_poses={"left_hand": X0, "right_hand": X0}))
    for h in ("left_hand", "right_hand"):
        src = b.AddSystem(ConstantVectorSource(twist if h == "left_hand" else np.zeros(6)))
        b.Connect(src.get_output_port(), integ.GetInputPort(f"{h}.velocity_command"))
    req = b.AddSystem(ConstantVectorSource([request]))
    b.Connect(req.get_output_port(), integ.GetInputPort("right_hand.contact_request"))
    timer = b.AddSystem(ContactTimer("right_hand"))
    b.Connect(integ.GetOutputPort("right_hand.contact_command"), timer.get_input_port())
    d = b.Build()
    sim = Simulator(d)
    sim.AdvanceTo(duration)
    c = sim.get_context()
    get = lambda sys, port: sys.GetOutputPort(port).Eval(sys.GetMyContextFromRoot(c))
    return (get(integ, "left_hand.pose_command"), get(integ, "right_hand.pose_command"),
            get(integ, "right_hand.contact_command"), get(timer, "right_hand.tau"))


def test_linear_and_angular_velocity_integrate():
    left, right, contact, tau = _integrate(np.array([0, 0, 0.5, 0.1, 0, 0]), 0.0, 1.0)
    X = vector_to_pose(left)
    assert np.allclose(X.translation(), [0.4, 0.2, 0.9], atol=2e-3)
    assert abs(RollPitchYaw(X.rotation()).yaw_angle() - 0.5) < 0.02
    assert np.allclose(right[:3], [0.3, 0.2, 0.9])  # the other hand does not move
    assert contact[0] == 0 and tau[0] > 0.9


def _phases(phases):
    """Integrator + contact timer driven through phases of (seconds, left twist, contact
    request); returns (left pose, contact command, τ) at the end of each phase."""
    b = DiagramBuilder()
    X0 = RigidTransform(RollPitchYaw(0, 0, 0), [0.3, 0.2, 0.9])
    integ = b.AddSystem(VelocityCommandIntegrator(initial_poses={"left_hand": X0, "right_hand": X0}))
    timer = b.AddSystem(ContactTimer("right_hand"))
    b.Connect(integ.GetOutputPort("right_hand.contact_command"), timer.get_input_port())
    d = b.Build()
    sim = Simulator(d)
    c = sim.get_mutable_context()
    ic, tc = integ.GetMyContextFromRoot(c), timer.GetMyContextFromRoot(c)
    integ.GetInputPort("right_hand.velocity_command").FixValue(ic, np.zeros(6))
    out, t = [], 0.0
    for seconds, twist, request in phases:
        integ.GetInputPort("left_hand.velocity_command").FixValue(ic, np.asarray(twist, float))
        integ.GetInputPort("right_hand.contact_request").FixValue(ic, [request])
        t = round(t + seconds, 6)
        sim.AdvanceTo(t)
        out.append((integ.GetOutputPort("left_hand.pose_command").Eval(ic).copy(),
                    integ.GetOutputPort("right_hand.contact_command").Eval(ic)[0],
                    timer.GetOutputPort("right_hand.tau").Eval(tc)[0]))
    return out


def test_speed_is_clamped_and_nan_is_ignored():
    # 10 m/s along x for 1 s: the hand moves at the 0.3 m/s limit, not less, not more.
    left, *_ = _integrate(np.array([0, 0, 0, 10.0, 0, 0]), 0.0, 1.0)
    assert 0.28 < left[0] - 0.3 < 0.31
    assert np.allclose(left[1:3], [0.2, 0.9], atol=1e-9)
    # The limit is on the speed (the norm), the direction is kept.
    left, *_ = _integrate(np.array([0, 0, 0, 10.0, -10.0, 0]), 0.0, 1.0)
    step = left[:3] - [0.3, 0.2, 0.9]
    assert 0.28 < np.linalg.norm(step) < 0.31
    assert np.allclose(step / np.linalg.norm(step), [np.sqrt(0.5), -np.sqrt(0.5), 0], atol=1e-6)
    # 10 rad/s about z: the hand turns at the 1.5 rad/s limit.
    left, *_ = _integrate(np.array([0, 0, 10.0, 0, 0, 0]), 0.0, 0.5)
    assert 0.70 < RollPitchYaw(vector_to_pose(left).rotation()).yaw_angle() < 0.76
    # A NaN twist (one component is enough) holds the pose; a good twist afterwards moves
    # the hand again from where it was held.
    (held, *_), (moved, *_) = _phases([(0.5, [0, 0, 0, 0.2, np.nan, 0], 0.0),
                                       (0.5, [0, 0, 0, 0.2, 0, 0], 0.0)])
    assert np.all(np.isfinite(held)) and np.allclose(held[:3], [0.3, 0.2, 0.9], atol=1e-12)
    assert 0.09 < moved[0] - 0.3 < 0.101 and np.allclose(moved[1:3], [0.2, 0.9], atol=1e-9)


def test_contact_request_switches_the_command_and_resets_tau():
    (_, c0, tau0), (_, c1, tau1), (_, c2, tau2) = _phases([
        (2.0, np.zeros(6), 0.0),  # no switch: τ counts from the start
        (0.5, np.zeros(6), 1.0),  # switch on at t = 2 s: τ restarts (never reset would be 2.5 s)
        (1.0, np.zeros(6), 0.0),  # switch off at t = 2.5 s: τ restarts again (3.5 s or 1.5 s)
    ])
    assert c0 == 0.0 and 1.9 < tau0 <= 2.0
    assert c1 == 1.0 and 0.4 < tau1 < 0.55
    assert c2 == 0.0 and 0.9 < tau2 < 1.05


def test_meshcat_teleop_declares_its_ports():
    from apps.simulator_tools import make_meshcat

    meshcat = make_meshcat()
    teleop = MeshcatTeleop(meshcat)
    names = {teleop.get_output_port(i).get_name() for i in range(teleop.num_output_ports())}
    assert names == {"left_hand.velocity_command", "right_hand.velocity_command", "right_hand.contact_request",
                     "operator.selected_hand"}
    assert meshcat.GetButtonClicks("Switch hand (H)") == 0    # raises if the button is not there
    assert meshcat.web_url().startswith("http://localhost")


def test_a_paced_run_says_its_real_time_factor(capsys):
    """A paced run (teleop's 1x) reports the rate it reached, and says when it fell behind."""
    from pydrake.systems.primitives import LogVectorOutput

    from apps.simulator_tools import report_pacing, simulate_for

    b = DiagramBuilder()
    LogVectorOutput(b.AddSystem(ConstantVectorSource([0.0])).get_output_port(), b, 0.01)  # 100 Hz steps
    simulator = Simulator(b.Build())
    wall = simulate_for(simulator, 0.2, realtime=1.0)
    assert wall >= 0.19  # the pacing binds: 0.2 simulated s take 0.2 s of wall time
    err = capsys.readouterr().err
    assert "real-time factor" in err and "paced at 1x" in err and "behind" not in err
    assert report_pacing(1.0, 2.0, realtime=1.0) == 0.5
    assert "behind the asked 1x" in capsys.readouterr().err


def test_the_teleop_page_shows_the_driven_hand_the_contact_and_the_speed():
    """The Meshcat page's read-outs follow the keyboard: the driven hand, the right hand's
    contact requested then made, each hand's command speed."""
    from apps.modes import mode_commander, with_command_view
    from apps.simulator_tools import make_meshcat
    from diagrams.commanders import velocity_commander
    from diagrams.loop_builder import build_loop
    from diagrams.scenario import load_scenario
    from systems.command_visualizer import READ_OUT
    from systems.meshcat_teleop import BUTTONS

    meshcat = make_meshcat()
    clicks = dict.fromkeys(BUTTONS, 0)
    teleop = {}

    def source(builder, parts, integrator):
        teleop["system"] = builder.AddNamedSystem("teleop", MeshcatTeleop(read_clicks=lambda: dict(clicks)))
        return teleop["system"]

    scenario = load_scenario(task="reach")
    loop = build_loop(scenario, seed=0, add_commander=with_command_view(
        velocity_commander(lambda b, p, i: source(b, p, i)), meshcat), meshcat=meshcat)
    sim = Simulator(loop.diagram)
    sim.Initialize()
    value = lambda name: meshcat.GetSliderValue(READ_OUT + name)  # noqa: E731
    sim.AdvanceTo(0.2)
    assert value("driven L0 R1") == 0.0      # the keyboard starts on the left
    clicks["+x (W)"] += 6                      # 3 cm on the left hand, paid out over 0.1 s
    sim.AdvanceTo(0.3)
    assert value("left m/s") > 0.2 and value("right m/s") == 0.0
    sim.AdvanceTo(0.5)
    assert value("left m/s") == 0.0          # the step is done: still
    assert value("right asked") == 0.0
    clicks["Toggle right-hand contact (Space)"] += 1
    clicks["Switch hand (H)"] += 1
    sim.AdvanceTo(0.6)
    assert value("right asked") == 1.0
    assert value("driven L0 R1") == 1.0
