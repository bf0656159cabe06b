"""Train a PPO policy briefly, then compare the ``rl`` optimizer with naive and PSO in HSO.

    python examples/train_rl_policy.py [--timesteps 2000] [--frames 20] [--out runs/rl]

Every optimizer gets the same budget of silver-energy evaluations per layer and chain
(M); the table shows the mean joint error of the HSO estimate and the best silver
energy reached per layer (mean over chains and layers), so lower is better in both.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from handsearch.data.sources import load_frames
from handsearch.regressors.zoo import load_regressor
from handsearch.rl.train import train_ppo
from handsearch.search import HSO


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=2000, help="PPO environment steps")
    parser.add_argument("--frames", type=int, default=20, help="test frames to estimate")
    parser.add_argument("--chains", type=int, default=10, help="HSO chains N")
    parser.add_argument("--budget", type=int, default=16, help="evaluations per layer (M)")
    parser.add_argument("--out", default="runs/rl", help="directory for the policy")
    parser.add_argument("--policy", default=None, help="use this policy file, skip training")
    args = parser.parse_args()

    policy = args.policy
    if policy is None:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        policy = str(Path(args.out) / "policy.pt")
        result = train_ppo(policy, timesteps=args.timesteps, samples=16)
        print(f"trained {policy}: {len(result.returns)} episodes, mean return of the last 50 "
              f"{np.mean(result.returns[-50:]):.3f}")  # fmt: skip
    frames = load_frames("synthetic:third:test", args.frames)
    truth = np.stack([frames[i].joints for i in range(args.frames)])
    regressor = load_regressor("forest")
    print(f"\n{'optimizer':<10} {'mean error (mm)':>16} {'silver per layer (mm)':>22}")
    for name, options in (("naive", {}), ("pso", {"swarm_size": 8}), ("rl", {"policy": policy})):
        hso = HSO(regressor, name, chains=args.chains, samples=args.budget,
                  optimizer_options=options)  # fmt: skip
        estimates = []
        for start in range(0, args.frames, 4):
            chunk = [frames[i] for i in range(start, min(args.frames, start + 4))]
            estimates += hso.estimate(chunk, rng=[0, start])
        error = np.linalg.norm(np.stack([e.pose for e in estimates]) - truth, axis=-1).mean()
        silver = np.mean([np.nanmean(e.silver) for e in estimates])
        print(f"{name:<10} {error:16.1f} {silver:22.1f}")


if __name__ == "__main__":
    main()
