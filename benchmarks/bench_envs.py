"""Steps per second of the Gymnasium environments, single and as a native vector of 8.

For ``handsearch/HierarchicalPose-v0`` (and ``handsearch/PoseRefine-v0`` where it is
registered) measures ``steps_per_s``: one environment made by ``gym.make`` (its
wrappers included), and ``vector8_steps_per_s``: ``gym.make_vec`` with 8 copies, the
native ``vector_entry_point`` where one is registered (else ``sync``), every
copy's step counted (the ``NEXT_STEP`` autoreset steps too, as an RL library counts
them). Actions are drawn once from the action space (seeded) and cycled, so the
policy costs nothing; episodes run to their end and reset. Each figure is the best
of ``--repeat`` runs of ``--seconds`` each, after ``4 × --frames`` resets so that
(nearly) every frame has been seen: the environments keep per-frame work.
HierarchicalPose-v0 is measured with the forest regressor (the target: 5,000
steps/s on 2 cores) and again with the CNN under the key
``HierarchicalPose-v0[cnn]``; the silver reward, M = 16. Other workers' load on a
shared machine lowers every figure: compare figures of one run.

    python benchmarks/bench_envs.py --json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import gymnasium as gym
import torch

import handsearch.envs  # noqa: F401  (registers the environments)
from handsearch.regressors.zoo import default_model_path

VECTOR = 8


def timed(step, seconds: float, repeat: int) -> float:
    """Best calls/s of ``repeat`` runs of ``step()``, each at least ``seconds`` long."""
    best = 0.0
    for _ in range(repeat):
        count, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds:
            for _ in range(50):
                step()
            count += 50
        best = max(best, count / elapsed)
    return best


def single_rate(env: gym.Env, args: argparse.Namespace) -> float:
    """Steps/s of one environment; warmed up by resets over (nearly) every frame."""
    for i in range(4 * args.frames):
        env.reset(seed=i)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(64)]
    state = {"i": 0}

    def step() -> None:
        state["i"] += 1
        _, _, terminated, truncated, _ = env.step(actions[state["i"] % len(actions)])
        if terminated or truncated:
            env.reset()

    return timed(step, args.seconds, args.repeat)


def vector_rate(envs: gym.vector.VectorEnv, args: argparse.Namespace) -> float:
    """Steps/s of a vector environment, every copy's step counted."""
    for i in range(4 * args.frames // envs.num_envs + 1):
        envs.reset(seed=i)
    envs.action_space.seed(0)
    actions = [envs.action_space.sample() for _ in range(16)]
    state = {"i": 0}

    def step() -> None:
        state["i"] += 1
        envs.step(actions[state["i"] % len(actions)])

    return envs.num_envs * timed(step, args.seconds, args.repeat)


def measure(env_id: str, regressor: str, args: argparse.Namespace) -> dict:
    """The figures of one environment with one regressor."""
    spec = gym.spec(env_id)
    options = {"frames": args.frames, "regressor": regressor}
    env = gym.make(env_id, **options)
    single = single_rate(env, args)
    env.close()
    mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
    envs = gym.make_vec(env_id, num_envs=VECTOR, vectorization_mode=mode, **options)
    vector = vector_rate(envs, args)
    envs.close()
    return {"steps_per_s": single, "vector8_steps_per_s": vector, "regressor": regressor,
            "vector_mode": mode, "frames": args.frames}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--frames", type=int, default=100, help="frames each env draws from")
    parser.add_argument("--seconds", type=float, default=1.0, help="length of each timed run")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs; the best counts")
    args = parser.parse_args()
    torch.set_num_threads(2)
    runs = [("HierarchicalPose-v0", "handsearch/HierarchicalPose-v0", "forest"),
            ("HierarchicalPose-v0[cnn]", "handsearch/HierarchicalPose-v0", "cnn"),
            ("PoseRefine-v0", "handsearch/PoseRefine-v0", "forest")]  # fmt: skip
    result = {}
    with tempfile.TemporaryDirectory() as cache:
        os.environ.setdefault("HANDSEARCH_CACHE", cache)
        for name, env_id, regressor in runs:
            if env_id not in gym.registry or not default_model_path(regressor).is_file():
                continue  # not written yet, or no shipped model
            result[name] = measure(env_id, regressor, args)
    if args.json:
        print(json.dumps(result))
        return
    for name, r in result.items():
        print(
            f"{name:<26} {r['steps_per_s']:9.0f} steps/s   {r['vector8_steps_per_s']:9.0f} "
            f"steps/s x8 ({r['vector_mode']})   regressor {r['regressor']}"
        )


if __name__ == "__main__":
    main()
