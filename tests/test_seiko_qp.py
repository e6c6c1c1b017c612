"""SEIKO retargeting QP in isolation on the robot-only plant (no simulation)."""
import copy

import numpy as np
import pytest

from diagrams.scenario import load_scenario
from diagrams.station import MakeControllerPlant, MakeStation, station_plant
from systems.robot_model import JOINTS
from systems.seiko.params import DISABLING, ENABLED, FREE, SeikoParams
from systems.seiko.retargeting import SeikoRetargetingQP


@pytest.fixture(scope="module")
def setup():
    scenario = load_scenario(task="reach")
    sp = station_plant(MakeStation(scenario, seed=0))
    q0 = sp.GetPositions(sp.CreateDefaultContext(), sp.GetModelInstanceByName("talos"))
    return scenario, q0


def make(setup, **kw):
    scenario, q0 = setup
    core = SeikoRetargetingQP(MakeControllerPlant(scenario), SeikoParams(**kw), dict(scenario.robot.initial_posture))
    return core, core.initial_state(q0)


def commands(state, dl=None, dr=None):
    cmd = {e: state.last_command[e].copy() for e in ("left_hand", "right_hand")}
    if dl is not None:
        cmd["left_hand"][:3] += dl
    if dr is not None:
        cmd["right_hand"][:3] += dr
    return cmd


# SEIKO's documented limits (docs/seiko.md), checked against SeikoParams' defaults below
TORQUE_SCALE, FRICTION, COP_X, COP_Y = 0.65, 0.6, 0.04, 0.03
NORMAL_FORCE = {"plane": (100.0, 1000.0), "point": (10.0, 150.0)}  # N: feet, ball hand


def test_the_documented_limits_are_the_defaults():
    p = SeikoParams()
    assert (p.torque_scale, p.friction, p.cop_x, p.cop_y) == (TORQUE_SCALE, FRICTION, COP_X, COP_Y)
    assert (tuple(p.foot_force), tuple(p.hand_force)) == (NORMAL_FORCE["plane"], NORMAL_FORCE["point"])


def joint_torques_and_limits(core, s):
    """τ = −(g(q) + Σ Jᵢᵀ wᵢ) on the joints, computed here from Drake (gravity forces and
    Jacobians on a fresh context of the robot plant), and 0.65 × the actuators' effort."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from systems.robot_model import EFFECTORS

    plant = core.plant
    robot = plant.GetModelInstanceByName("talos")
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, s.q)
    W = plant.world_frame()
    gen = plant.CalcGravityGeneralizedForces(context)
    for e, st in s.effectors.items():
        if st.phase != FREE:
            frame = plant.GetFrameByName(EFFECTORS[e][0], robot)
            J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), W, W)
            gen = gen + J.T @ st.wrench
    joints = [plant.GetJointByName(j, robot) for j in JOINTS]
    effort = {plant.get_joint_actuator(i).joint().name(): plant.get_joint_actuator(i).effort_limit()
              for i in plant.GetJointActuatorIndices(robot)}
    tau = -gen[[j.velocity_start() for j in joints]]
    return tau, TORQUE_SCALE * np.array([effort[j] for j in JOINTS])


def limit_ratios(core, s) -> dict:
    """How close state s is to each limit (1 = on the bound), per limit and effector."""
    tau, lim = joint_torques_and_limits(core, s)
    out = {"torque": float(np.max(np.abs(tau) / lim))}
    for e, st in s.effectors.items():
        if st.phase == FREE:
            continue
        tl, fl = st.R_contact.T @ st.wrench[:3], st.R_contact.T @ st.wrench[3:]
        out[f"{e}.friction"] = max(abs(fl[0]), abs(fl[1])) / (FRICTION * fl[2])
        if core.kind[e] == "plane":
            out[f"{e}.cop_x"] = abs(tl[1]) / (COP_X * fl[2])
            out[f"{e}.cop_y"] = abs(tl[0]) / (COP_Y * fl[2])
    return out


def check_solution(core, s, tol=1.0):
    """Equilibrium, torque limits, friction, CoP and normal-force bounds at state s."""
    kin = core.kinematics(s.q)
    res = core.equilibrium_residual(kin, s.effectors)
    assert np.all(np.abs(res) < tol), f"floating-base equilibrium residual {res}"
    tau, lim = joint_torques_and_limits(core, s)
    assert np.all(np.abs(tau) <= lim * 1.01 + 0.05), "torque limit"
    for e, st in s.effectors.items():
        if st.phase == FREE:
            continue
        tl, fl = st.R_contact.T @ st.wrench[:3], st.R_contact.T @ st.wrench[3:]
        fmin, fmax = NORMAL_FORCE[core.kind[e]]
        assert fl[2] >= (st.fmin if st.phase == ENABLED else 0.0) - tol and fl[2] <= fmax + tol, (e, fl)
        assert abs(fl[0]) <= FRICTION * fl[2] + 1e-2 and abs(fl[1]) <= FRICTION * fl[2] + 1e-2, (e, fl)
        if core.kind[e] == "plane":
            assert abs(tl[0]) <= COP_Y * fl[2] + 1e-2, (e, "CoP y", tl, fl)
            assert abs(tl[1]) <= COP_X * fl[2] + 1e-2, (e, "CoP x", tl, fl)
        else:
            assert np.allclose(st.wrench[:3], 0.0)


def test_initial_state_is_in_equilibrium(setup):
    core, s = make(setup)
    check_solution(core, s, tol=1e-6)
    fz = s.effectors["left_foot"].wrench[5] + s.effectors["right_foot"].wrench[5]
    assert fz == pytest.approx(core.mass * 9.81, rel=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("push, support, saturated", [
    # forward and down with the hand support: the torque limits, the feet's CoP-x and the
    # support's friction saturate
    ([0.8, -0.1, -0.3], 1.0, ("torque", "left_foot.cop_x", "right_foot.cop_x", "right_hand.friction")),
    # far to the left without support: the CoP-y bound of both feet
    ([0.0, 0.8, -0.2], 0.0, ("torque", "left_foot.cop_y", "right_foot.cop_y")),
])
def test_every_limit_holds_and_is_reached_when_pushed(setup, push, support, saturated):
    """The left hand pushed out of reach: every tick's solution keeps the equilibrium and the
    documented limits, and the push does drive the named limits onto their bounds. (The
    feet's friction is never reached: with no external horizontal load their tangential
    forces are internal forces, which the wrench cost keeps near zero.)"""
    core, s = make(setup, hand_force_target=60.0)
    s = core.step(s, commands(s), {"right_hand": support})
    cmd = commands(s, dl=push)
    reached = {}
    for k in range(600):
        s = core.step(s, cmd, {"right_hand": support})
        for name, r in limit_ratios(core, s).items():
            reached[name] = max(reached.get(name, 0.0), r)
        if k % 50 == 0:
            check_solution(core, s)
    check_solution(core, s)
    assert s.qp_failures == 0
    for name in saturated:
        assert reached[name] > 0.98, (name, reached)
    assert all(r < 1.02 for r in reached.values()), reached


def test_solutions_satisfy_constraints_while_saturating(setup):
    """Left hand pushed far forward and down, right hand in contact (planned): the hand
    reaches further, and the QP's torque prediction matches the next state's torques."""
    core, s = make(setup, hand_force_target=60.0)
    s = core.step(s, commands(s), {"right_hand": 1.0})
    assert s.effectors["right_hand"].phase == ENABLED
    cmd = commands(s, dl=[0.8, -0.1, -0.3])
    x0 = core.kinematics(s.q).poses["left_hand"][0][0]
    for k in range(600):
        s = core.step(s, cmd, {"right_hand": 1.0})
    check_solution(core, s)
    assert s.qp_failures == 0
    assert core.kinematics(s.q).poses["left_hand"][0][0] > x0 + 0.2
    # the torque prediction of the QP matches the torques at the next state
    s2 = core.step(s, cmd, {"right_hand": 1.0})
    tau_next, _ = joint_torques_and_limits(core, s2)
    assert np.max(np.abs(tau_next - s2.tau)) < 1.0


def test_nan_command_rejected_and_last_valid_held(setup):
    core, s = make(setup)
    good = commands(s, dl=[0.05, 0.0, 0.0])
    s = core.step(s, good, {})
    for bad_value in (np.nan, np.inf):
        bad = copy.deepcopy(good)
        bad["left_hand"][1] = bad_value
        ref = core.step(s, good, {})
        out = core.step(s, bad, {})
        assert out.rejected_commands == s.rejected_commands + 1 and out.last_rejected
        np.testing.assert_allclose(out.last_command["left_hand"], good["left_hand"])
        np.testing.assert_allclose(out.q, ref.q, atol=1e-9)
    zero_quat = copy.deepcopy(good)
    zero_quat["left_hand"][3:] = 0.0
    assert core.step(s, zero_quat, {}).last_rejected
    nan_contact = core.step(s, good, {"right_hand": np.nan})
    assert nan_contact.last_rejected and nan_contact.effectors["right_hand"].phase == FREE


def test_unreachable_command_is_clamped_and_balanced(setup):
    core, s = make(setup)
    cmd = commands(s, dl=[3.0, 2.0, -2.0])
    prev = core.kinematics(s.q).poses["left_hand"][0]
    for k in range(500):
        s = core.step(s, cmd, {})
        kin = core.kinematics(s.q)
        p = kin.poses["left_hand"][0]
        # per-axis bang-bang velocity limit of the filtered command (the QP follows it)
        assert np.max(np.abs(p - prev)) <= core.p.max_lin_vel * core.p.dt * 1.5 + 1e-6
        assert np.linalg.norm(s.filters["left_hand"].p - p) < core.p.clamp_radius_pos + 0.02
        prev = p
    assert s.command_clamped and s.qp_failures == 0
    check_solution(core, s)


@pytest.mark.slow
def test_disable_under_load_waits_for_zero_force(setup):
    core, s = make(setup, hand_force_target=30.0)
    cmd = commands(s)
    for _ in range(int(3.5 / core.p.dt)):
        s = core.step(s, cmd, {"right_hand": 1.0})
    fn = s.effectors["right_hand"].wrench[5]
    assert fn > 25.0
    rate = core.p.hand_wrench_rate * core.p.dt
    ticks = 0
    while True:
        prev = s.effectors["right_hand"].wrench[5]
        s = core.step(s, cmd, {"right_hand": 0.0})
        ticks += 1
        st = s.effectors["right_hand"]
        if st.phase == FREE:
            assert prev <= rate + 1e-6  # released only once the force is ~0
            break
        assert st.phase == DISABLING
        assert prev - st.wrench[5] <= rate + 1e-6  # no faster than the rate limit
        assert ticks < 2 * fn / rate
    assert ticks >= 0.9 * fn / rate  # the rate limit sets the duration
    check_solution(core, s)


def test_failed_qp_holds_last_solution(setup):
    core, s = make(setup)
    s = core.step(s, commands(s, dl=[0.1, 0, 0]), {})
    bad = s.copy()
    for foot in ("left_foot", "right_foot"):  # two feet cannot carry 1200 N of an 872 N robot
        bad.effectors[foot].fmin = 600.0
    core.p.foot_wrench_rate = 1e6  # (nor is the minimum kept reachable by the rate limit)
    s = bad
    out = core.step(s, commands(s, dl=[0.1, 0, 0]), {})
    assert out.qp_failures == s.qp_failures + 1 and not out.last_ok
    np.testing.assert_array_equal(out.q, s.q)
    for e in s.effectors:
        np.testing.assert_array_equal(out.effectors[e].wrench, s.effectors[e].wrench)


@pytest.mark.slow
def test_release_waits_for_the_measured_force(setup):
    """Planned force at zero is not enough: a hand still pressed on the surface (measured
    force above hand_release_force) stays in contact until the surface lets go."""
    core, s = make(setup, hand_force_target=20.0)
    cmd = commands(s)
    pressed = {"right_hand": np.array([0, 0, 0, 0, 0, 25.0])}
    for _ in range(int(2.5 / core.p.dt)):
        s = core.step(s, cmd, {"right_hand": 1.0}, pressed)
    assert s.effectors["right_hand"].wrench[5] > 15.0
    for _ in range(int(4.0 / core.p.dt)):  # more than the rate limit needs to unload
        s = core.step(s, cmd, {"right_hand": 0.0}, pressed)
    st = s.effectors["right_hand"]
    assert st.phase == DISABLING and st.wrench[5] <= core.p.hand_wrench_rate * core.p.dt + 1e-6
    light = {"right_hand": np.array([0, 0, 0, 0, 0, 0.5 * core.p.hand_release_force])}
    s = core.step(s, cmd, {"right_hand": 0.0}, light)
    assert s.effectors["right_hand"].phase == FREE
    check_solution(core, s)


def test_controller_hand_force_loop_moves_the_hand_along_the_normal(setup):
    """Measured above planned: the hand's arm command lifts it (and lowers it below)."""
    from systems.robot_model import EFFECTORS
    from systems.seiko_controller import SeikoControllerCore, SeikoControllerParams

    scenario, q0 = setup
    plant = MakeControllerPlant(scenario)
    ctl = SeikoControllerCore(plant, SeikoControllerParams())
    effs = list(EFFECTORS)
    contact = np.array([1.0 if e in ("left_foot", "right_foot", "right_hand") else 0.0 for e in effs])
    plan = {e: np.zeros(6) for e in effs}
    plan["right_hand"][5] = 50.0
    ctx = plant.CreateDefaultContext()
    frame = plant.GetFrameByName(EFFECTORS["right_hand"][0])

    def hand_z(excess):
        meas = {e: plan[e].copy() for e in effs}
        meas["right_hand"][5] += excess
        xc = ctl.zero_state()
        for _ in range(100):
            xc, cmd = ctl.step(xc, q0, np.zeros(len(JOINTS)), contact, plan, meas)
        q = q0.copy()
        q[ctl.jq] = cmd
        plant.SetPositions(ctx, q)
        return frame.CalcPoseInWorld(ctx).translation()[2]

    z0 = hand_z(0.0)
    assert hand_z(40.0) > z0 + 5e-4 and hand_z(-40.0) < z0 - 5e-4


def test_two_contexts_of_one_retargeting_system_do_not_interfere(setup):
    """The system keeps everything in its Context: two contexts stepped in turn with
    different commands each end where they end when run alone."""
    from pydrake.systems.analysis import Simulator

    from systems.seiko.system import SeikoRetargeting

    scenario, q0 = setup
    system = SeikoRetargeting(MakeControllerPlant(scenario), q0, SeikoParams(),
                              dict(scenario.robot.initial_posture))
    start = system.state(system.CreateDefaultContext()).last_command

    def context_for(dx, contact):
        context = system.CreateDefaultContext()
        for hand in ("left_hand", "right_hand"):
            cmd = start[hand].copy()
            cmd[:3] += dx if hand == "left_hand" else [0.05, 0.0, -0.1]
            system.GetInputPort(f"{hand}.pose_command").FixValue(context, cmd)
        system.GetInputPort("right_hand.contact_command").FixValue(context, [contact])
        return Simulator(system, context)

    def result(sim):
        s = system.state(sim.get_context())
        return np.concatenate([s.q, s.effectors["right_hand"].wrench,
                               system.GetOutputPort("left_hand.pose_retargeted").Eval(sim.get_context())])

    alone = context_for([0.1, 0.0, -0.05], 0.0)
    alone.AdvanceTo(0.4)
    a, b = context_for([0.1, 0.0, -0.05], 0.0), context_for([-0.05, 0.1, 0.0], 1.0)
    for t in np.arange(0.02, 0.4 + 1e-9, 0.02):
        a.AdvanceTo(t)
        b.AdvanceTo(t)
    assert np.array_equal(result(a), result(alone))
    assert not np.allclose(result(b), result(alone)), "the second context followed its own commands"


def test_kinematics_com_jacobian_and_gravity_equal_drakes(setup):
    """kinematics() takes the CoM Jacobian and the gravity forces from the mass matrix's
    momentum rows: the same as Drake's own calls at a tilted, bent posture."""
    from pydrake.multibody.tree import JacobianWrtVariable

    core, s = make(setup)
    q = s.q.copy()
    q[:4] = [0.96, 0.1, -0.2, 0.15]
    q[:4] /= np.linalg.norm(q[:4])
    q[core.jq] += np.linspace(-0.4, 0.4, len(JOINTS))
    kin = core.kinematics(q)
    plant, W = core.plant, core.plant.world_frame()
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    Jcom = plant.CalcJacobianCenterOfMassTranslationalVelocity(ctx, JacobianWrtVariable.kV, W, W)
    assert np.allclose(kin.com_jacobian, Jcom, rtol=0, atol=1e-12)
    assert np.allclose(kin.gravity, plant.CalcGravityGeneralizedForces(ctx), rtol=0, atol=1e-10)


def test_kinematics_are_frozen_and_read_only(setup):
    """One Kinematics serves the tick's QP, the pose outputs and the controller's Jacobians
    (the system's cache entry): nothing can change it in place, and its two forms of the
    poses agree."""
    import dataclasses

    core, s = make(setup)
    kin = core.kinematics(s.q)
    with pytest.raises(dataclasses.FrozenInstanceError):
        kin.q = s.q
    arrays = [kin.q, kin.gravity, kin.com, kin.com_jacobian, *kin.jacobians.values(),
              *(a for pose in kin.poses.values() for a in pose)]
    assert not any(a.flags.writeable for a in arrays)
    assert np.array_equal(kin.q, s.q) and not np.shares_memory(kin.q, s.q)
    for e, (p, R) in kin.poses.items():
        p_floats, R_floats = kin.poses_floats[e]
        assert p_floats == p.tolist() and np.array_equal(np.reshape(R_floats, (3, 3)), R)


def test_controller_takes_the_retargetings_jacobians_only_at_its_q(setup):
    """The effector_jacobians port holds the Jacobians at positions_retargeted; the
    controller's step gives the same command with them, and ignores them at another q."""
    from systems.robot_model import EFFECTORS
    from systems.seiko_controller import SeikoControllerCore, SeikoControllerParams
    from systems.seiko_math import EffectorJacobians
    from systems.seiko.system import SeikoRetargeting

    scenario, q0 = setup
    system = SeikoRetargeting(MakeControllerPlant(scenario), q0, SeikoParams(), dict(scenario.robot.initial_posture))
    context = system.CreateDefaultContext()
    jac = system.GetOutputPort("effector_jacobians").Eval(context)
    q = system.GetOutputPort("robot.positions_retargeted").Eval(context)
    assert np.array_equal(jac.q, q)
    ctl = SeikoControllerCore(MakeControllerPlant(scenario), SeikoControllerParams())
    effs = list(EFFECTORS)
    contact = np.array([1.0, 1.0, 0.0, 1.0])
    plan = {e: np.full(6, 5.0) for e in effs}
    meas = {e: np.full(6, 30.0) for e in effs}  # force errors and a pushed free hand
    x = np.full(ctl.nstate, 0.01)
    want = ctl.step(x, q, np.zeros(len(JOINTS)), contact, plan, meas)
    got = ctl.step(x, q, np.zeros(len(JOINTS)), contact, plan, meas, jac)
    assert all(np.array_equal(a, b) for a, b in zip(want, got))
    wrong = EffectorJacobians(q, {e: np.zeros_like(J) for e, J in jac.J.items()})
    bent = q.copy()
    bent[7] += 0.1
    other = ctl.step(x, bent, np.zeros(len(JOINTS)), contact, plan, meas, wrong)  # another q: ignored
    assert all(np.array_equal(a, b) for a, b in zip(ctl.step(x, bent, np.zeros(len(JOINTS)), contact, plan, meas),
                                                     other))
