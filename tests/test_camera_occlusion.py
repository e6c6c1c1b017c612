"""The tag camera in closed loop: a hand in front of the tag hides it (τ grows, the pose is
held), and the tag is found again as soon as the hand has left."""
import numpy as np
import pytest

from apps.bench_camera import occlusion_run


@pytest.mark.slow
def test_a_palm_over_the_tag_hides_it_and_the_pose_is_held_until_it_reappears():
    logs = occlusion_run()
    t_seen, tau_seen, pose_seen = logs["seen"][-1]
    assert tau_seen < 0.1, "the tag is tracked before the hand comes"
    hidden = logs["hidden"]
    taus = np.array([tau for _, tau, _ in hidden])
    assert taus.max() > 1.0, "τ grows past 1 s while the palm hides the tag"
    late = [(t, tau, pose) for t, tau, pose in hidden if tau > 0.2]
    assert late, "the tag was hidden"
    t_hidden = late[0][0] - late[0][1]  # the last detection before the occlusion
    for t, tau, pose in late:
        assert abs(tau - (t - t_hidden)) < 1e-6, "τ is the time since the last detection"
        assert np.array_equal(pose, late[0][2]), "the last pose is held while unseen"
    # the tag reappears once the arm is back: τ resets, and stays small
    back = logs["back"]
    first = next(k for k, (_, tau, _) in enumerate(back) if tau < 0.1)
    assert all(tau < 0.1 for _, tau, _ in back[first:])
    assert np.linalg.norm(back[-1][2][:3] - pose_seen[:3]) < 0.005, "the same tag pose again"
