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


def test_speed_is_clamped_and_nan_is_ignored():
    left, *_ = _integrate(np.array([0, 0, 0, 10.0, 0, 0]), 0.0, 1.0)
    assert left[0] - 0.3 < 0.31  # 0.3 m/s limit
    left, *_ = _integrate(np.array([np.nan] * 6), 0.0, 0.5)
    assert np.allclose(left[:3], [0.3, 0.2, 0.9])


def test_contact_request_switches_the_command_and_resets_tau():
    _, _, contact, tau = _integrate(np.zeros(6), 1.0, 0.5)
    assert contact[0] == 1.0
    assert tau[0] < 0.5  # reset at the switch (first tick), counting since then


def test_meshcat_teleop_declares_its_ports():
    from diagrams.simulate import make_meshcat

    meshcat = make_meshcat()
    teleop = MeshcatTeleop(meshcat)
    names = {teleop.get_output_port(i).get_name() for i in range(teleop.num_output_ports())}
    assert names == {"left_hand.velocity_command", "right_hand.velocity_command", "right_hand.contact_request"}
    assert "Switch hand (H)" in meshcat.GetButtonNames() if hasattr(meshcat, "GetButtonNames") else True
    assert meshcat.web_url().startswith("http://localhost")
