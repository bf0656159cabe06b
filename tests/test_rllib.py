"""examples/rllib_ppo.py: RLlib's PPO on the native vector HierarchicalPose-v0.

Skipped without RLlib, which pins its own gymnasium and lives in an environment of its
own: ``make test-rllib`` makes it and runs this module there (CI does).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

EXAMPLE = Path(__file__).parents[1] / "examples" / "rllib_ppo.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("rllib_ppo", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules["rllib_ppo"] = module
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("rllib_ppo", None)


def test_the_wrapped_native_env_observes_what_its_space_says(example):
    env = example.make_env({**example.env_config(example.parse_args([]), "train", 8),
                            "samples": 4, "regressor": "forest", "num_envs": 3})  # fmt: skip
    obs, _ = env.reset(seed=0)
    assert env.num_envs == 3 and obs.shape == (3, *env.single_observation_space.shape)
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape))
    assert env.observation_space.contains(obs) and reward.shape == (3,)
    assert not terminated.any() and not truncated.any()  # four layers to an episode


def test_rllib_ppo_trains_on_a_remote_env_runner_and_evaluates():
    # as a script, the way users run it (its functions reach the Ray worker by value)
    out = subprocess.run([sys.executable, str(EXAMPLE), "--iterations", "2", "--batch", "128",
                          "--num-envs", "4", "--frames", "8", "--eval-frames", "4",
                          "--samples", "4", "--proposals", "forest", "--env-runners", "1"],
                         capture_output=True, text=True, timeout=300,
                         check=True).stdout.splitlines()  # fmt: skip
    iterations = [line.split() for line in out if line.startswith("iteration ")]
    assert [words[1] for words in iterations] == ["1/2", "2/2"]
    assert float(iterations[-1][3]) >= 2 * 128  # both iterations sampled their batch
    words = out[-1].split()
    assert words[0] == "heldout_error_mm" and words[2] == "reference_error_mm"
    assert 0 < float(words[1]) < 200 and 0 < float(words[3]) < 200
