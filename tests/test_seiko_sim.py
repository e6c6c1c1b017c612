"""SEIKO in the simulated reach station: standing, enable -> disable on the platform,
enable in the air (short simulations)."""
import numpy as np
import pytest

from apps.bench_seiko import SeikoRun
from diagrams.scenario import load_scenario
from systems.robot_model import BALL_RADIUS
from systems.seiko.params import FREE, SeikoParams

pytestmark = pytest.mark.slow  # multi-second simulations


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(task="reach")


def test_stand_and_enable_disable_on_platform(scenario):
    run = SeikoRun(scenario, seed=0, retarget_params=SeikoParams(hand_force_target=30.0))
    run.advance(1.0)
    _, x = run.log("state")
    assert np.linalg.norm(x[4:7, -1] - x[4:7, 0]) < 0.02  # standing through SEIKO is steady
    fz = run.measured_wrench("left_foot")[5] + run.measured_wrench("right_foot")[5]
    assert fz == pytest.approx(run.wb.retargeting.core.mass * 9.81, rel=0.05)
    top = run.plant.GetFrameByName("left_top").CalcPoseInWorld(run.pc).translation()
    xy = top[:2] + [-0.07, 0.0]
    rh0 = run.start["right_hand"][:3]
    run.command("right_hand", [rh0[0], rh0[1], top[2] + 0.2]); run.advance(1.5)
    run.command("right_hand", np.r_[xy, top[2] + BALL_RADIUS + 0.04]); run.advance(2.5)
    run.command("right_hand", np.r_[xy, top[2] + BALL_RADIUS - 0.001]); run.advance(1.0)
    run.command("right_hand", contact=1.0)
    run.advance(0.1)
    state_port = run.wb.retargeting.GetOutputPort("right_hand.contact_state")
    assert state_port.Eval(run.rc)[0] == 1.0
    run.advance(4.0)
    f_meas = run.measured_wrench("right_hand")[5]
    f_plan = run.seiko_state().effectors["right_hand"].wrench[5]
    assert f_plan == pytest.approx(30.0, abs=1.0)
    assert f_meas == pytest.approx(f_plan, rel=0.2)
    t_dis = run.ctx.get_time()
    run.command("right_hand", np.r_[xy, top[2] + BALL_RADIUS + 0.03], contact=0.0)  # lift at release
    run.advance(1.0)
    assert state_port.Eval(run.rc)[0] == 1.0  # still carrying load: waits
    assert run.seiko_state().effectors["right_hand"].wrench[5] < f_plan - 5.0
    for _ in range(40):
        run.advance(0.1)
        if run.seiko_state().effectors["right_hand"].phase == FREE:
            break
    assert state_port.Eval(run.rc)[0] == 0.0
    assert run.ctx.get_time() - t_dis >= 0.9 * f_plan / 10.0  # the rate limit sets the duration
    run.advance(0.3)
    t, meas = run.log("right_hand.wrench")
    fz = meas[5, t >= t_dis]
    assert np.max(np.abs(np.diff(fz))) < 5.0  # smooth release
    assert not run.fell() and run.seiko_state().qp_failures == 0


def test_enable_in_the_air_does_no_harm(scenario):
    run = SeikoRun(scenario, seed=0)
    run.advance(0.5)
    run.command("right_hand", contact=1.0)
    run.advance(2.5)
    st = run.seiko_state().effectors["right_hand"]
    assert st.phase != FREE
    assert st.wrench[5] <= run.wb.retargeting.params.hand_force[0] + 1.0  # only the minimum planned
    run.command("right_hand", contact=0.0)
    run.advance(2.0)
    assert run.seiko_state().effectors["right_hand"].phase == FREE
    _, x = run.log("state")
    assert not run.fell() and np.linalg.norm(x[4:7, -1] - x[4:7, 0]) < 0.03
