"""HierarchicalPose-v0's reward terms (error, weighted), action forms (residual) and splits."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from handsearch.hand import LAYERS
from handsearch.regressors.zoo import default_model_path
from handsearch.rl.actions import RESIDUAL_SIGMAS, SPREAD_FLOOR, proposal_spread, reward_weights

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def make(**kwargs):
    import handsearch.envs  # noqa: F401

    kwargs.setdefault("frames", 12)
    return gym.make("handsearch/HierarchicalPose-v0", **kwargs)


def make_vec(n=3, **kwargs):
    import handsearch.envs  # noqa: F401

    kwargs.setdefault("frames", 12)
    return gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=n, **kwargs)


def pad(x):
    return np.pad(np.ravel(x), (0, 18 - np.size(x)))


@pytest.mark.parametrize(
    ("reward", "action"),
    [("error", "residual"), ("both", "residual"), ({"error": 1.0, "silver": 0.1}, "absolute")],
)
def test_every_reward_and_action_option_passes_the_checker(reward, action):
    env = make(reward=reward, action=action, frames=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_spread_in_the_observation_is_that_of_the_proposals():
    env = make()
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(obs["proposals"][0])  # layer 1: five joints, three padded numbers
    mean, std = proposal_spread(obs["proposals"])
    np.testing.assert_array_equal(obs["proposal_mean"], mean)
    np.testing.assert_array_equal(obs["proposal_std"], std)
    assert np.allclose(mean, obs["proposals"].mean(axis=0), atol=1e-6)
    assert np.allclose(std[:15], obs["proposals"][:, :15].std(axis=0), atol=1e-6)
    assert std[:15].min() > SPREAD_FLOOR and np.all(std[15:] == np.float32(SPREAD_FLOOR))


def test_a_zero_residual_takes_the_proposal_mean_and_earns_no_error_reward():
    env = make(reward="error", action="residual")
    obs, _ = env.reset(seed=3)
    for ids in LAYERS:
        expected = obs["proposal_mean"][: 3 * len(ids)].reshape(-1, 3)
        obs, reward, *_ = env.step(np.zeros(18, dtype=np.float32))
        np.testing.assert_allclose(obs["pose"][list(ids)], expected, atol=1e-6)
        assert reward == pytest.approx(0.0, abs=1e-9)


def test_a_residual_of_one_is_three_standard_deviations():
    env = make(action="residual")
    obs, _ = env.reset(seed=4)
    a = np.zeros(18, dtype=np.float32)
    a[0] = 1.0
    after, *_ = env.step(a)
    u = obs["proposal_mean"][0] + RESIDUAL_SIGMAS * obs["proposal_std"][0]
    assert after["pose"][LAYERS[0][0], 0] == pytest.approx(min(u, 1.0), abs=1e-6)


def test_the_error_reward_pays_the_improvement_over_the_proposal_mean():
    env = make(reward="error", reward_scale=1.0)
    obs, _ = env.reset(seed=5)
    truth = env.unwrapped._batch.joints[0]  # crop coordinates
    total = 0.0
    for ids in LAYERS:
        mean_pose = obs["proposal_mean"][: 3 * len(ids)].reshape(-1, 3)
        ref = env.unwrapped._cache.to_xyz(env.unwrapped._index, mean_pose.astype(np.float64))
        ref_error = np.linalg.norm(ref - env.unwrapped._record.truth[list(ids)], axis=1).mean()
        obs, reward, *_ = env.step(pad(truth[list(ids)]))
        error = env.unwrapped._errors[list(ids)].mean()  # 0 unless a joint left the crop box
        assert reward == pytest.approx(ref_error - error, rel=1e-6, abs=1e-5)
        assert reward > 0
        total += reward
    assert total > 1.0  # the proposals' means are millimetres off, the truth is not


def test_weighted_rewards_are_the_weighted_sum_of_their_terms():
    def returns(reward):
        env = make(reward=reward, action="residual")
        env.reset(seed=6)
        rng = np.random.default_rng(0)
        out = []
        for _ in LAYERS:
            _, r, *_ = env.step(rng.uniform(-1, 1, 18).astype(np.float32))
            out.append(r)
        return np.array(out)

    silver, golden, error = returns("silver"), returns("golden"), returns("error")
    mixed = returns({"silver": 0.5, "golden": -2.0, "error": 3.0})
    np.testing.assert_allclose(mixed, 0.5 * silver - 2.0 * golden + 3.0 * error, atol=1e-9)
    np.testing.assert_allclose(returns("both"), silver + golden, atol=1e-9)
    assert reward_weights("both") == {"silver": 1.0, "golden": 1.0, "error": 0.0}


def test_the_vector_env_pays_the_error_reward_as_the_single_one():
    envs = make_vec(4, reward="error", action="residual", reward_scale=1.0)
    obs, info = envs.reset(seed=0, options={"frame": np.array([0, 1, 2, 3])})
    assert info["frame"].tolist() == [0, 1, 2, 3]
    _, r, *_ = envs.step(np.zeros((4, 18), dtype=np.float32))  # residual 0: the mean, no gain
    np.testing.assert_allclose(r, 0.0, atol=1e-9)
    single = make(reward="error", action="absolute", reward_scale=1.0).unwrapped
    absolute = make_vec(4, reward="error", reward_scale=1.0)
    obs, _ = absolute.reset(seed=1, options={"frame": np.array([0, 1, 2, 3])})
    truth = np.stack([absolute._cache[i].batch.joints[0] for i in range(4)])
    ids = list(LAYERS[0])
    _, r, *_ = absolute.step(np.stack([pad(t[ids]) for t in truth]).astype(np.float32))
    for copy in range(4):  # the same answer to the same proposals earns the same in both
        single.reset(options={"frame": copy})
        single._proposals = obs["proposals"][copy].copy()
        single._spread = proposal_spread(single._proposals)
        _, expected, *_ = single.step(pad(truth[copy][ids]))
        assert r[copy] == pytest.approx(expected, rel=1e-9) and expected > 0


def test_splits_give_disjoint_built_in_frames_and_exclude_data():
    train, test = make(split="train", frames=3).unwrapped, make(split="test", frames=3).unwrapped
    assert train.data == "synthetic:third:train" and test.data == "synthetic:third:test"
    default = make(frames=3).unwrapped
    assert default.data == test.data
    for a in train.frames:
        for b in test.frames:
            assert not np.allclose(a.joints, b.joints)
    with pytest.raises(ValueError, match="data or split"):
        make(split="train", data="synthetic:third:test")


def test_the_error_reward_refuses_frames_without_labels():
    from handsearch.envs.hierarchical_pose import FrameCache

    env = make(frames=2).unwrapped
    frame = env.frames[0]
    unlabelled = type(frame)(depth=frame.depth, camera=frame.camera)
    cache = FrameCache([unlabelled], 1, None, labels_for="reward 'error'")
    with pytest.raises(ValueError, match=r"reward 'error'.*frame 0 has no joints"):
        cache[0]


@pytest.mark.parametrize("vector", [False, True], ids=["single", "vector"])
def test_pose_refine_error_reward_sums_to_the_decrease_of_the_joint_error(vector):
    import handsearch.envs  # noqa: F401

    kwargs = {"frames": 4, "reward": "error", "reward_scale": 1.0, "max_steps": 3}
    if vector:
        env = gym.make_vec("handsearch/PoseRefine-v0", num_envs=2, **kwargs)
        _, info = env.reset(seed=0)
        first = info["joint_error_mm"].mean(axis=1)
        total = np.zeros(2)
        rng = np.random.default_rng(0)
        for _ in range(3):
            _, r, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
            total += r
        np.testing.assert_allclose(total, first - info["joint_error_mm"].mean(axis=1), atol=1e-9)
        return
    env = gym.make("handsearch/PoseRefine-v0", **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    _, info = env.reset(seed=0)
    first, total = info["joint_error_mm"].mean(), 0.0
    for _ in range(3):
        _, r, _, truncated, info = env.step(env.action_space.sample())
        total += r
    assert truncated and total == pytest.approx(first - info["joint_error_mm"].mean(), abs=1e-9)
    both = gym.make("handsearch/PoseRefine-v0", **{**kwargs, "reward": {"golden": 2.0}})
    both.reset(seed=0)
    golden = gym.make("handsearch/PoseRefine-v0", **{**kwargs, "reward": "golden"})
    golden.reset(seed=0)
    a = golden.action_space.sample()
    assert both.step(a)[1] == pytest.approx(2.0 * golden.step(a)[1], abs=1e-9)
    with pytest.raises(ValueError, match="unknown reward 'silver'"):
        gym.make("handsearch/PoseRefine-v0", frames=2, reward="silver")


def test_a_search_action_answers_with_its_least_silver_candidate():
    env = make(action="search", search_samples=1, reward="error")
    assert env.action_space.shape == (36,)
    obs, _ = env.reset(seed=7)
    expected = obs["proposal_mean"][:18].reshape(6, 3)
    obs, reward, *_ = env.step(np.zeros(36, dtype=np.float32))  # one candidate: the centre
    np.testing.assert_allclose(obs["pose"][list(LAYERS[0])], expected, atol=1e-6)
    assert reward == pytest.approx(0.0, abs=1e-9)
    one = make(action="search", search_samples=1).unwrapped
    many = make(action="search", search_samples=64).unwrapped
    for env in (one, many):
        env.reset(seed=8)
    wide = np.zeros(36, dtype=np.float32)
    wide[18:] = 1.0  # the widest spread
    _, _, _, _, a = one.step(wide)
    _, _, _, _, b = many.step(wide)
    assert b["silver"] <= a["silver"] + 1e-9  # the centre is among the 64 candidates


def test_search_actions_pass_the_checker_and_run_vectorised():
    env = make(action="search", frames=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    envs = make_vec(3, action="search", search_samples=8)
    envs.reset(seed=0)
    for _ in range(4):
        _, r, *_ = envs.step(np.zeros((3, 36), dtype=np.float32))
        assert np.all(np.isfinite(r))
    with pytest.raises(ValueError, match="search_samples"):
        make(action="search", search_samples=0)
