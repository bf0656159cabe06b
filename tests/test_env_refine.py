import copy
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.spatial.transform import Rotation

from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

ENV_ID = "handsearch/PoseRefine-v0"


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def make(**kwargs):
    import handsearch.envs  # noqa: F401

    return gym.make(ENV_ID, frames=12, **kwargs)


def make_vec(num_envs=4, mode="vector_entry_point", **kwargs):
    import handsearch.envs  # noqa: F401

    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode=mode, frames=12, **kwargs)


@pytest.mark.parametrize("action_space", ["params", "joints", "search", "parts"])
def test_passes_gymnasiums_checker_without_warnings(action_space):
    env = make(action_space=action_space, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.reset(seed=0)
    assert env.render().shape[2] == 3


@pytest.mark.parametrize(("action_space", "steps"),
                         [("params", 1000), ("joints", 500), ("search", 200),
                          ("parts", 200)])  # fmt: skip
def test_random_rollouts_stay_in_the_spaces_and_finite(action_space, steps):
    env = make(action_space=action_space)
    env.action_space.seed(0)
    obs, info = env.reset(seed=3)
    length = 0
    for _ in range(steps):
        assert env.observation_space.contains(obs)
        assert obs["step"] == length
        # actions beyond the box are clipped, not refused
        action = env.action_space.sample()
        if action_space != "parts":
            action = action * 1.5
        obs, reward, terminated, truncated, info = env.step(action)
        length += 1
        assert np.isfinite(reward) and np.isfinite(info["golden"]) and info["golden"] >= 0
        assert np.all(np.isfinite(info["joint_error_mm"])) and info["joint_error_mm"].shape == (21,)
        assert not terminated
        if truncated:
            assert length == 10
            obs, info = env.reset()
            length = 0
    assert set(obs) == {"depth", "rendered", "joints", "step"} | (
        {"params"} if action_space != "joints" else set()
    )


def test_rewards_sum_to_the_decrease_of_the_golden_energy():
    env = make(max_steps=5, max_episode_steps=5, reward_scale=0.5)
    obs, info = env.reset(seed=1)
    start, total = info["golden"], 0.0
    for _ in range(5):
        obs, reward, _, truncated, info = env.step(env.action_space.sample())
        total += reward
    assert truncated and obs["step"] == 5
    assert total == pytest.approx(0.5 * (start - info["golden"]))


def test_seeded_episodes_are_identical():
    def rollout(seed):
        env = make()
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [obs["rendered"], obs["params"], np.array([info["frame"]])]
        for _ in range(10):
            obs, reward, *_ = env.step(rng.uniform(-1, 1, 26))
            out += [obs["rendered"], obs["params"], np.array([reward])]
        return out

    a, b, c = rollout(5), rollout(5), rollout(6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def toward(env, target):
    """The action that moves the parameters of ``env`` (unwrapped) towards ``target``."""
    current = env._params
    delta = target - current
    turn = Rotation.from_rotvec(target[:3]) * Rotation.from_rotvec(current[:3]).inv()
    delta[:3] = turn.as_rotvec()
    return np.clip(delta / env.steps, -1, 1)


def test_steps_towards_the_truth_are_rewarded_more_often_than_random_ones():
    from handsearch.data.datasets.bighand import BIGHAND_JOINTS
    from handsearch.hand import HandShape
    from handsearch.hand.fitting import fit_labels

    env = make().unwrapped
    rng = np.random.default_rng(0)
    good = bad = 0
    for frame in range(6):
        env.reset(seed=0, options={"frame": frame})
        truth = fit_labels(env._setup.truth[None], BIGHAND_JOINTS, skeleton=HandShape.default(),
                           warm_start=False).params[0]  # fmt: skip
        for _ in range(5):
            good += env.step(toward(env, truth))[1] > 0
        env.reset(seed=0, options={"frame": frame})
        for _ in range(5):
            bad += env.step(rng.uniform(-1, 1, 26))[1] > 0
    assert good > bad
    assert good >= 15  # of 30


def test_bad_options_and_actions():
    known = "known: params, joints, search, parts"
    with pytest.raises(ValueError, match=f"unknown action_space 'bones'; {known}"):
        make(action_space="bones")
    with pytest.raises(ValueError, match="max_steps must be an integer >= 1, got -1"):
        make(max_steps=-1)
    with pytest.raises(ValueError, match="translation_step must be finite and > 0"):
        make(translation_step=0)
    with pytest.raises(ValueError, match=r"search_samples must be an integer in 1..100000"):
        make(action_space="search", search_samples=0)
    with pytest.raises(ValueError, match="part_spread must be finite and > 0"):
        make(action_space="parts", part_spread=-1.0)
    parts = make(action_space="parts")
    parts.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be in 0..6, got 7"):
        parts.step(7)
    with pytest.raises(ValueError, match="whole numbers"):
        parts.step(2.5)
    with pytest.raises(ValueError, match=r"action must have shape \(\), got \(2,\)"):
        parts.step(np.array([1, 2]))
    with pytest.raises(ValueError, match="unknown regressor 'tree'"):
        make(regressor="tree")
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(26,\), got \(63,\)"):
        env.step(np.zeros(63))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(26, np.nan))
    with pytest.raises(ValueError, match=r"options\['frame'\] must be an integer in 0..11"):
        env.reset(options={"frame": 12})
    joints = make(action_space="joints")
    joints.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(63,\), got \(26,\)"):
        joints.step(np.zeros(26))
    vec = make_vec(2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 26\)"):
        vec.step(np.zeros((3, 26)))
    with pytest.raises(ValueError, match="NaN"):
        vec.step(np.full((2, 26), np.nan))


@pytest.mark.parametrize("action_space", ["params", "joints", "search", "parts"])
def test_the_native_vector_env_steps_resets_and_is_seeded(action_space):
    def rollout(seed):
        env = make_vec(4, action_space=action_space)
        assert env.num_envs == 4
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs["rendered"], info["frame"]]
        for t in range(25):
            assert env.observation_space.contains(obs)
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert np.all(np.isfinite(reward)) and not terminated.any()
            assert np.all(np.isfinite(info["golden"])) and info["joint_error_mm"].shape == (4, 21)
            # ten steps, then one autoreset step (reward 0, first observation)
            assert truncated.all() == (t % 11 == 9)
            if t % 11 == 10:
                assert np.all(reward == 0) and np.all(obs["step"] == 0)
            out += [obs["rendered"], obs["joints"], reward]
        return out

    a, b, c = rollout(1), rollout(1), rollout(2)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_vector_and_single_env_agree_on_the_same_frame():
    env = make().unwrapped
    vec = make_vec(2).unwrapped
    vec.reset(seed=0)
    frame = int(vec._index[0])
    obs, info = env.reset(options={"frame": frame})
    vobs, vinfo = vec._obs(), vec._info()
    np.testing.assert_allclose(vobs["rendered"][0], obs["rendered"], atol=1e-5)
    assert vinfo["golden"][0] == pytest.approx(info["golden"])
    # The start pose is fitted to the regressor's estimate, one frame or a batch at a
    # time: the two fits agree to float32 rounding (2.5e-5 on this frame, mm and rad).
    params_atol = 1e-4
    np.testing.assert_allclose(vobs["params"][0], obs["params"], atol=params_atol)
    action = np.random.default_rng(0).uniform(-1, 1, (2, 26))
    obs, reward, *_ = env.step(action[0])
    vobs, vreward, *_ = vec.step(action)
    np.testing.assert_allclose(vobs["params"][0], obs["params"], atol=params_atol)
    assert vreward[0] == pytest.approx(reward)


def test_vector_reset_takes_fixed_frames_and_a_mask():
    env = make().unwrapped
    vec = make_vec(3).unwrapped
    obs, info = vec.reset(seed=0, options={"frame": np.array([5, 0, 11])})
    assert info["frame"].tolist() == [5, 0, 11]
    single, _ = env.reset(options={"frame": 11})
    np.testing.assert_allclose(obs["rendered"][2], single["rendered"], atol=1e-5)
    for _ in range(2):
        obs, *_ = vec.step(np.zeros((3, 26)))
    before = {key: value.copy() for key, value in obs.items()}
    obs, info = vec.reset(options={"reset_mask": np.array([False, True, False]),
                                   "frame": np.array([7])})  # fmt: skip
    assert info["frame"].tolist() == [5, 7, 11]
    assert obs["step"].tolist() == [2, 0, 2]  # the other copies go on where they were
    np.testing.assert_array_equal(obs["depth"][[0, 2]], before["depth"][[0, 2]])
    assert not np.array_equal(obs["depth"][1], before["depth"][1])


@pytest.mark.parametrize("action_space", ["params", "joints"])
def test_candidate_queries_predict_the_step_and_move_nothing(action_space):
    vec = make_vec(2, action_space=action_space).unwrapped
    vec.reset(seed=0)
    width = vec.single_action_space.shape[0]
    steps = np.random.default_rng(0).uniform(-1.5, 1.5, (2, 3, width))  # beyond the box too
    joints, golden = vec.candidate_joints(steps), vec.candidate_golden(steps)
    assert joints.shape == (2, 3, 21, 3) and golden.shape == (2, 3)
    assert not np.allclose(joints[:, 0], joints[:, 1])
    _, _, _, _, info = vec.step(steps[:, 1])
    np.testing.assert_allclose(vec._joints, joints[:, 1], atol=1e-9)
    np.testing.assert_allclose(info["golden"], golden[:, 1], rtol=1e-9)
    with pytest.raises(ValueError, match=r"shape \(2, K, " + str(width)):
        vec.candidate_joints(steps[0])
    with pytest.raises(ValueError, match="finite"):
        vec.candidate_golden(np.full((2, 1, width), np.nan))


@pytest.mark.parametrize("vector", [False, True])
@pytest.mark.parametrize("form", ["search", "parts"])
def test_the_searched_forms_take_the_least_golden_of_their_steps(vector, form):
    from handsearch.envs.pose_refine import drawn_steps, pose_joints, step_params
    from handsearch.rl.actions import PART_PARAMS

    env = (make_vec(2, action_space=form, search_samples=6) if vector
           else make(action_space=form, search_samples=6)).unwrapped  # fmt: skip
    env.reset(seed=0)
    env.action_space.seed(5)
    for _ in range(3):
        action = env.action_space.sample()
        actions = np.atleast_2d(action) if form == "search" else np.atleast_1d(action)
        params = env._params.reshape(-1, 26).copy()
        golden = np.atleast_1d(env._golden).copy()
        steps = drawn_steps(form, actions, 6, env.part_spread, copy.deepcopy(env.np_random))
        assert steps.shape == (len(params), 6, 26)
        np.testing.assert_array_equal(steps[:, 0], 0.0)  # no step is always tried
        if form == "search":
            np.testing.assert_allclose(steps[:, 1], actions[:, :26], atol=1e-6)
        else:  # only the part's parameters move
            for row, part in enumerate(actions):
                others = np.setdiff1d(np.arange(26), PART_PARAMS[part])
                np.testing.assert_array_equal(steps[row][:, others], 0.0)
                assert np.all(steps[row, 1:][:, list(PART_PARAMS[part])] != 0.0)
        *_, info = env.step(action)
        for row in range(len(params)):
            setup = env._setups[row] if vector else env._setup
            tried = step_params(np.repeat(params[row][None], 6, 0), steps[row], env.steps,
                                np.repeat(setup.crop.center[None], 6, 0))  # fmt: skip
            energies = setup.golden(pose_joints(tried, np.full(6, setup.scale)))
            best = int(np.argmin(energies))
            assert np.atleast_1d(info["golden"])[row] == pytest.approx(energies[best])
            np.testing.assert_allclose(env._params.reshape(-1, 26)[row], tried[best], atol=1e-12)
            assert np.atleast_1d(info["golden"])[row] <= golden[row] + 1e-12  # never rises


def test_a_search_of_one_step_never_moves():
    env = make(action_space="search", search_samples=1).unwrapped
    _, info = env.reset(seed=0)
    start = env._params.copy()
    for _ in range(3):
        _, reward, *_, after = env.step(env.action_space.sample())
        assert abs(reward) < 1e-9 and after["golden"] == pytest.approx(info["golden"])
    np.testing.assert_allclose(env._params, start, atol=1e-9)  # rotation composed with 0


def test_max_steps_sets_the_episode_length_of_both_envs():
    env = make(max_steps=3, max_episode_steps=3)
    env.reset(seed=0)
    assert [env.step(env.action_space.sample())[3] for _ in range(3)] == [False, False, True]
    vec = make_vec(2, max_steps=3)
    vec.reset(seed=0)
    assert [bool(vec.step(vec.action_space.sample())[3].all()) for _ in range(3)] == [
        False,
        False,
        True,
    ]


@pytest.mark.parametrize("max_steps", [3, 20])
def test_an_episode_ends_once_after_max_steps_single_and_vector(max_steps):
    """No registered TimeLimit: max_steps (above the old limit of 10 too) is the one end."""
    env = make(max_steps=max_steps)
    assert gym.spec(ENV_ID).max_episode_steps is None
    env.reset(seed=0)
    ends = [env.step(env.action_space.sample())[2:4] for _ in range(max_steps)]
    assert ends == [(False, False)] * (max_steps - 1) + [(False, True)]
    with pytest.raises(RuntimeError, match="after the episode was truncated"):
        env.step(env.action_space.sample())
    vec = make_vec(2, max_steps=max_steps)
    vec.reset(seed=0)
    for t in range(max_steps):
        _, _, terminated, truncated, _ = vec.step(vec.action_space.sample())
        assert not terminated.any() and truncated.tolist() == [t == max_steps - 1] * 2


def test_sync_vector_env_works():
    env = make_vec(2, mode="sync")
    obs, _ = env.reset(seed=0)
    assert obs["rendered"].shape == (2, 64, 64)
    for _ in range(12):
        obs, reward, *_ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.all(np.isfinite(reward))
    env.close()


def test_made_by_id_without_an_explicit_import():
    import subprocess
    import sys

    code = (f"import gymnasium as gym; env = gym.make('handsearch.envs:{ENV_ID}', frames=2); "
            "env.reset(seed=0); env.step(env.action_space.sample()); print('ok')")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-500:]
    assert done.stdout.strip().endswith("ok")


def test_the_regressor_may_be_a_model_file_or_an_instance(tmp_path):
    """A copy of the shipped forest and an instance start from the name's estimate."""
    import shutil

    from handsearch.regressors.forest import HierForest

    copy = tmp_path / "my-forest.npz"
    shutil.copyfile(default_model_path("forest"), copy)
    instance = HierForest.load(copy)
    expected, _ = make().reset(seed=0, options={"frame": 4})
    for regressor in (str(copy), copy, instance):
        obs, _ = make(regressor=regressor).reset(seed=0, options={"frame": 4})
        np.testing.assert_array_equal(obs["params"], expected["params"])
    assert make(regressor=instance).unwrapped.source.regressor is instance
    vec = make_vec(2, regressor=str(copy)).unwrapped
    assert isinstance(vec.source.regressor, HierForest)


def test_a_frame_s_start_does_not_depend_on_the_frames_asked_for_with_it():
    """Frames are prepared in fixed blocks: the forest's estimate, which a centre's last
    float bit can move by millimetres, is the same whichever frames an env asks for."""
    from handsearch.envs.pose_refine import SETUP_BLOCK, RefineSource

    alone, together = (RefineSource("synthetic:third:test", 12, "forest") for _ in range(2))
    first = alone.setups([10])[0]
    assert set(alone._cache) == set(range(SETUP_BLOCK, 12))  # its block, no more
    mixed = together.setups([3, 10, 7])[1]
    np.testing.assert_array_equal(first.params, mixed.params)
    np.testing.assert_array_equal(first.joints, mixed.joints)


@pytest.mark.parametrize("action_space", ["params", "joints", "search", "parts"])
def test_stable_baselines3s_checker_passes_every_action_form(action_space):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = make(action_space=action_space).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env)  # raises on an error; warns on the raw 2-D crops only
    assert all("unconventional shape" in str(w.message) for w in caught)
