"""Safety of the hardware-interface station (docs/hardware.md §Safety), on memq:// only.

A fake LCM peer plays the robot: it publishes TALOS_STATE / TALOS_WRENCHES / TALOS_ESTOP
messages between the steps of a real Simulator of the station (the real watchdog, guard,
decoders; SEIKO's real controller), and listens to TALOS_COMMAND as the robot would.
"""
import logging

import numpy as np
import pytest
from drake import lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from diagrams.hardware_station import MakeHardwareInterface, command_limits
from diagrams.robot_plant import MakeControllerPlant
from diagrams.whole_body import AddWholeBodyController
from systems.lcm_robot_interface import (STATE_JOINTS, STATE_NAMES, encode_named,
                                         encode_state, encode_wrenches)
from systems.pose_command_source import PoseCommandSource
from systems.robot_model import CONTACT_EFFECTORS, HAND_EFFECTORS, JOINTS
from systems.command_guard import CommandGuard
from systems.seiko_controller import SeikoControllerCore
from systems.state_watchdog import WATCHDOG_FIELDS, StateWatchdog

DT = 0.002


def test_state_names_follow_the_model_coordinate_order(memq_scenario):
    plant = MakeControllerPlant(memq_scenario)
    order = sorted(JOINTS, key=lambda j: plant.GetJointByName(j).position_start())
    assert STATE_JOINTS == order
    assert [plant.GetJointByName(j).velocity_start() - 6 for j in STATE_JOINTS] == list(range(22))


class Peer:
    """The fake robot on memq://: publishes, and records every TALOS_COMMAND."""

    def __init__(self, lcm):
        self.lcm, self.commands = lcm, []
        lcm.Subscribe("TALOS_COMMAND", lambda d: self.commands.append(
            np.array(lcmt_robot_state.decode(d).joint_position)))

    def state(self, x, t):
        self.lcm.Publish("TALOS_STATE", encode_state(x, utime=int(round(t * 1e6))).encode())

    def wrenches(self, w, t):
        self.lcm.Publish("TALOS_WRENCHES", encode_wrenches(w, utime=int(round(t * 1e6))).encode())


def _guarded(memq_scenario, nominal_state, target):
    """The hardware station fed a constant joint command; (simulator, peer)."""
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeHardwareInterface(memq_scenario, initial_state=nominal_state, lcm=lcm))
    src = builder.AddSystem(ConstantVectorSource(np.asarray(target, float)))
    builder.Connect(src.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    sim = Simulator(builder.Build())
    peer = Peer(lcm)
    sim.Initialize()
    return sim, peer


def _run(sim, peer, seconds, state=None, wrenches=None):
    t = sim.get_context().get_time()
    for k in range(int(round(seconds / DT))):
        if state is not None:
            peer.state(state, t + k * DT)
        if wrenches is not None:
            peer.wrenches(wrenches, t + k * DT)
        sim.AdvanceTo(t + (k + 1) * DT)
        peer.lcm.HandleSubscriptions(0)


def _joints(x):
    return np.array([x[7 + STATE_JOINTS.index(j)] for j in JOINTS])


def test_nothing_is_published_before_the_first_state_then_limits_and_estop(memq_scenario, nominal_state):
    lo, hi, _ = command_limits(memq_scenario)
    target = _joints(nominal_state) + 0.3
    target[JOINTS.index("arm_left_4_joint")] = 5.0  # far beyond its upper limit
    sim, peer = _guarded(memq_scenario, nominal_state, target)
    _run(sim, peer, 0.1)  # no robot yet
    assert peer.commands == []
    _run(sim, peer, 0.1, state=nominal_state)
    cmds = np.array(peer.commands)
    step = memq_scenario.hardware.max_joint_speed * memq_scenario.hardware.control_period
    assert len(cmds) > 30 and np.all(np.isfinite(cmds))
    assert np.max(np.abs(cmds[0] - _joints(nominal_state))) <= step + 1e-6  # starts at the measured posture
    assert np.max(np.abs(np.diff(cmds, axis=0))) <= step + 1e-6  # the step limit, every tick
    assert np.all(cmds <= hi + 1e-6) and np.all(cmds >= lo - 1e-6)  # the joint limits
    # the e-stop freezes the command, though the target is still far
    peer.lcm.Publish("TALOS_ESTOP", encode_named({"estop": 1.0}, utime=1).encode())
    n = len(peer.commands)
    _run(sim, peer, 0.05, state=nominal_state)
    frozen = np.array(peer.commands[n + 2:])
    assert len(frozen) > 10 and np.all(frozen == frozen[0])
    station = sim.get_system().GetSubsystemByName("station")
    status = station.GetOutputPort("command_guard.status").Eval(station.GetMyContextFromRoot(sim.get_context()))
    assert status[1] == 1.0  # estop flagged


def test_a_non_finite_command_is_never_published(memq_scenario, nominal_state):
    target = _joints(nominal_state)
    target[3] = np.nan
    sim, peer = _guarded(memq_scenario, nominal_state, target)
    _run(sim, peer, 0.05, state=nominal_state)
    cmds = np.array(peer.commands)
    assert len(cmds) > 10 and np.all(np.isfinite(cmds))
    assert np.allclose(cmds[-1], _joints(nominal_state), atol=1e-6)  # held at the measured posture


def _bad_states(x):
    """name -> a function (message of a valid state) -> a malformed message."""
    def nan(m):
        m.joint_position[10] = float("nan")

    def missing(m):
        m.joint_name[12] = "q:not_a_joint"

    def empty(m):
        m.num_joints, m.joint_name, m.joint_position = 0, [], []

    def wrong_size(m):
        m.num_joints, m.joint_name, m.joint_position = 56, m.joint_name[:56], m.joint_position[:56]

    def quaternion(m):
        m.joint_position[0] = 0.5
    return {"nan": nan, "missing_joint": missing, "empty": empty, "wrong_size": wrong_size,
            "quaternion": quaternion}


def _tick(system, context):
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).get_vector().value())


@pytest.mark.parametrize("kind", ["stale", "nan", "missing_joint", "empty", "wrong_size", "quaternion"])
def test_a_bad_state_is_held_and_flagged_never_raised(nominal_state, kind, caplog):
    dog = StateWatchdog(np.zeros(len(STATE_NAMES)), period=DT, max_age=0.05)
    context = dog.CreateDefaultContext()
    status = lambda: dict(zip(WATCHDOG_FIELDS, dog.GetOutputPort("watchdog.status").Eval(context)))  # noqa: E731
    dog.get_input_port().FixValue(context, encode_state(nominal_state, utime=0))
    _tick(dog, context)
    assert dog.GetOutputPort("robot.state_valid").Eval(context)[0] == 1.0
    assert np.allclose(dog.GetOutputPort("robot.state_estimated").Eval(context), nominal_state, atol=1e-6)
    context.SetTime(0.01)
    moved = nominal_state.copy()
    moved[7:] += 0.1
    if kind == "stale":
        context.SetTime(0.2)
        msg = encode_state(moved, utime=100_000)  # 100 ms older than the clock
    else:
        msg = encode_state(moved, utime=10_000)
        _bad_states(moved)[kind](msg)
    dog.get_input_port().FixValue(context, msg)
    with caplog.at_level(logging.WARNING):
        _tick(dog, context)
    assert dog.GetOutputPort("robot.state_valid").Eval(context)[0] == 0.0
    assert np.allclose(dog.GetOutputPort("robot.state_estimated").Eval(context)[7:],
                       nominal_state[7:] if kind != "stale" else moved[7:], atol=1e-6)
    assert status()["tripped"] == 1.0
    assert "watchdog" in caplog.text and "holding the last safe command" in caplog.text
    if kind != "stale":
        assert status()["states_rejected"] == 1.0
    # a valid, fresh state clears the flag
    context.SetTime(0.3)
    dog.get_input_port().FixValue(context, encode_state(moved, utime=300_000))
    _tick(dog, context)
    assert dog.GetOutputPort("robot.state_valid").Eval(context)[0] == 1.0


def test_the_controller_force_integrator_never_takes_a_nan_wrench(memq_scenario, nominal_state):
    core = SeikoControllerCore(MakeControllerPlant(memq_scenario))
    q = nominal_state[:29]
    tau = np.zeros(22)
    contact = np.array([1.0, 1.0, 0.0, 0.0])
    plan = {e: np.array([0, 0, 0, 0, 0, 400.0]) for e in ("left_foot", "right_foot")} | \
        {e: np.zeros(6) for e in HAND_EFFECTORS}
    meas = {e: w * 0.9 for e, w in plan.items()}
    x = core.zero_state()
    for _ in range(3):
        x, _ = core.step(x, q, tau, contact, plan, meas)
    bad = dict(meas, left_foot=np.full(6, np.nan))
    x_bad, cmd = core.step(x, q, tau, contact, plan, bad)
    assert np.all(np.isfinite(x_bad)) and np.all(np.isfinite(cmd))
    x_ok, cmd_ok = core.step(x_bad, q, tau, contact, plan, meas)
    assert np.all(np.isfinite(x_ok)) and np.all(np.isfinite(cmd_ok))


def test_a_nan_wrench_never_reaches_a_published_command_and_the_command_recovers(memq_scenario, nominal_state):
    """SEIKO's real retargeting and controller on the hardware station, standing still."""
    def run(nan_from, nan_to):
        lcm = DrakeLcm("memq://")
        builder = DiagramBuilder()
        station = builder.AddNamedSystem("station", MakeHardwareInterface(
            memq_scenario, initial_state=nominal_state, lcm=lcm, measured=(nominal_state, 0)))
        wb = AddWholeBodyController(builder, station, memq_scenario, tick=DT)
        src = builder.AddSystem(PoseCommandSource(wb.initial_hand_poses()))
        for h in HAND_EFFECTORS:
            builder.Connect(src.GetOutputPort(f"{h}.pose_command"), wb.retargeting.GetInputPort(f"{h}.pose_command"))
        for e in CONTACT_EFFECTORS:
            builder.Connect(src.GetOutputPort(f"{e}.contact_command"), wb.retargeting.GetInputPort(f"{e}.contact_command"))
        sim = Simulator(builder.Build())
        peer = Peer(lcm)
        sim.Initialize()
        feet = {"left_foot": [0, 0, 0, 0, 0, 400.0], "right_foot": [0, 0, 0, 0, 0, 480.0]}
        _run(sim, peer, nan_from, state=nominal_state, wrenches=feet)
        _run(sim, peer, nan_to - nan_from, state=nominal_state, wrenches=feet | {"left_foot": [np.nan] * 6})
        _run(sim, peer, 0.06, state=nominal_state, wrenches=feet)
        return np.array(peer.commands)

    clean, poisoned = run(0.04, 0.04 + DT), run(0.02, 0.04)
    assert np.all(np.isfinite(poisoned))
    # valid wrenches again: the command goes on as if the NaNs were a short sensor dropout
    assert np.max(np.abs(poisoned[-1] - clean[-1])) < 2e-3


def test_the_watchdog_and_guard_keep_their_state_in_the_context(memq_scenario, nominal_state):
    """Two contexts ticked in turn end where each ends alone (docs/architecture.md §Conventions)."""
    lo, hi, index = command_limits(memq_scenario)
    guard = CommandGuard(lcm=DrakeLcm("memq://"), channel="TALOS_COMMAND", period=DT, lower=lo, upper=hi,
                         max_step=0.004, joint_index=index)

    def context(offset):
        c = guard.CreateDefaultContext()
        guard.GetInputPort("robot.joint_position_command").FixValue(c, _joints(nominal_state) + offset)
        guard.GetInputPort("robot.state_estimated").FixValue(c, nominal_state)
        guard.GetInputPort("robot.state_valid").FixValue(c, [1.0])
        guard.GetInputPort("estop").FixValue(c, lcmt_robot_state())
        return c

    a, b, alone = context(0.1), context(-0.1), context(0.1)
    for _ in range(5):
        _tick(guard, a)
        _tick(guard, b)
        _tick(guard, alone)
    sent = lambda c: guard.GetOutputPort("robot.joint_position_command_sent").Eval(c)  # noqa: E731
    assert np.array_equal(sent(a), sent(alone)) and not np.array_equal(sent(a), sent(b))
