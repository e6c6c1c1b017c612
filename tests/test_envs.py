"""The tasks as Gymnasium environments (envs/): Gymnasium's own checker, a seeded reset
that repeats, and a scripted reach through the environment's interface that succeeds."""
import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
import envs  # noqa: E402  (registers the environments)
from envs.talos import ENV_IDS  # noqa: E402
from policies import features  # noqa: E402
from systems.demonstrator_reach import BALL_RADIUS, PRESS_DEPTH, RIGHT_IN_LEFT_TOP, TAG_IN_LEFT_TOP  # noqa: E402
from systems.velocity_integrator import vector_to_pose  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_gymnasiums_checker_passes(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, control_period=0.05, max_episode_seconds=2.0)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.slow
def test_a_seeded_reset_repeats_its_first_observation_and_another_seed_differs():
    env = gym.make("TalosReach-v0")
    try:
        a, _ = env.reset(seed=10003)
        b, _ = env.reset(seed=10003)
        c, _ = env.reset(seed=10004)
    finally:
        env.close()
    assert np.array_equal(a["state"], b["state"]) and not np.array_equal(a["state"], c["state"])


def _platform_top(state, tag_id=0, right=True):
    """Where the ball goes on a platform, from the tag the camera sees (as the demonstrator)."""
    X_WT = vector_to_pose(features.decode_state(state, tag_ids=[tag_id])[features.tag_pose_column(tag_id)])
    R = X_WT.rotation().matrix()
    top = X_WT.translation() - R @ TAG_IN_LEFT_TOP + (R @ RIGHT_IN_LEFT_TOP if right else 0.0)
    return top + np.array([0.0, 0.0, BALL_RADIUS - PRESS_DEPTH])


@pytest.mark.slow
def test_a_scripted_reach_through_the_environment_succeeds():
    env = gym.make("TalosReach-v0")
    obs, _ = env.reset(seed=10001)
    action = env.unwrapped.start_action()
    try:
        for _ in range(10):                      # the camera settles on the tag
            obs, *_ = env.step(action)
        goal = _platform_top(obs["state"])
        reward, done, info = 0.0, False, {}
        for k in range(300):
            hand = action[7:10]
            waypoint = goal + ([0, 0, 0.10] if np.linalg.norm(hand[:2] - goal[:2]) > 0.01 else 0.0)
            step = waypoint - hand
            action[7:10] = hand + step * min(1.0, 0.012 / max(np.linalg.norm(step), 1e-9))   # 12 cm/s
            action[14] = float(np.linalg.norm(action[7:10] - goal) < 0.005)
            obs, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                done = True
                break
    finally:
        env.close()
    assert done and reward == 1.0 and info["success"] and info["contact_enabled"], info
    assert info["placement_error_m"] < 0.03 and info["platform"] == 1
