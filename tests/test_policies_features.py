"""Policy encoding (policies/features.py): rotations, state s_k, action a_k and their inverses."""
import numpy as np
import pytest

from common.errors import UserError
from policies import features


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _signals(rng, tag_ids, T=None):
    shape = () if T is None else (T,)
    def pose():
        p = np.concatenate([rng.normal(size=shape + (3,)),
                            _random_quats(rng, int(np.prod(shape or (1,)))).reshape(shape + (4,))],
                           -1)
        return p
    sig = {features.pose_column("left_hand"): pose(), features.pose_column("right_hand"): pose(),
           features.contact_column("right_hand"): rng.integers(0, 2, shape).astype(float),
           features.tau_column("right_hand"): rng.uniform(0, 30, shape)}
    for t in tag_ids:
        sig[features.tag_pose_column(t)] = pose()
        sig[features.tag_tau_column(t)] = rng.uniform(0, 30, shape)
    return sig


def test_rotation_round_trips_including_identity_and_half_turn():
    rng = np.random.default_rng(0)
    q = _random_quats(rng, 500)
    R = features.quat_to_matrix(q)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(features.matrix_to_quat(R), np.where(q[:, :1] < 0, -q, q), atol=1e-12)
    assert np.allclose(features.matrix_from_rot6d(features.rot6d_from_matrix(R)), R, atol=1e-12)
    # axis-angle over the whole range [0, π], with the delicate ends
    axis = rng.normal(size=(500, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.concatenate([rng.uniform(0, np.pi - 1e-6, 496), [0.0, 1e-12, 1e-6, np.pi - 1e-7]])
    rv = axis * ang[:, None]
    assert np.allclose(features.rotvec_from_matrix(features.matrix_from_rotvec(rv)), rv, atol=1e-7)
    assert np.array_equal(features.rotvec_from_matrix(np.eye(3)), np.zeros(3))


def test_state_layout_size_clamping_and_round_trip():
    rng = np.random.default_rng(1)
    for tags in ([], [0], [3, 7, 11]):
        sig = _signals(rng, tags)
        s = features.encode_state(sig, tag_ids=tags)
        assert s.shape == (20 + 10 * len(tags),) == (features.state_dim(len(tags)),)
        assert len(features.state_names(tags)) == len(s)
        back = features.decode_state(s, tag_ids=tags)
        for k, v in sig.items():
            if k.endswith("tau"):
                assert back[k] == pytest.approx(min(v, 20.0))     # τ clamped to 20 s
            elif k.endswith("contact_command"):
                assert back[k] == v
            else:   # same pose up to the quaternion sign
                q = np.where(v[3] < 0, -v[3:], v[3:])
                assert np.allclose(back[k][:3], v[:3]) and np.allclose(back[k][3:], q)
    # batched frames give the per-frame encodings
    sig = _signals(rng, [5], T=4)
    S = features.encode_state(sig, tag_ids=[5])
    assert S.shape == (4, 30)
    assert np.allclose(S[2], features.encode_state({k: v[2] for k, v in sig.items()}, tag_ids=[5]))


def test_state_order_is_the_documented_one():
    sig = {features.pose_column("left_hand"): [1, 2, 3, 1, 0, 0, 0],
           features.pose_column("right_hand"): [4, 5, 6, 0, 0, 0, 1],        # 180° about z
           features.contact_column("right_hand"): [1.0], features.tau_column("right_hand"): [25.0],
           features.tag_pose_column(2): [7, 8, 9, 1, 0, 0, 0], features.tag_tau_column(2): [-1.0]}
    s = features.encode_state(sig, tag_ids=[2])
    expected = [1, 2, 3, 1, 0, 0, 0, 1, 0,            # left: position, R[:,0], R[:,1]
                4, 5, 6, -1, 0, 0, 0, -1, 0,          # right
                1, 20,                                # contact, τ_eff clamped
                7, 8, 9, 1, 0, 0, 0, 1, 0, 0]         # tag, τ_tag clamped at 0
    assert np.allclose(s, expected, atol=1e-12)


def test_missing_or_malformed_signal_is_a_user_error():
    sig = _signals(np.random.default_rng(2), [0])
    with pytest.raises(UserError, match="tag_1.pose"):
        features.encode_state(sig, tag_ids=[0, 1])
    sig[features.pose_column("left_hand")] = np.zeros(6)
    with pytest.raises(UserError, match="left_hand.pose_command"):
        features.encode_state(sig, tag_ids=[0])


def _episode_with_motion(T=200):
    t = np.arange(T) / features.FPS
    left = np.tile([0.3, 0.2, 1.0, 1, 0, 0, 0], (T, 1)).astype(float)
    right = np.zeros((T, 7))
    right[:, 0] = 0.1 * t                          # 0.1 m/s along x
    yaw = 0.5 * t                                  # 0.5 rad/s about z
    right[:, 3], right[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)
    contact = (t >= 1.0).astype(float)
    return {features.pose_column("left_hand"): left, features.pose_column("right_hand"): right,
            features.contact_column("right_hand"): contact, features.tau_column("right_hand"): t}


def test_action_chunks_relative_padded_and_decodable():
    ep = _episode_with_motion()
    A = features.encode_actions(ep)
    assert A.shape == (200, features.HORIZON, features.ACTION_DIM) == (200, 32, 13)
    assert np.allclose(A[:, 0, :12], 0)                     # trajectories start at zero
    # frame 10, step 3 is frame 70: 0.6 s later → dx = 0.06 m, yaw 0.3 rad, contact 0
    assert np.allclose(A[10, 3, 6:9], [0.06, 0, 0], atol=1e-12)
    assert np.allclose(A[10, 3, 9:12], [0, 0, 0.3], atol=1e-12)
    assert A[10, 3, 12] == 0 and A[10, 5, 12] == 1          # frame 110 is after the switch
    assert np.allclose(A[10, :, :6], 0)                     # the left hand holds still
    # beyond the end the last frame repeats: frame 150 + 20 j > 199 for j ≥ 3
    assert np.allclose(A[150, 3:], A[150, 3])
    # decoding gives back the absolute future commands, from the state or from the poses
    k = 40
    state = features.encode_state({c: v[k] for c, v in ep.items()}, tag_ids=[])
    for current in (state, {c: v[k] for c, v in ep.items()}):
        dec = features.decode_action(A[k], current)
        fut = features.chunk_indices(200)[k]
        for eff in features.EFFECTORS:
            want = ep[features.pose_column(eff)][fut]
            want = np.where(want[:, 3:4] < 0, -want, want)
            assert np.allclose(dec[features.pose_column(eff)], want, atol=1e-9)
        assert np.array_equal(dec["right_hand.gamma"], ep[features.contact_column("right_hand")][fut])
        assert np.allclose(dec["time"], 0.2 * np.arange(32))


def test_decode_action_rejects_wrong_shapes():
    with pytest.raises(UserError, match="action"):
        features.decode_action(np.zeros((32, 12)), np.zeros(30))
    with pytest.raises(UserError, match="state of dimension 31"):
        features.decode_action(np.zeros((32, 13)), np.zeros(31))
