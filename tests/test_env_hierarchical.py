import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def make(**kwargs):
    import handsearch.envs  # noqa: F401

    return gym.make("handsearch/HierarchicalPose-v0", frames=12, **kwargs)


def test_passes_gymnasiums_checker_without_warnings():
    env = make(render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.reset(seed=0)
    assert env.render().shape[2] == 3


def test_spaces_contain_every_observation_and_episodes_have_four_steps():
    env = make(reward="both")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=3)
    steps = 0
    for _ in range(200):
        assert env.observation_space.contains(obs)
        action = env.action_space.sample() if rng.random() < 0.5 else obs["proposals"][0]
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        assert np.isfinite(reward) and np.all(np.isfinite(info["joint_error_mm"]))
        if terminated or truncated:
            assert terminated and steps == 4 and "golden" in info
            obs, _ = env.reset()
            steps = 0


def test_seeded_episodes_are_identical():
    def rollout(seed):
        env = make()
        obs, _ = env.reset(seed=seed)
        out = [obs["proposals"].copy()]
        for _ in range(4):
            obs, reward, *_ = env.step(obs["proposals"][0])
            out.append(np.array([reward]))
        return out

    a, b, c = rollout(5), rollout(5), rollout(6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_picking_the_truth_beats_picking_noise():
    env = make(reward="silver").unwrapped
    env.reset(seed=2)
    from handsearch.hand import LAYERS

    truth = env._batch.joints[0]
    good = sum(env.step(np.pad(truth[list(ids)].ravel(), (0, 18 - 3 * len(ids))))[1]
               for ids in LAYERS)  # fmt: skip
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    bad = sum(env.step(rng.uniform(-1, 1, 18))[1] for _ in LAYERS)
    assert good > bad


def test_bad_options_and_actions():
    with pytest.raises(ValueError, match="known rewards: silver, golden, both"):
        make(reward="bronze")
    with pytest.raises(ValueError, match="samples"):
        make(samples=-1)
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(18,\)"):
        env.step(np.zeros(15))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(18, np.nan))


def test_made_by_id_without_an_explicit_import():
    env_id = "handsearch.envs:handsearch/HierarchicalPose-v0"
    code = (f"import gymnasium as gym; env = gym.make('{env_id}', frames=2); "
            "env.reset(seed=0); print('ok')")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-500:]
    assert done.stdout.strip().endswith("ok")


def rollout(env, seed=4):
    obs, _ = env.reset(seed=seed)
    out = [obs["proposals"]]
    for _ in range(4):
        obs, reward, *_ = env.step(obs["proposals"][1])
        out += [obs["proposals"], obs["pose"], np.array([reward])]
    return out


@pytest.mark.parametrize("name", ["forest", "cnn"])
def test_the_regressor_may_be_a_model_file_or_an_instance(name, tmp_path):
    """A copy of the shipped model (as str and Path) and an instance give the name's episodes."""
    import shutil

    from handsearch.envs import HierarchicalPoseVectorEnv
    from handsearch.regressors.zoo import REGRESSORS

    shipped = default_model_path(name)
    if not shipped.is_file():
        pytest.skip(f"no shipped {name} model")
    copy = tmp_path / f"mine{shipped.suffix}"
    shutil.copyfile(shipped, copy)
    instance = REGRESSORS[name].load(copy)
    expected = rollout(make(regressor=name))
    for regressor in (str(copy), copy, instance):
        env = make(regressor=regressor)
        assert type(env.unwrapped.regressor) is REGRESSORS[name]
        for x, y in zip(expected, rollout(env)):
            np.testing.assert_array_equal(x, y)
    assert make(regressor=instance).unwrapped.regressor is instance
    envs = gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=2, frames=12, regressor=copy)
    assert isinstance(envs, HierarchicalPoseVectorEnv)
    assert type(envs.regressor) is REGRESSORS[name]
    vector = gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=2, frames=12,
                          regressor=instance)  # fmt: skip
    assert vector.regressor is instance


def test_the_single_thread_context_restores_the_thread_count_even_on_error():
    import numba

    from handsearch._resources import single_thread

    before = numba.get_num_threads()
    with pytest.raises(KeyError), single_thread():
        assert numba.get_num_threads() == 1
        raise KeyError("inside")
    assert numba.get_num_threads() == before
