"""PPO with RLlib (Ray's RL library, new API stack) on the native vector HierarchicalPose-v0.

    pip install 'handsearch[rllib]'
    python examples/rllib_ppo.py [--iterations 20] [--num-envs 16] [--env-runners 0]
                                 [--address auto]

RL at scale: RLlib's env runners each step one native vector environment
(``gym.make_vec(..., vectorization_mode="vector_entry_point")``: every copy stepped as
arrays, not a ``SyncVectorEnv`` of single environments), and ``--env-runners K`` puts
K of them on Ray workers — on this machine, or on a cluster with ``--address``. The
task is the benchmark protocol's (README, *RL: the benchmark protocol*): residual
actions (offsets from the proposals' mean, ±3σ), the privileged ``error`` reward, the
built-in training frames; at the end, the deterministic policy's mean joint error on
held-out test frames against the proposals' mean (``heldout_error_mm``,
``reference_error_mm``).

RLlib's default networks read one flat vector, so a vector wrapper encodes each
observation as the ``rl`` optimizer's policies see it (:mod:`handsearch.rl.observations`,
``form="flat"``: the depth crop, the pose so far, the layer, the proposals and their
spread). The native environment autoresets on the step after an episode ends
(Gymnasium's ``NEXT_STEP`` mode), which RLlib's env runner expects.

``ray[rllib]`` 2.61 pins ``gymnasium==1.2.2``, so install it in its own environment
(``make test-rllib`` does, and runs this example's test there).
"""

from __future__ import annotations

import argparse
import importlib
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import VectorObservationWrapper
from gymnasium.vector.utils import batch_space

import handsearch.envs  # noqa: F401  (registers the environments)
from handsearch.rl.evaluate import evaluate_answers, mean_answers
from handsearch.rl.observations import encode_observations, observation_space

ENV = "handsearch/HierarchicalPose-v0"
RLLIB_ENV = "handsearch-hierarchical-pose-vector"  # make_env, in Ray's env registry


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=20, help="RLlib training iterations")
    p.add_argument("--num-envs", type=int, default=16, help="copies per env runner")
    p.add_argument("--env-runners", type=int, default=0,
                   help="remote env runners (Ray workers); 0 samples in the driver")  # fmt: skip
    p.add_argument("--batch", type=int, default=1024, help="environment steps per iteration")
    p.add_argument("--proposals", default="cnn", help="regressor whose proposals are observed")
    p.add_argument("--samples", type=int, default=16, help="M, proposal samples observed")
    p.add_argument("--frames", type=int, default=2000, help="training frames")
    p.add_argument("--eval-frames", type=int, default=50, help="held-out test frames")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--address", default=None, help="a Ray cluster (default: a local Ray)")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


class FlatObservations(VectorObservationWrapper):
    """The environment's ``Dict`` observations as one float vector per copy."""

    def __init__(self, env: gym.vector.VectorEnv, samples: int) -> None:
        super().__init__(env)
        self.single_observation_space = observation_space(samples, "flat", spread=True)
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    def observations(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        return encode_observations(observations["depth"], observations["pose"],
                                   observations["fixed"], observations["layer"],
                                   observations["proposals"], form="flat",
                                   spread=True)  # fmt: skip


def make_env(config: dict[str, Any]) -> gym.vector.VectorEnv:
    """RLlib's vector entry point: ``config`` is the env config plus ``num_envs``."""
    importlib.import_module("handsearch.envs")  # registers them in a Ray worker too
    config = dict(config)
    num_envs = config.pop("num_envs", 1)
    env = gym.make_vec(ENV, num_envs=num_envs, vectorization_mode="vector_entry_point",
                       **config)  # fmt: skip
    return FlatObservations(env, config["samples"])


def env_config(args: argparse.Namespace, split: str, frames: int) -> dict[str, Any]:
    return {"regressor": args.proposals, "samples": args.samples, "action": "residual",
            "reward": "error", "split": split, "frames": frames}  # fmt: skip


def build_algorithm(args: argparse.Namespace):
    """The PPO algorithm on the native vector environment."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    register_env(RLLIB_ENV, make_env)
    config = (
        PPOConfig()
        .environment(env=RLLIB_ENV, env_config=env_config(args, "train", args.frames))
        .env_runners(
            num_env_runners=args.env_runners,
            num_envs_per_env_runner=args.num_envs,
            gym_env_vectorize_mode="vector_entry_point",
            rollout_fragment_length="auto",
        )
        .training(
            train_batch_size_per_learner=args.batch,
            minibatch_size=max(32, args.batch // 4),
            num_epochs=4,
            lr=args.lr,
            gamma=0.99,
            lambda_=0.95,
        )
        .debugging(seed=args.seed)
    )
    return config.build_algo()


def deterministic_policy(module) -> Any:
    """Actions of the trained module: the mean of its Gaussian, for raw observations."""
    from ray.rllib.core.columns import Columns

    def policy(obs: dict[str, np.ndarray]) -> np.ndarray:
        flat = encode_observations(obs["depth"], obs["pose"], obs["fixed"], obs["layer"],
                                   obs["proposals"], form="flat", spread=True)  # fmt: skip
        with torch.no_grad():
            out = module.forward_inference({Columns.OBS: torch.as_tensor(flat)})
        inputs = out[Columns.ACTION_DIST_INPUTS].numpy()
        return np.clip(inputs[:, : inputs.shape[1] // 2], -1, 1)  # mean, then log std

    return policy


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Train, evaluate on held-out frames, print; returns the figures printed."""
    import ray

    args = parse_args(argv)
    owned = not ray.is_initialized()
    if owned:
        ray.init(address=args.address, include_dashboard=False, log_to_driver=False,
                 logging_level="WARNING")  # fmt: skip
    try:
        algo = build_algorithm(args)
        start, steps = time.time(), 0
        for iteration in range(1, args.iterations + 1):
            result = algo.train()
            runners = result.get("env_runners", {})
            steps = runners.get("num_env_steps_sampled_lifetime", float("nan"))
            ret = runners.get("episode_return_mean", float("nan"))
            print(f"iteration {iteration}/{args.iterations} steps {steps} return {ret:.4f} "
                  f"sps {steps / (time.time() - start):.0f}")  # fmt: skip
        test = gym.make_vec(ENV, num_envs=min(25, args.eval_frames),
                            vectorization_mode="vector_entry_point",
                            **env_config(args, "test", args.eval_frames))  # fmt: skip
        policy = deterministic_policy(algo.get_module())
        heldout = evaluate_answers(test, policy, args.eval_frames, seed=args.seed)
        reference = evaluate_answers(test, mean_answers(test), args.eval_frames, seed=args.seed)
        algo.stop()
    finally:
        if owned:
            ray.shutdown()
    print(f"heldout_error_mm {heldout.error_mm:.2f} reference_error_mm {reference.error_mm:.2f}")
    return {"heldout_error_mm": heldout.error_mm, "reference_error_mm": reference.error_mm,
            "steps": float(steps)}  # fmt: skip


if __name__ == "__main__":
    main()
