import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from handsearch.hand import LAYERS
from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

ENV_ID = "handsearch/HierarchicalPose-v0"
# what gymnasium's checker says of every wrapped environment, whatever the wrapper
WRAPPED = "is different from the unwrapped version"


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def make(**kwargs):
    import handsearch.envs  # noqa: F401

    return gym.make(ENV_ID, frames=12, **kwargs)


def wrapped(kind):
    from handsearch.envs import DiscreteProposals, SB3Observation

    return {
        "discrete": lambda: DiscreteProposals(make()),
        "image": lambda: SB3Observation(make()),
        "flat": lambda: SB3Observation(make(), form="flat"),
        "discrete+image": lambda: SB3Observation(DiscreteProposals(make())),
        "discrete+flat": lambda: SB3Observation(DiscreteProposals(make()), form="flat"),
    }[kind]()


@pytest.mark.parametrize("kind", ["discrete", "image", "discrete+flat"])
def test_gymnasiums_checker_passes_the_wrapped_env_without_warnings(kind):
    env = wrapped(kind)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert [str(w.message) for w in caught if WRAPPED not in str(w.message)] == []


@pytest.mark.parametrize("kind", ["image", "flat", "discrete+image"])
def test_stable_baselines3s_checker_passes_the_sb3_forms_without_warnings(kind):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = wrapped(kind)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("kind", ["flat", "discrete+image"])
def test_spaces_contain_every_observation_of_a_random_rollout(kind):
    env = wrapped(kind)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=1)
    for _ in range(60):
        assert env.observation_space.contains(obs)
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert np.isfinite(reward)
        if terminated or truncated:
            obs, _ = env.reset()


def test_discrete_action_answers_with_the_picked_proposal():
    from handsearch.envs import DiscreteProposals

    env = DiscreteProposals(make())
    assert env.action_space == gym.spaces.Discrete(16)
    obs, _ = env.reset(seed=2)
    for layer, ids in enumerate(LAYERS):
        pick = layer + 3
        chosen = obs["proposals"][pick, : 3 * len(ids)].reshape(-1, 3)
        obs, _, terminated, _, info = env.step(np.int64(pick))
        np.testing.assert_array_equal(obs["pose"][list(ids)], chosen)
        assert info["proposal"] == pick
    assert terminated
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be in 0..15, got 16"):
        env.step(16)
    with pytest.raises(ValueError, match="one integer proposal index"):
        env.step(0.5)
    with pytest.raises(RuntimeError, match="before reset"):
        DiscreteProposals(make().unwrapped).step(0)


def test_sb3_forms_quantise_and_flatten_the_observation():
    from handsearch.envs import SB3Observation

    base = make()
    raw, _ = base.reset(seed=3)
    image, _ = SB3Observation(make()).reset(seed=3)
    flat, _ = SB3Observation(make(), form="flat").reset(seed=3)
    depth = image["depth"]
    assert depth.shape == (1, 64, 64) and depth.dtype == np.uint8
    assert np.all(depth[0][raw["depth"] == 1.0] == 255)
    assert np.abs(depth[0] / 127.5 - 1 - raw["depth"]).max() <= 0.5 / 127.5 + 1e-6
    state = image["state"]
    assert state.shape == (63 + 21 + 4 + 16 * 18,)
    np.testing.assert_array_equal(state[:63], raw["pose"].ravel())
    assert state[84:88].tolist() == [1, 0, 0, 0]  # layer 0, one-hot
    np.testing.assert_array_equal(state[88:], raw["proposals"].ravel())
    np.testing.assert_array_equal(flat[:4096], raw["depth"].ravel())
    np.testing.assert_array_equal(flat[4096:], state)


def test_bad_wrapper_options():
    from handsearch.envs import DiscreteProposals, SB3Observation

    with pytest.raises(ValueError, match="known forms: image, flat"):
        SB3Observation(make(), form="cnn")
    with pytest.raises(ValueError, match="needs a Dict observation with keys proposals"):
        DiscreteProposals(SB3Observation(make(), form="flat"))
    with pytest.raises(ValueError, match="SB3Observation needs a Dict observation"):
        SB3Observation(gym.make("CartPole-v1"))


def test_wrappers_in_a_sync_vector_env():
    from handsearch.envs import DiscreteProposals, SB3Observation

    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", frames=12,
                        wrappers=[DiscreteProposals, SB3Observation])  # fmt: skip
    obs, _ = envs.reset(seed=0)
    assert obs["depth"].shape == (2, 1, 64, 64)
    obs, rewards, *_ = envs.step(np.array([0, 1]))
    assert envs.observation_space.contains(obs) and rewards.shape == (2,)


@pytest.mark.parametrize(("form", "policy"), [("image", "MultiInputPolicy"), ("flat", "MlpPolicy")])
def test_ppo_learns_a_few_steps_on_each_form(form, policy):
    from stable_baselines3 import PPO

    from handsearch.envs import DiscreteProposals, SB3Observation

    env = SB3Observation(DiscreteProposals(make()), form=form)
    model = PPO(policy, env, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))
