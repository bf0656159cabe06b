import multiprocessing

import gymnasium as gym
import numpy as np
import pytest

from handsearch.hand import LAYERS
from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

ENV_ID = "handsearch/HierarchicalPose-v0"


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def make_vec(num_envs=3, mode="vector_entry_point", **kwargs):
    import handsearch.envs  # noqa: F401

    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode=mode, frames=12, **kwargs)


def make_single(**kwargs):
    import handsearch.envs  # noqa: F401

    return gym.make(ENV_ID, frames=12, **kwargs)


def test_the_vector_entry_point_is_the_native_vector_env_and_the_default():
    from handsearch.envs import HierarchicalPoseVectorEnv

    envs = make_vec(mode="vector_entry_point")
    assert isinstance(envs, HierarchicalPoseVectorEnv)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    default = gym.make_vec(ENV_ID, num_envs=2, frames=12)
    assert isinstance(default, HierarchicalPoseVectorEnv)


@pytest.mark.parametrize("mode", ["sync", "async", "vector_entry_point"])
def test_every_vectorization_mode_steps_and_its_spaces_contain_the_observations(mode):
    extra = {}
    if mode == "async":
        # GNU OpenMP (Numba's threading layer) does not survive a fork of a process
        # that has run a parallel kernel, as this one may have: fork from a fresh
        # server that has only imported the package
        multiprocessing.set_forkserver_preload(["handsearch.envs"])
        extra = {"vector_kwargs": {"context": "forkserver"}}
    envs = make_vec(num_envs=2, mode=mode, **extra)
    try:
        obs, _ = envs.reset(seed=0)
        assert envs.observation_space.contains(obs)
        for step in range(6):
            obs, rewards, terminated, _, _ = envs.step(obs["proposals"][:, 0])
            assert envs.observation_space.contains(obs)
            assert rewards.shape == (2,) and np.all(np.isfinite(rewards))
            assert terminated.tolist() == [step == 3] * 2  # NEXT_STEP: step 4 resets
    finally:
        envs.close()


@pytest.mark.skipif(not default_model_path("cnn").is_file(), reason="no shipped CNN model")
def test_the_cnn_goes_through_one_batched_propose_per_step():
    from handsearch.envs.hierarchical_pose import ForestProposer

    envs = make_vec(num_envs=2, regressor="cnn")
    assert not isinstance(envs._proposer, ForestProposer)
    calls, propose = [], envs.regressor.propose

    def counted(batch, context):
        calls.append(len(batch))
        return propose(batch, context)

    envs.regressor.propose = counted
    obs, _ = envs.reset(seed=0)
    for _ in range(4):
        assert envs.observation_space.contains(obs)
        obs, rewards, *_ = envs.step(obs["proposals"][:, 0])
        assert np.all(np.isfinite(rewards))
    assert calls[-3:] == [2, 2, 2]  # layers 1-3: one call for both copies; layer 0 is kept


def rollout(seed, steps=9, num_envs=3):
    envs = make_vec(num_envs=num_envs, reward="both")
    obs, info = envs.reset(seed=seed)
    out = [obs["proposals"].copy(), info["frame"].copy()]
    rng = np.random.default_rng(1)
    for _ in range(steps):
        obs, rewards, *_ = envs.step(rng.uniform(-1, 1, (num_envs, 18)).astype(np.float32))
        out += [obs["proposals"].copy(), obs["depth"].copy(), rewards.copy()]
    return out


def test_seeded_vector_episodes_are_identical():
    a, b, c = rollout(5), rollout(5), rollout(6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_each_copy_sees_what_a_single_env_on_its_frame_sees():
    envs = make_vec(num_envs=3, reward="both")
    obs, info = envs.reset(seed=4)
    singles = [make_single(reward="both") for _ in range(3)]
    single_obs = [env.reset(seed=0, options={"frame": int(f)})[0] for env, f in
                  zip(singles, info["frame"])]  # fmt: skip
    rng = np.random.default_rng(2)
    for _ in range(4):
        actions = rng.uniform(-1.2, 1.2, (3, 18))
        obs, rewards, terminated, _, vinfo = envs.step(actions)
        for i, env in enumerate(singles):
            s_obs, s_reward, s_term, _, s_info = env.step(actions[i])
            for key in ("depth", "pose", "fixed", "layer"):  # proposals: other random numbers
                np.testing.assert_array_equal(obs[key][i], s_obs[key])
            assert rewards[i] == s_reward and terminated[i] == s_term
            assert vinfo["silver"][i] == s_info["silver"]
            errors = vinfo["joint_error_mm"][i]
            np.testing.assert_allclose(errors[~np.isnan(errors)], s_info["joint_error_mm"],
                                       rtol=1e-12)  # fmt: skip
            if s_term:
                assert vinfo["_golden"][i] and vinfo["golden"][i] == s_info["golden"]
    assert single_obs[0]["depth"].shape == (64, 64)


def test_autoreset_next_step_starts_new_episodes_and_ignores_their_action():
    envs = make_vec(num_envs=2)
    obs, _ = envs.reset(seed=3)
    for _ in range(4):
        obs, rewards, terminated, truncated, info = envs.step(obs["proposals"][:, 0])
    assert terminated.all() and not truncated.any()  # one end: the pose is complete
    assert info["_golden"].all() and np.all(info["golden"] > 0)
    twin = make_vec(num_envs=2)
    t_obs, _ = twin.reset(seed=3)
    for _ in range(4):
        t_obs, *_ = twin.step(t_obs["proposals"][:, 0])
    obs, rewards, terminated, truncated, info = envs.step(np.zeros((2, 18)))
    t_obs, *_ = twin.step(np.ones((2, 18)))  # a different action on the reset step
    assert rewards.tolist() == [0.0, 0.0] and not terminated.any() and not truncated.any()
    assert obs["layer"].tolist() == [0, 0] and not obs["fixed"].any() and not obs["pose"].any()
    assert info["_frame"].all() and not info["_silver"].any()
    for key in obs:
        np.testing.assert_array_equal(obs[key], t_obs[key])
    obs, rewards, terminated, _, info = envs.step(obs["proposals"][:, 0])
    assert info["_silver"].all() and np.all(rewards < 0) and obs["layer"].tolist() == [1, 1]


def test_episodes_end_once_terminated_after_four_layers_single_and_vector():
    """No registered TimeLimit: the fourth step is terminated and not also truncated."""
    assert gym.spec(ENV_ID).max_episode_steps is None
    env = make_single()
    assert not isinstance(env, gym.wrappers.TimeLimit)
    obs, _ = env.reset(seed=0)
    ends = []
    for _ in range(4):
        obs, _, terminated, truncated, _ = env.step(obs["proposals"][0])
        ends.append((terminated, truncated))
    assert ends == [(False, False)] * 3 + [(True, False)]
    envs = make_vec(num_envs=2)
    assert envs.max_episode_steps is None
    obs, _ = envs.reset(seed=0)
    for step in range(4):
        obs, _, terminated, truncated, _ = envs.step(obs["proposals"][:, 0])
        assert terminated.tolist() == [step == 3] * 2 and not truncated.any()


def test_truncation_and_reset_mask():
    envs = make_vec(num_envs=3, max_episode_steps=2)
    obs, _ = envs.reset(seed=0)
    obs, _, terminated, truncated, _ = envs.step(obs["proposals"][:, 0])
    assert not truncated.any()
    obs, _, terminated, truncated, _ = envs.step(obs["proposals"][:, 0])
    assert truncated.all() and not terminated.any() and obs["layer"].tolist() == [2, 2, 2]
    obs, *_ = envs.step(obs["proposals"][:, 0])
    assert obs["layer"].tolist() == [0, 0, 0]
    obs, *_ = envs.step(obs["proposals"][:, 0])
    obs, info = envs.reset(options={"reset_mask": np.array([True, False, False])})
    assert obs["layer"].tolist() == [0, 1, 1] and info["_frame"].tolist() == [True, False, False]
    assert not obs["fixed"][0].any() and obs["fixed"][1].sum() == 6


def test_render_gives_one_image_per_copy():
    envs = make_vec(num_envs=2, render_mode="rgb_array")
    envs.reset(seed=0)
    images = envs.render()
    assert len(images) == 2 and all(image.ndim == 3 and image.shape[2] == 3 for image in images)
    assert make_vec(num_envs=2).render() is None


def test_random_rollouts_never_give_nan():
    envs = make_vec(num_envs=8, reward="both")
    envs.action_space.seed(0)
    obs, _ = envs.reset(seed=1)
    for step in range(375):  # 3000 steps of the copies
        obs, rewards, _, _, info = envs.step(envs.action_space.sample())
        assert np.all(np.isfinite(rewards))
        assert np.all(np.isfinite(info["silver"])) and np.all(np.isfinite(info["golden"]))
        if step % 25 == 0:
            assert envs.observation_space.contains(obs)
    assert all(np.all(np.isfinite(v)) for v in obs.values())


def test_bad_options_and_actions_give_clear_errors():
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        make_vec(num_envs=0)
    with pytest.raises(ValueError, match="known rewards: silver, golden, both"):
        make_vec(reward="bronze")
    with pytest.raises(ValueError, match="samples"):
        make_vec(samples=-1)
    with pytest.raises(ValueError, match="max_episode_steps"):
        make_vec(max_episode_steps=0)
    envs = make_vec(num_envs=2)
    with pytest.raises(RuntimeError, match="before reset"):
        envs.step(np.zeros((2, 18)))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 18\)"):
        envs.step(np.zeros((2, 15)))
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 18\)"):
        envs.step(np.zeros(18))
    with pytest.raises(ValueError, match="NaN"):
        envs.step(np.full((2, 18), np.nan))
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match="at least one"):
        envs.reset(options={"reset_mask": np.zeros(2, dtype=bool)})
    single = make_single()
    with pytest.raises(ValueError, match=r"options\['frame'\] must be an integer in 0..11"):
        single.reset(options={"frame": 12})


def support(points):
    return {tuple(p) for p in np.clip(points, -1, 1).astype(np.float32)}


def test_the_fast_forest_path_draws_from_the_regressors_proposal():
    """The env's forest kernel reaches the leaves that HierForest.propose reaches."""
    from handsearch.envs.hierarchical_pose import ForestProposer
    from handsearch.regressors.base import Context

    env = make_single(samples=3000).unwrapped
    assert isinstance(env._proposer, ForestProposer)
    rng = np.random.default_rng(0)
    for frame in (5,):
        env.reset(seed=0, options={"frame": frame})
        truth = env._batch.joints[0].astype(np.float64)
        pose = truth + rng.normal(0, 0.02, truth.shape)
        for layer, ids in enumerate(LAYERS):
            drawn = env._proposer.sample(np.array([frame]), layer, pose[None], rng)[0]
            proposal = env.regressor.propose(env._batch, Context(layer, pose[None, None]))
            parts = proposal.parts if layer else [proposal]
            width = 3 * len(ids) // len(parts)
            for k, part in enumerate(parts):
                points, weights = part.samples[0, 0], part.weights[0, 0]
                mine = drawn[:, k * width : (k + 1) * width]
                reached, drawn_support = support(points[weights > 0]), support(mine)
                assert drawn_support <= reached  # never a point the regressor cannot give
                # A probe that lands on a pixel edge may round the other way in the kernel
                # (float64 einsum against a Numba loop) and send one tree down another
                # branch; that may cost a leaf's worth of weight, never more.
                keys = [tuple(p) for p in np.clip(points, -1, 1).astype(np.float32)]
                missed = np.array([key not in drawn_support for key in keys])
                assert weights[missed].sum() <= 0.02
                np.testing.assert_allclose(mine.mean(0), np.clip(points, -1, 1).T @ weights,
                                           atol=0.03)  # fmt: skip
            assert not drawn[:, 3 * len(ids) :].any()  # padding


def reference_samples(forests, refs, rots, images, index, uniforms, local):
    """What sample_parts_serial must draw, from Forest.apply (the parallel kernel) and numpy."""
    n, _, m = uniforms.shape
    dim = forests[0].targets.shape[1]
    out = np.zeros((n, m, 18), dtype=np.float32)
    for k, forest in enumerate(forests):
        leaves = forest.apply(images, index, refs[:, k, :2], rots)  # (n, T)
        trees = leaves.shape[1]
        x = uniforms[:, k] * trees
        t = np.minimum(x.astype(np.int64), trees - 1)
        leaf = np.take_along_axis(leaves, t, axis=1)
        count = forest.leaf_count[leaf]
        pick = np.minimum(((x - t) * count).astype(np.int64), count - 1)
        rows = forest.sample_ids[forest.leaf_start[leaf] + pick]
        target = forest.targets[rows].astype(np.float64)  # (n, m, dim)
        if local:  # u, v rotated about the reference, d offset
            p, r = refs[:, k, None], rots[:, None]
            lu, lv, ld = target[..., 0], target[..., 1], target[..., 2]
            target = np.stack([p[..., 0] + r[..., 0, 0] * lu + r[..., 0, 1] * lv,
                               p[..., 1] + r[..., 1, 0] * lu + r[..., 1, 1] * lv,
                               p[..., 2] + ld], axis=-1)  # fmt: skip
        out[:, :, k * dim : (k + 1) * dim] = np.clip(target, -1.0, 1.0)
    return out


@pytest.mark.parametrize("layer", [0, 1, 2, 3])
def test_the_forests_serial_kernel_draws_exactly_what_its_parallel_kernel_reaches(layer):
    """sample_parts_serial (forest.py, used by the env) against Forest.apply, sample for sample."""
    from handsearch.envs.hierarchical_pose import ForestProposer
    from handsearch.hand.skeleton import FINGERS
    from handsearch.regressors.inputs import in_plane_angle, rotation_2d

    env = make_single(samples=64).unwrapped
    proposer = env._proposer
    assert isinstance(proposer, ForestProposer)
    rng = np.random.default_rng(layer)
    index = np.array([0, 5, 5, 11])  # a frame twice: copies on one frame
    proposer.cache.build(index)
    pose = np.stack([proposer.cache[i].batch.joints[0] for i in index]).astype(np.float64)
    pose += rng.normal(0, 0.05, pose.shape)  # parents off the truth, as a policy's would be
    drawn = proposer.sample(index, layer, pose, np.random.default_rng(7))
    forests = env.regressor.forests_
    if layer == 0:
        parts, local = [forests["palm"]], False
        refs, rots = np.zeros((4, 1, 3)), np.broadcast_to(np.eye(2), (4, 2, 2))
    else:
        parts, local = [forests[f"L{layer}F{f}"] for f in range(5)], True
        refs = pose[:, [chain[layer - 1] for chain in FINGERS]]
        rots = rotation_2d(in_plane_angle(pose))
    uniforms = np.random.default_rng(7).random((4, len(parts), 64))
    expected = reference_samples(parts, refs, rots, proposer.cache.images, index, uniforms, local)
    np.testing.assert_array_equal(drawn, expected)
