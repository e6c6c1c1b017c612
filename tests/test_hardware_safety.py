"""Safety of the hardware-interface station (docs/hardware.md §Safety), on memq:// only.

A peer on the same memq:// LCM plays the robot: it publishes TALOS_STATE / TALOS_WRENCHES /
TALOS_ESTOP messages between the steps of a real Simulator of the station (the real
watchdog, guard, decoders; SEIKO's real controller), and listens to TALOS_COMMAND as the
robot would. The receipt clock is the lockstep's (apps/hardware.LockstepClock), advanced
with the simulation, except where a test needs the wall clock itself.
"""
import logging
import time

import numpy as np
import pytest
from drake import lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from apps.hardware import LockstepClock
from diagrams.hardware_station import MakeHardwareInterface, command_limits, joint_rate_limits, state_limits
from diagrams.robot_plant import MakeControllerPlant
from diagrams.whole_body import AddWholeBodyController
from systems.command_guard import GUARD_FIELDS, CommandGuard, rate_limited
from systems.lcm_robot_interface import (META_BOOT, META_SEQ, META_SESSION, STATE_JOINTS, STATE_NAMES,
                                         check_command, encode_named, encode_state, encode_wrenches)
from systems.pose_command_source import PoseCommandSource
from systems.robot_model import CONTACT_EFFECTORS, HAND_EFFECTORS, JOINTS
from systems.seiko_controller import SeikoControllerCore
from systems.state_watchdog import WATCHDOG_FIELDS, StateWatchdog

DT = 0.002
BOOT = 4242


def test_state_names_follow_the_model_coordinate_order(memq_scenario):
    plant = MakeControllerPlant(memq_scenario)
    order = sorted(JOINTS, key=lambda j: plant.GetJointByName(j).position_start())
    assert STATE_JOINTS == order
    assert [plant.GetJointByName(j).velocity_start() - 6 for j in STATE_JOINTS] == list(range(22))


class Peer:
    """The robot's side on memq://: publishes, and records every TALOS_COMMAND (decoded)."""

    def __init__(self, lcm, boot=BOOT):
        self.lcm, self.boot, self.messages = lcm, boot, []
        lcm.Subscribe("TALOS_COMMAND", lambda d: self.messages.append(lcmt_robot_state.decode(d)))

    @property
    def commands(self) -> list:
        return [check_command(m)[0] for m in self.messages]

    def state(self, x, t, boot=None):
        self.lcm.Publish("TALOS_STATE", encode_state(x, utime=int(round(t * 1e6)),
                                                     boot=self.boot if boot is None else boot).encode())

    def wrenches(self, w, t):
        self.lcm.Publish("TALOS_WRENCHES", encode_wrenches(w, utime=int(round(t * 1e6))).encode())

    def estop(self, value, release=None):
        entries = {"estop": value} | ({} if release is None else {"release": release})
        self.lcm.Publish("TALOS_ESTOP", encode_named(entries, utime=1).encode())


def _station_sim(memq_scenario, nominal_state, target=None, builder=None, **kw):
    """The hardware station (fed a constant joint command `target` unless `builder` wires
    it); (simulator, peer, clock)."""
    lcm, clock = DrakeLcm("memq://"), LockstepClock()
    builder = builder or DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeHardwareInterface(
        memq_scenario, initial_state=nominal_state, lcm=lcm, clock=clock, boot=BOOT, **kw))
    if target is not None:
        src = builder.AddSystem(ConstantVectorSource(np.asarray(target, float)))
        builder.Connect(src.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    return builder, station, lcm, clock


def _guarded(memq_scenario, nominal_state, target, **kw):
    builder, _, lcm, clock = _station_sim(memq_scenario, nominal_state, target, **kw)
    sim = Simulator(builder.Build())
    peer = Peer(lcm)
    sim.Initialize()
    return sim, peer, clock


def _run(sim, peer, clock, seconds, state=None, wrenches=None, follow=False):
    """Steps the simulation by DT for `seconds`, the peer publishing `state` (and `wrenches`)
    stamped with the step's start; `follow`: the state's joints are the last command (a robot
    that follows perfectly). The receipt clock is the step's end."""
    t = sim.get_context().get_time()
    for k in range(int(round(seconds / DT))):
        clock.now = t + (k + 1) * DT
        if state is not None:
            x = np.array(state, float)
            if follow and peer.messages:
                x[7:29] = peer.commands[-1][[JOINTS.index(j) for j in STATE_JOINTS]]
            peer.state(x, t + k * DT)
        if wrenches is not None:
            peer.wrenches(wrenches, t + k * DT)
        sim.AdvanceTo(t + (k + 1) * DT)
        peer.lcm.HandleSubscriptions(0)


def _joints(x):
    return np.array([x[7 + STATE_JOINTS.index(j)] for j in JOINTS])


def _status(sim, port, fields):
    station = sim.get_system().GetSubsystemByName("station")
    value = station.GetOutputPort(port).Eval(station.GetMyContextFromRoot(sim.get_context()))
    return dict(zip(fields, value))


def test_nothing_is_published_before_the_first_state_then_per_joint_limits(memq_scenario, nominal_state):
    lo, hi, _ = command_limits(memq_scenario)
    speed, acceleration = joint_rate_limits(memq_scenario, nominal_state)
    target = _joints(nominal_state) + 0.3
    target[JOINTS.index("arm_left_4_joint")] = 5.0  # far beyond its upper limit
    sim, peer, clock = _guarded(memq_scenario, nominal_state, target)
    _run(sim, peer, clock, 0.1)  # no robot yet
    assert peer.messages == []
    _run(sim, peer, clock, 0.4, state=nominal_state, follow=True)
    assert _status(sim, "command_guard.status", GUARD_FIELDS)["following_error_tripped"] == 0.0
    cmds = np.array(peer.commands)
    assert len(cmds) > 150 and np.all(np.isfinite(cmds))
    assert np.max(np.abs(cmds[0] - _joints(nominal_state))) <= np.max(acceleration) * DT ** 2 + 1e-6  # from rest
    steps = np.abs(np.diff(cmds, axis=0))
    assert np.all(steps <= speed * DT + 1e-6)  # each joint's own speed limit, every tick
    assert np.max(steps) == pytest.approx(memq_scenario.hardware.max_joint_speed * DT, abs=1e-6)  # 0.004 rad
    speeds = np.diff(cmds, axis=0) / DT
    assert np.all(np.abs(np.diff(speeds, axis=0)) <= acceleration * DT + 1e-3)  # and acceleration limit
    knee, shoulder = JOINTS.index("leg_left_4_joint"), JOINTS.index("arm_left_1_joint")
    assert np.max(steps[:, shoulder]) < 0.6 * np.max(steps[:, knee])  # per joint, from the model
    assert np.all(cmds <= hi + 1e-6) and np.all(cmds >= lo - 1e-6)  # the joint limits
    seq = [m.joint_position[list(m.joint_name).index(META_SEQ)] for m in peer.messages]
    assert seq == list(range(1, len(seq) + 1))  # a sequence number on every command
    assert {m.joint_position[list(m.joint_name).index(META_BOOT)] for m in peer.messages} == {BOOT}
    assert len({m.joint_position[list(m.joint_name).index(META_SESSION)] for m in peer.messages}) == 1


def test_a_sub_tick_estop_pulse_latches_and_only_a_release_then_a_fresh_state_ends_it(memq_scenario, nominal_state):
    target = _joints(nominal_state) + 0.2
    sim, peer, clock = _guarded(memq_scenario, nominal_state, target)
    _run(sim, peer, clock, 0.05, state=nominal_state)
    peer.estop(1.0)  # a pulse shorter than a tick: both between the same two ticks
    peer.estop(0.0)
    n = len(peer.messages)
    _run(sim, peer, clock, 0.05, state=nominal_state)
    frozen = np.array(peer.commands[n + 1:])
    assert len(frozen) > 20 and np.all(frozen == frozen[0])
    assert _status(sim, "command_guard.status", GUARD_FIELDS)["estop"] == 1.0
    peer.estop(0.0, release=1.0)  # the release, but no fresh state yet: still frozen
    n = len(peer.messages)
    _run(sim, peer, clock, 0.02)
    assert np.all(np.array(peer.commands[n:]) == frozen[0])
    assert _status(sim, "command_guard.status", GUARD_FIELDS)["release_pending"] == 1.0
    moved = nominal_state.copy()
    moved[7:29] += 0.01  # the robot was held by its own side meanwhile, a little elsewhere
    n = len(peer.messages)
    _run(sim, peer, clock, 0.05, state=moved)
    after = np.array(peer.commands[n:])
    status = _status(sim, "command_guard.status", GUARD_FIELDS)
    assert status["estop"] == 0.0 and status["releases"] == 1.0
    restart = np.flatnonzero(np.any(after != frozen[0], axis=1))[0]
    _, acceleration = joint_rate_limits(memq_scenario, nominal_state)
    assert np.all(np.abs(after[restart] - _joints(moved)) <= acceleration * DT ** 2 + 1e-6)  # again from the
    # measured joints, at rest
    assert np.all(np.abs(np.diff(after[restart:], axis=0)) <= 0.004 + 1e-6)


def test_the_guard_holds_while_tripped_and_follows_only_when_valid(memq_scenario, nominal_state):
    """Fails if the guard follows the controller while the watchdog is tripped."""
    lo, hi, index = command_limits(memq_scenario)
    speed, acceleration = joint_rate_limits(memq_scenario, nominal_state)
    guard = CommandGuard(lcm=DrakeLcm("memq://"), channel="TALOS_COMMAND", period=DT, lower=lo, upper=hi,
                         max_speed=speed, max_acceleration=acceleration, joint_index=index)
    c = guard.CreateDefaultContext()
    guard.GetInputPort("robot.state_estimated").FixValue(c, nominal_state)
    guard.GetInputPort("watchdog.status").FixValue(c, np.zeros(len(WATCHDOG_FIELDS)))
    sent = lambda: np.array(guard.GetOutputPort("robot.joint_position_command_sent").Eval(c))  # noqa: E731
    joints = _joints(nominal_state)
    for k, valid in enumerate([1] * 20 + [0] * 30 + [1] * 20):
        guard.GetInputPort("robot.state_valid").FixValue(c, [float(valid)])
        guard.GetInputPort("robot.joint_position_command").FixValue(c, joints + 0.05 * np.sin(0.3 * k + 1))
        before = sent()
        c.SetTime(k * DT)
        c.SetDiscreteState(guard.EvalUniquePeriodicDiscreteUpdate(c).get_vector().value())
        if 1 <= k < 20 or k >= 51:
            assert not np.array_equal(sent(), before), f"the guard did not follow a valid state (tick {k})"
        if 20 <= k < 50:
            assert np.array_equal(sent(), before), f"the guard followed the controller while tripped (tick {k})"


def test_rate_limited_reaches_the_target_without_overshoot_at_the_limits():
    q, v = np.zeros(2), np.zeros(2)
    lim = dict(lower=np.full(2, -5.0), upper=np.full(2, 5.0), max_speed=np.array([1.0, 2.0]),
               max_acceleration=np.array([10.0, 50.0]), dt=DT)
    path = []
    for _ in range(1000):
        q, v_new = rate_limited(np.array([0.5, -0.5]), q, v, **lim)
        assert np.all(np.abs(v_new - v) <= lim["max_acceleration"] * DT + 1e-9)
        assert np.all(np.abs(v_new) <= lim["max_speed"] + 1e-9)
        v = v_new
        path.append(q.copy())
    path = np.array(path)
    assert np.allclose(path[-1], [0.5, -0.5], atol=1e-9)
    assert np.max(path[:, 0]) <= 0.5 + 1e-3 and np.min(path[:, 1]) >= -0.5 - 1e-3  # within a mrad


def test_a_non_finite_command_is_never_published(memq_scenario, nominal_state):
    target = _joints(nominal_state)
    target[3] = np.nan
    sim, peer, clock = _guarded(memq_scenario, nominal_state, target)
    _run(sim, peer, clock, 0.05, state=nominal_state)
    cmds = np.array(peer.commands)
    assert len(cmds) > 10 and np.all(np.isfinite(cmds))
    assert np.allclose(cmds[-1], _joints(nominal_state), atol=1e-6)  # held at the measured posture


def test_a_following_error_trips_the_guard_until_a_release(memq_scenario, nominal_state):
    hw = memq_scenario.hardware
    sim, peer, clock = _guarded(memq_scenario, nominal_state, _joints(nominal_state))
    _run(sim, peer, clock, 0.05, state=nominal_state)
    stuck = nominal_state.copy()
    stuck[7 + STATE_JOINTS.index("arm_right_4_joint")] -= hw.following_error + 0.05  # the arm cannot follow
    _run(sim, peer, clock, hw.following_error_time - 0.05, state=stuck)
    assert _status(sim, "command_guard.status", GUARD_FIELDS)["following_error_tripped"] == 0.0  # not yet
    _run(sim, peer, clock, 0.1, state=stuck)
    status = _status(sim, "command_guard.status", GUARD_FIELDS)
    assert status["following_error_tripped"] == 1.0 and status["max_following_error_rad"] > hw.following_error
    n = len(peer.messages)
    _run(sim, peer, clock, 0.05, state=nominal_state)  # the arm is back: still held until a release
    assert np.all(np.array(peer.commands[n:]) == peer.commands[n])
    peer.estop(0.0, release=1.0)
    _run(sim, peer, clock, 0.02, state=nominal_state)
    assert _status(sim, "command_guard.status", GUARD_FIELDS)["following_error_tripped"] == 0.0


def _watchdog(nominal_state, scenario, clock, **kw):
    lo, hi, speed = state_limits(scenario)
    lcm = DrakeLcm("memq://")
    dog = StateWatchdog(np.zeros(len(STATE_NAMES)), lcm=lcm, period=DT, max_age=0.05, lower=lo, upper=hi,
                        speed=speed, clock=clock, **kw)
    return dog, dog.CreateDefaultContext(), Peer(lcm)


def _tick(dog, context, t):
    context.SetTime(t)
    dog.CalcForcedUnrestrictedUpdate(context, context.get_mutable_state())


def _dog_status(dog, context):
    return dict(zip(WATCHDOG_FIELDS, dog.GetOutputPort("watchdog.status").Eval(context)))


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


# kind -> the reason it is counted under
BAD = {"stale": "stale", "nan": "malformed", "missing_joint": "malformed", "empty": "malformed",
       "wrong_size": "malformed", "quaternion": "malformed", "garbage": "undecodable", "foreign_boot": "foreign",
       "repeated_utime": "order", "future_stamp": "future", "joint_jump": "implausible",
       "beyond_limit": "implausible", "base_jump": "implausible"}


@pytest.mark.parametrize("kind", list(BAD))
def test_a_bad_state_is_held_and_flagged_never_raised(memq_scenario, nominal_state, kind, caplog):
    clock = LockstepClock()
    dog, context, peer = _watchdog(nominal_state, memq_scenario, clock, boot=BOOT)
    status = lambda: _dog_status(dog, context)  # noqa: E731
    peer.state(nominal_state, 0.0)
    _tick(dog, context, 0.0)
    assert dog.GetOutputPort("robot.state_valid").Eval(context)[0] == 1.0
    assert np.allclose(dog.GetOutputPort("robot.state_estimated").Eval(context), nominal_state, atol=1e-6)
    clock.now = 0.01
    moved = nominal_state.copy()
    moved[7:29] += 0.005
    utime = 8_000
    if kind == "stale":
        clock.now = 0.2  # received 192 ms after it was stamped
    elif kind == "repeated_utime":
        utime = 0
    elif kind == "future_stamp":
        utime = 10_000_000  # 10 s ahead
    elif kind == "joint_jump":
        moved[7 + STATE_JOINTS.index("leg_left_4_joint")] += 1.5
    elif kind == "beyond_limit":
        moved[7 + STATE_JOINTS.index("arm_left_4_joint")] = 0.3  # its upper limit is 0
    elif kind == "base_jump":
        moved[4] += 0.5
    if kind == "garbage":
        peer.lcm.Publish("TALOS_STATE", b"\x00garbage, not an lcmt_robot_state")
    else:
        msg = encode_state(moved, utime=utime, boot=BOOT + 1 if kind == "foreign_boot" else BOOT)
        if kind in _bad_states(moved):
            _bad_states(moved)[kind](msg)
        peer.lcm.Publish("TALOS_STATE", msg.encode())
    with caplog.at_level(logging.WARNING):
        _tick(dog, context, clock.now)
    assert dog.GetOutputPort("robot.state_valid").Eval(context)[0] == 0.0
    assert np.allclose(dog.GetOutputPort("robot.state_estimated").Eval(context), nominal_state, atol=1e-6)
    assert status()["tripped"] == 1.0 and status()["trips"] == 1.0
    assert status()["states_rejected"] == 1.0 and status()[f"rejected_{BAD[kind]}"] == 1.0
    assert "watchdog" in caplog.text and "holding the last safe command" in caplog.text
    # valid, fresh, plausible states clear the flag (once the ticks come on time again: the
    # test's clock jumped)
    ok = nominal_state.copy()
    ok[7:29] += 0.002
    for k in range(12):
        clock.now = 0.3 + k * DT
        peer.state(ok, clock.now)
        _tick(dog, context, clock.now)
    assert dog.GetOutputPort("robot.state_valid").Eval(context)[0] == 1.0


def test_a_joint_jump_held_for_half_a_second_stays_refused(memq_scenario, nominal_state):
    clock = LockstepClock()
    dog, context, peer = _watchdog(nominal_state, memq_scenario, clock, boot=BOOT)
    jumped = nominal_state.copy()
    jumped[7 + STATE_JOINTS.index("leg_right_4_joint")] += 1.5
    for k in range(300):  # 50 ms of good states, then the jumped state every 2 ms for 0.5 s
        t = k * DT
        clock.now = t + DT
        peer.state(nominal_state if k < 25 else jumped, t)
        _tick(dog, context, t + DT)
        valid = dog.GetOutputPort("robot.state_valid").Eval(context)[0]
        assert valid == (1.0 if k < 25 else 0.0), k
    s = _dog_status(dog, context)
    assert s["rejected_implausible"] == 275 and s["states_received"] == 25
    assert np.allclose(dog.GetOutputPort("robot.state_estimated").Eval(context), nominal_state, atol=1e-6)


@pytest.mark.parametrize("first", [False, True], ids=["after_valid_states", "as_the_first_state"])
def test_a_future_stamp_then_silence_trips_within_50_ms_of_wall_time(memq_scenario, nominal_state, first):
    """The receipt clock is the monotonic clock: a stamp cannot blind the watchdog. After
    valid states, a stamp 10 s ahead is refused at once; as the very first state (nothing to
    compare it with) it is taken, and the silence after it trips on the receipt clock."""
    dog, context, peer = _watchdog(nominal_state, memq_scenario, time.monotonic, boot=BOOT)
    t0 = time.monotonic()
    for k in range(0 if first else 10):  # valid states, stamped with the robot's clock (its own epoch)
        peer.state(nominal_state, 100.0 + k * DT)
        _tick(dog, context, k * DT)
        time.sleep(DT)
    assert first or dog.GetOutputPort("robot.state_valid").Eval(context)[0] == 1.0
    peer.state(nominal_state, 100.0 + 10.0)  # stamped 10 s in the future, then nothing
    received = time.monotonic()
    valid, tripped_at, gaps, last = [], None, [], time.monotonic()
    while time.monotonic() - received < 0.5:
        _tick(dog, context, time.monotonic() - t0)
        now = time.monotonic()
        gaps.append(now - last)
        last = now
        valid.append(dog.GetOutputPort("robot.state_valid").Eval(context)[0])
        if tripped_at is None and valid[-1] == 0.0 and (not first or 1.0 in valid):
            tripped_at = now
        time.sleep(0.0005)
    s = _dog_status(dog, context)
    assert s["rejected_future"] == (0.0 if first else 1.0)
    assert tripped_at is not None and tripped_at - received <= 0.050 + max(gaps)  # 50 ms, to the tick
    if first:
        assert tripped_at - received >= 0.040  # by the age on the receipt clock, not at once
        assert valid[0] == 1.0
    assert valid[-1] == 0.0  # and it stays tripped in the silence
    assert 400 < s["age_ms"] < 600  # the age counts on the wall clock, whatever the stamp said


def test_overruns_are_counted_and_ten_in_a_row_trip_the_watchdog(memq_scenario, nominal_state):
    clock = LockstepClock()
    dog, context, peer = _watchdog(nominal_state, memq_scenario, clock, boot=BOOT)
    t = 0.0
    for k in range(40):  # ticks 3 ms apart (a 2 ms period) from tick 10 to 24, on time around
        t += 0.003 if 10 <= k < 25 else DT
        clock.now = t
        peer.state(nominal_state, t)
        _tick(dog, context, k * DT)
        s = _dog_status(dog, context)
        behind = 19 <= k < 34  # the 10th late tick trips it, 10 on-time ticks clear it
        assert s["loop_behind"] == float(behind) and s["valid"] == float(not behind), k
    assert s["overruns"] == 15 and s["trips"] == 1 and s["max_tick_gap_ms"] == pytest.approx(3.0)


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
    # the NaN is no measurement: the integrator takes that foot's error as zero, exactly as if
    # the wrench measured were the planned one, and the other effectors' as usual
    x_none, cmd_none = core.step(x, q, tau, contact, plan, dict(meas, left_foot=plan["left_foot"]))
    assert np.array_equal(x_bad, x_none) and np.array_equal(cmd, cmd_none)
    x_meas, _ = core.step(x, q, tau, contact, plan, meas)
    assert not np.array_equal(x_bad, x_meas)      # the measured error would have moved it
    x_ok, cmd_ok = core.step(x_bad, q, tau, contact, plan, meas)
    assert np.all(np.isfinite(x_ok)) and np.all(np.isfinite(cmd_ok))


def test_a_nan_wrench_never_reaches_a_published_command_and_the_command_recovers(memq_scenario, nominal_state):
    """SEIKO's real retargeting and controller on the hardware station, standing still."""
    def run(nan_from, nan_to):
        builder, station, lcm, clock = _station_sim(memq_scenario, nominal_state, measured=(nominal_state, 0, 0.0))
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
        _run(sim, peer, clock, nan_from, state=nominal_state, wrenches=feet)
        _run(sim, peer, clock, nan_to - nan_from, state=nominal_state, wrenches=feet | {"left_foot": [np.nan] * 6})
        _run(sim, peer, clock, 0.06, state=nominal_state, wrenches=feet)
        return np.array(peer.commands)

    clean, poisoned = run(0.04, 0.04 + DT), run(0.02, 0.04)
    assert np.all(np.isfinite(poisoned))
    # valid wrenches again: the command goes on as if the NaNs were a short sensor dropout
    assert np.max(np.abs(poisoned[-1] - clean[-1])) < 2e-3


def test_the_watchdog_and_guard_keep_their_state_in_the_context(memq_scenario, nominal_state):
    """Two contexts ticked in turn end where each ends alone (docs/architecture.md §Conventions)."""
    lo, hi, index = command_limits(memq_scenario)
    speed, acceleration = joint_rate_limits(memq_scenario, nominal_state)
    guard = CommandGuard(lcm=DrakeLcm("memq://"), channel="TALOS_COMMAND", period=DT, lower=lo, upper=hi,
                         max_speed=speed, max_acceleration=acceleration, joint_index=index)

    def context(offset):
        c = guard.CreateDefaultContext()
        guard.GetInputPort("robot.joint_position_command").FixValue(c, _joints(nominal_state) + offset)
        guard.GetInputPort("robot.state_estimated").FixValue(c, nominal_state)
        guard.GetInputPort("robot.state_valid").FixValue(c, [1.0])
        guard.GetInputPort("watchdog.status").FixValue(c, np.zeros(len(WATCHDOG_FIELDS)))
        return c

    a, b, alone = context(0.1), context(-0.1), context(0.1)
    for _ in range(5):
        for c in (a, b, alone):
            c.SetDiscreteState(guard.EvalUniquePeriodicDiscreteUpdate(c).get_vector().value())
    sent = lambda c: guard.GetOutputPort("robot.joint_position_command_sent").Eval(c)  # noqa: E731
    assert np.array_equal(sent(a), sent(alone)) and not np.array_equal(sent(a), sent(b))
    # the watchdog: two contexts read the same messages, each from its own cursor
    clock = LockstepClock()
    dog, first, peer = _watchdog(nominal_state, memq_scenario, clock, boot=BOOT)
    second = dog.CreateDefaultContext()
    peer.state(nominal_state, 0.0)
    _tick(dog, first, 0.0)
    _tick(dog, second, 0.0)
    for c in (first, second):
        assert _dog_status(dog, c)["states_received"] == 1.0


def test_an_estop_after_a_burst_of_10k_states_latches(memq_scenario, nominal_state):
    """Each channel has its own wire: a flood on the state channel (more than its buffer holds:
    the loss is counted and trips the watchdog) does not hide an e-stop behind it."""
    sim, peer, clock = _guarded(memq_scenario, nominal_state, _joints(nominal_state))
    _run(sim, peer, clock, 0.02, state=nominal_state)
    t = sim.get_context().get_time()
    data = encode_state(nominal_state, utime=int(t * 1e6), boot=BOOT).encode()
    for _ in range(10_000):
        peer.lcm.Publish("TALOS_STATE", data)
    peer.estop(1.0)
    _run(sim, peer, clock, 0.004)
    assert _status(sim, "command_guard.status", GUARD_FIELDS)["estop"] == 1.0
    s = _status(sim, "watchdog.status", WATCHDOG_FIELDS)
    assert s["rejected_dropped"] == 10_000 - 1024 and s["tripped"] == 1.0
