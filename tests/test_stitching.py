"""Policy post-processing: resampling, blending, low-pass, hysteresis, mixer, stitcher."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from policies import stitching as S
from systems.shared_autonomy_mixer import SharedAutonomyMixer
from systems.trajectory_stitcher import TrajectoryStitcher

IDENTITY = [1.0, 0, 0, 0]


def knots(p0, p1, t0=0.0, n=32, gamma=0.0):
    t = t0 + 0.2 * np.arange(n)
    pos = np.linspace(p0, p1, n)
    pose = np.c_[pos, np.tile(IDENTITY, (n, 1))]
    return {"time": t, "left_hand.pose_command": pose, "right_hand.pose_command": pose.copy(),
            "right_hand.gamma": np.full(n, gamma)}


def test_resampling_is_exact_at_the_knots():
    rng = np.random.default_rng(0)
    k = knots([0.3, 0.2, 0.9], [0.5, 0.1, 1.0])
    k["left_hand.pose_command"][:, :3] += rng.normal(0, 0.01, (32, 3))
    q = rng.normal(size=(32, 4))
    k["left_hand.pose_command"][:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
    r = S.resample(k, 100.0)
    assert len(r["time"]) == 621
    at_knots = r["left_hand.pose_command"][::20]
    assert np.allclose(at_knots[:, :3], k["left_hand.pose_command"][:, :3], atol=1e-12)
    dots = np.abs(np.sum(at_knots[:, 3:] * k["left_hand.pose_command"][:, 3:], axis=1))
    assert np.allclose(dots, 1.0, atol=1e-9)
    mid = r["left_hand.pose_command"][10, :3]  # halfway between knots 0 and 1
    assert np.allclose(mid, k["left_hand.pose_command"][:2, :3].mean(0))


def test_blend_samples_one_time_as_the_vectorised_sampler_does():
    """blend's one-time sampler (plain floats, the stitcher's 100 Hz path) agrees with
    sample_pose everywhere: between knots, at them, past both ends, at a repeated knot time
    and at equal or opposite quaternions."""
    rng = np.random.default_rng(3)
    for case in range(60):
        n = int(rng.integers(2, 40))
        times = np.sort(rng.uniform(0.0, 3.0, n))
        poses = rng.normal(size=(n, 7))
        poses[:, 3:] /= np.linalg.norm(poses[:, 3:], axis=1, keepdims=True)
        if case % 4 == 0:
            times[1] = times[0]
        if case % 5 == 0:
            poses[1, 3:] = -poses[0, 3:] if case % 10 == 0 else poses[0, 3:]
        traj = {"time": times, "left_hand.pose_command": poses, "right_hand.gamma": rng.uniform(size=n)}
        for t in np.r_[rng.uniform(-1.0, 4.0, 10), times]:
            got = S.blend(None, traj, float(t), t_switch=0.0)
            np.testing.assert_allclose(got["left_hand.pose_command"],
                                       S.sample_pose(times, poses, t)[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(got["right_hand.gamma"], np.interp(t, times, traj["right_hand.gamma"]),
                                       rtol=0, atol=1e-15)


def test_zero_phase_lowpass_keeps_the_ends_and_removes_noise():
    rng = np.random.default_rng(1)
    x = np.linspace(0, 1, 641)[:, None] + rng.normal(0, 0.01, (641, 1))
    y = S.lowpass_zero_phase(x, dt=0.01, cutoff_hz=2.0)
    assert y[0] == x[0] and y[-1] == x[-1]
    truth = np.linspace(0, 1, 641)[:, None]
    assert np.std(y - truth) < 0.5 * np.std(x - truth)
    # No lag: a ramp stays a ramp.
    ramp = np.linspace(0, 1, 200)
    assert np.allclose(S.lowpass_zero_phase(ramp, dt=0.01, cutoff_hz=2.0), ramp, atol=1e-12)
    # No lag: a Gaussian bump keeps its peak sample and stays symmetric about it. A forward-only
    # filter at 2 Hz would move the peak ~6 samples (60 ms) later, a backward-only one earlier.
    t = 0.01 * np.arange(401)
    for centre in (1.5, 2.37):
        bump = np.exp(-(t - centre) ** 2 / (2 * 0.15 ** 2))
        y = S.lowpass_zero_phase(bump, dt=0.01, cutoff_hz=2.0)
        peak = int(np.argmax(bump))
        assert int(np.argmax(y)) == peak
        assert y.max() < 0.9 * bump.max()  # it was filtered, not passed through
        k = np.arange(1, 60)
        assert np.allclose(y[peak + k], y[peak - k], atol=0.02 * y.max())


@pytest.mark.parametrize("c_prev,gamma,tau,expected", [
    (0, 0.85, 5.0, 1), (0, 0.79, 5.0, 0), (0, 0.85, 1.0, 0),   # enable needs γ ≥ 0.8 and τ
    (1, 0.15, 5.0, 0), (1, 0.21, 5.0, 1), (1, 0.15, 1.0, 1),   # disable needs γ ≤ 0.2 and τ
    (0, 0.1, 5.0, 0), (1, 0.9, 5.0, 1), (0, 0.5, 30.0, 0), (1, 0.5, 30.0, 1),
    (0, float("nan"), 5.0, 0), (1, float("nan"), 5.0, 1),
])
def test_hysteresis_truth_table(c_prev, gamma, tau, expected):
    assert S.ContactHysteresis(enable=0.8, disable=0.2, tau_min=2.0)(c_prev, gamma, tau) == expected


def test_hysteresis_tau_threshold_is_a_parameter():
    h = S.ContactHysteresis(tau_min=20.0)
    assert h(0, 0.9, 19.9) == 0 and h(0, 0.9, 20.0) == 1


def _run_stitcher(trajectories, duration):
    """trajectories: list of (time it appears, trajectory dict with an id)."""
    start = {"left_hand": np.r_[0.3, 0.2, 0.9, IDENTITY], "right_hand": np.r_[0.3, -0.2, 0.9, IDENTITY]}
    st = TrajectoryStitcher(initial_poses=start)
    sim = Simulator(st)
    c = sim.get_mutable_context()
    st.GetInputPort("right_hand.tau").FixValue(c, [10.0])
    port = st.GetInputPort("trajectory")
    port.FixValue(c, None)
    samples = []
    pending = sorted(trajectories, key=lambda x: x[0])
    t = 0.0
    while t < duration - 1e-9:
        while pending and pending[0][0] <= t + 1e-9:
            port.FixValue(c, pending.pop(0)[1])
        t = round(t + 0.01, 6)
        sim.AdvanceTo(t)
        samples.append((st.GetOutputPort("left_hand.pose_command").Eval(c).copy(),
                        st.GetOutputPort("right_hand.contact_command").Eval(c)[0],
                        st.GetOutputPort("rejected_trajectories").Eval(c)[0]))
    return samples


def test_no_jump_at_a_trajectory_switch_beyond_the_blend_slope():
    a = dict(knots([0.3, 0.2, 0.9], [0.3, 0.2, 0.9]), id=0)
    b = dict(knots([0.8, 0.2, 0.9], [0.8, 0.2, 0.9], t0=1.0), id=1)  # 0.5 m away
    samples = _run_stitcher([(0.0, a), (1.0, b)], 2.5)
    x = np.array([s[0][0] for s in samples])
    steps = np.abs(np.diff(x))
    assert x[-1] == pytest.approx(0.8, abs=1e-6)
    assert steps.max() <= 0.5 * 0.01 / 0.5 + 1e-6  # the blend's slope: 0.5 m over 0.5 s


def test_the_first_trajectory_enters_through_the_blend_from_the_held_command():
    # The held command is x = 0.3; the first trajectory starts 5 cm away.
    a = dict(knots([0.35, 0.2, 0.9], [0.35, 0.2, 0.9]), id=0)
    samples = _run_stitcher([(0.0, a)], 1.0)
    x = np.r_[0.3, [s[0][0] for s in samples]]
    steps = np.abs(np.diff(x))
    assert steps.max() <= 0.05 * 0.01 / 0.5 + 1e-6, f"a {steps.max():.4f} m step in one tick"
    assert x[-1] == pytest.approx(0.35, abs=1e-6)  # on the trajectory after the blend


def test_a_trajectory_arriving_mid_blend_enters_from_the_blended_command():
    a = dict(knots([0.3, 0.2, 0.9], [0.3, 0.2, 0.9]), id=0)
    b = dict(knots([0.8, 0.2, 0.9], [0.8, 0.2, 0.9], t0=1.0), id=1)
    c = dict(knots([0.3, 0.2, 0.9], [0.3, 0.2, 0.9], t0=1.25), id=2)  # half-way through a → b
    samples = _run_stitcher([(0.0, a), (1.0, b), (1.25, c)], 2.5)
    x = np.array([s[0][0] for s in samples])
    steps = np.abs(np.diff(x))
    assert steps.max() <= 0.5 * 0.01 / 0.5 + 1e-6, f"a {steps.max():.4f} m step in one tick"
    assert x[-1] == pytest.approx(0.3, abs=1e-6)


def _run_hysteresis(tau_of, ticks=500):
    """One trajectory whose γ goes 1 → 0.5 → 0, through the stitcher, with τ chosen per tick by
    tau_of(tick, ticks since the last contact switch). Returns rows (τ, γ, contact), one per
    100 Hz update: the τ fixed before a tick is the one that tick's update read."""
    a = dict(knots([0.3, 0.2, 0.9], [0.3, 0.2, 0.9]), id=0)
    a["right_hand.gamma"] = np.interp(a["time"], [0, 2.0, 2.4, 2.8, 3.2, 6.2], [1, 1, 0.5, 0.5, 0, 0])
    start = {"left_hand": np.r_[0.3, 0.2, 0.9, IDENTITY], "right_hand": np.r_[0.3, -0.2, 0.9, IDENTITY]}
    st = TrajectoryStitcher(initial_poses=start,
                            hysteresis=S.ContactHysteresis(enable=0.8, disable=0.2, tau_min=2.0))
    sim = Simulator(st)
    c = sim.get_mutable_context()
    st.GetInputPort("trajectory").FixValue(c, a)
    rows, last_switch = [], 0
    for k in range(ticks):
        tau = tau_of(k, k - last_switch)
        st.GetInputPort("right_hand.tau").FixValue(c, [tau])
        sim.AdvanceTo(round(0.01 * (k + 1), 6))
        rows.append((tau, st.GetOutputPort("right_hand.gamma").Eval(c)[0],
                     st.GetOutputPort("right_hand.contact_command").Eval(c)[0]))
        if len(rows) > 1 and rows[-1][2] != rows[-2][2]:
            last_switch = k
    return np.array(rows)


def _switch_rows(rows):
    return list(np.flatnonzero(np.diff(rows[:, 2]) != 0) + 1)


@pytest.mark.slow
def test_gamma_switches_the_contact_through_the_hysteresis():
    # τ well above tau_min: the contact follows γ through the thresholds, exactly at them.
    rows = _run_hysteresis(lambda k, since: 10.0)
    tau, gamma, contact = rows.T
    assert gamma[0] == 0 and gamma[100:180].min() > 0.99 and np.abs(gamma[260] - 0.5) < 0.05
    on, off = _switch_rows(rows)
    assert contact[on] == 1 and contact[off] == 0 and contact[0] == 0
    assert gamma[on] >= 0.8 > gamma[on - 1]  # enabled on the first row with γ ≥ 0.8
    assert gamma[off] <= 0.2 < gamma[off - 1]  # disabled on the first row with γ ≤ 0.2
    assert 0.2 < gamma[on:off].min() < 0.6  # γ = 0.5 on the way kept the contact
    assert contact[-1] == 0

    # τ below tau_min throughout: γ crosses both thresholds and the contact never changes.
    rows = _run_hysteresis(lambda k, since: 1.99)
    assert rows[:, 1].max() > 0.99 and rows[:, 1].min() < 0.01
    assert np.all(rows[:, 2] == 0)

    # τ the time since the start or the last switch (below tau_min, then above): each switch
    # waits for the row where τ reaches tau_min exactly, although γ crossed its threshold earlier.
    rows = _run_hysteresis(lambda k, since: since / 100)
    tau, gamma, contact = rows.T
    on, off = _switch_rows(rows)
    assert on == 200 and tau[on] == 2.0 and tau[on - 1] < 2.0 and gamma[on] > 0.9
    assert gamma[50:on].min() >= 0.8  # γ was above the enable threshold well before
    assert gamma[on:off].min() <= 0.2 and np.flatnonzero(gamma[on:] <= 0.2)[0] < off - on - 50
    assert tau[off] == 2.0 and tau[off - 1] < 2.0 and gamma[off] < 0.01
    assert contact[on] == 1 and contact[off] == 0


def test_nan_or_out_of_workspace_trajectory_holds_the_last_good_command():
    good = dict(knots([0.3, 0.2, 0.9], [0.4, 0.2, 0.9]), id=0)
    nan = dict(knots([0.3, 0.2, 0.9], [0.4, 0.2, 0.9], t0=1.0), id=1)
    nan["left_hand.pose_command"][5, 0] = np.nan
    far = dict(knots([0.3, 0.2, 0.9], [5.0, 0.2, 0.9], t0=2.0), id=2)
    samples = _run_stitcher([(0.0, good), (1.0, nan), (2.0, far)], 8.0)
    assert samples[-1][2] == 2
    x = np.array([s[0][0] for s in samples])
    assert np.all(np.isfinite(x)) and x.max() <= 0.4 + 1e-9
    assert x[-1] == pytest.approx(0.4, abs=1e-6)  # the good trajectory ran to its end


def test_mixer_hands_over_exactly_the_operator_effector():
    m = SharedAutonomyMixer(operator_effectors=("left_hand",))
    c = m.CreateDefaultContext()
    vals = {}
    for i in range(m.num_input_ports()):
        p = m.get_input_port(i)
        v = np.full(p.size(), float(i + 1))
        p.FixValue(c, v)
        vals[p.get_name()] = v
    out = {m.get_output_port(i).get_name(): m.get_output_port(i).Eval(c) for i in range(m.num_output_ports())}
    assert np.array_equal(out["left_hand.pose_command"], vals["operator.left_hand.pose_command"])
    assert np.array_equal(out["right_hand.pose_command"], vals["policy.right_hand.pose_command"])
    assert np.array_equal(out["right_hand.contact_command"], vals["policy.right_hand.contact_command"])
    with pytest.raises(ValueError):
        SharedAutonomyMixer(operator_effectors=("left_foot",))
