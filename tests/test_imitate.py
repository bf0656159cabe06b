"""Behaviour cloning of the oracle (``train rl --algo bc``) and the oracle's actions."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("stable_baselines3")

from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def _env(action, n=4, frames=4, reward="error"):
    import gymnasium as gym

    import handsearch.envs  # noqa: F401

    return gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=n, frames=frames, samples=6,
                        reward=reward, action=action)  # fmt: skip


@pytest.fixture(scope="module")
def cache_env(tmp_path_factory):
    import os

    os.environ["HANDSEARCH_CACHE"] = str(tmp_path_factory.getbasetemp() / "cache")
    env = _env("absolute", n=2, frames=2)
    env.reset(seed=0, options={"frame": np.array([0, 1])})
    return env


@settings(max_examples=40, deadline=None)
@given(uvd=st.lists(st.floats(-1, 1), min_size=3 * 6, max_size=3 * 6), frame=st.integers(0, 1))
def test_to_crop_inverts_to_xyz(cache_env, uvd, frame):
    cache = cache_env._cache
    uvd = np.asarray(uvd).reshape(6, 3)
    back = cache.to_crop(frame, cache.to_xyz(frame, uvd))
    np.testing.assert_allclose(back, uvd, atol=1e-9)


@pytest.mark.parametrize("action", ["absolute", "residual"])
def test_the_oracles_actions_land_each_layer_on_its_labels(action):
    from handsearch.envs.hierarchical_pose import _LAYER_IDS

    env = _env(action)
    env.reset(seed=3, options={"frame": np.arange(4)})
    done = np.zeros(4, dtype=bool)
    while not done.all():
        oracle = env.oracle_actions()
        layer = env._layer.copy()
        _, reward, terminated, _, info = env.step(oracle)
        done |= terminated
        for row in range(4):
            ids = _LAYER_IDS[layer[row]]
            inside = np.abs(oracle[row, : 3 * len(ids)]).max() < 1.0  # not clipped at the bound
            errors = info["joint_error_mm"][row, ids]
            if inside:
                np.testing.assert_allclose(errors, 0.0, atol=1e-3)  # float32 actions: a micron
                if action == "residual":  # the whole error of the proposals' mean is gained
                    assert reward[row] > 0
            else:
                assert np.isfinite(errors).all()


def test_a_residual_oracle_is_the_offset_from_the_mean_in_sigmas():
    from handsearch.rl.actions import residual_to_joints

    env = _env("residual")
    env.reset(seed=1, options={"frame": np.arange(4)})
    oracle = env.oracle_actions()
    assert oracle.shape == (4, 18) and oracle.dtype == np.float32
    assert (np.abs(oracle) <= 1).all()
    joints = residual_to_joints(oracle, env._mean, env._std)[:, :18].reshape(4, 6, 3)
    from handsearch.envs.hierarchical_pose import _LAYER_IDS

    palm = env._cache.truth[env._index[:, None], _LAYER_IDS[0]]
    truth = env._cache.to_crop(env._index, palm)
    unclipped = (np.abs(oracle) < 1).all(axis=1)
    np.testing.assert_allclose(joints[unclipped], truth[unclipped], atol=1e-5)


def test_the_oracle_refuses_a_search_env_and_a_call_before_reset():
    with pytest.raises(RuntimeError, match="before reset"):
        _env("residual").oracle_actions()
    env = _env("search")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="search form"):
        env.oracle_actions()


def test_ppo_training_refuses_bc_by_name(tmp_path):
    from handsearch.rl.train import train_ppo

    with pytest.raises(ValueError, match="train_imitation"):
        train_ppo(tmp_path / "p.pt", algo="bc", timesteps=8, frames=2, progress=False)


def test_imitation_fits_the_oracle_and_the_policy_drives_hso(tmp_path):
    """On a handful of frames the policy learns their corrections (it can memorise them):
    its answers end nearer the labels than the proposals' mean, on the same frames."""
    import csv

    from handsearch.rl import load_policy
    from handsearch.rl.imitate import train_imitation

    path = tmp_path / "bc.pt"
    trained = train_imitation(path, data="synthetic:third:train", frames=4, steps=4 * 4 * 16,
                              epochs=40, n_envs=4, samples=6, eval_data="synthetic:third:train",
                              eval_frames=4, learning_rate=3e-3, progress=False)  # fmt: skip
    losses = [loss for _, loss in trained.losses]
    assert len(losses) == 40 and losses[-1] < 0.6 * losses[0]
    assert len(trained.curve) == 41 and set(trained.references) == {"mean", "naive"}
    assert trained.curve[-1][2] < trained.references["mean"].error_mm
    policy = load_policy(path)
    assert policy.meta["algo"] == "bc" and policy.action == "residual" and policy.spread
    assert policy.meta["timesteps"] == 4 * 4 * 16 and policy.meta["skipped_frames"] == 0
    rows = list(csv.reader(path.with_suffix(".curve.csv").open()))
    assert rows[0] == ["timesteps", "eval_return", "eval_error_mm"] and len(rows) == 1 + 41 + 2
    assert path.with_suffix(".curve.png").is_file()
    from test_rl import _runs_inside_hso

    _runs_inside_hso(path)


def test_imitation_refuses_bad_options(tmp_path):
    from handsearch.rl.imitate import train_imitation

    for options, words in (({"steps": 0}, "must be >= 1"), ({"explore": -0.1}, "explore"),
                           ({"learning_rate": 0.0}, "learning_rate"),
                           ({"log_std": float("nan")}, "log_std")):  # fmt: skip
        with pytest.raises(ValueError, match=words):
            train_imitation(tmp_path / "p.pt", frames=2, progress=False, **options)
    assert not (tmp_path / "p.pt").exists()


def test_the_cli_trains_a_bc_policy(tmp_path, capsys):
    from handsearch.cli.main import main

    out = tmp_path / "bc.pt"
    code = main(["train", "rl", "--algo", "bc", "--frames", "4", "--timesteps", "32",
                 "--epochs", "2", "--envs", "4", "--samples", "6", "--eval-frames", "2",
                 "--quiet", "--out", str(out)])  # fmt: skip
    assert code == 0 and out.is_file()
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith(f"wrote {out}") and "oracle steps on 4 frames" in line
