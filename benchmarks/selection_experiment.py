"""Selection variants on the same HSO chains: is the consensus recombination the best we have?

Runs ``handsearch run --regressor cnn --optimizer pso``'s pipeline (the shipped CNN, PSO,
N = 100, M = 150, refined centres, consensus recombination) on the first ``--frames``
frames of ``--data``, keeps every frame's chains and golden energy, and then chooses the
answer among the same chains in other ways:

- ``mean k, passes p``: the consensus recombination (:func:`recombine_mean`) with other
  k and passes (the shipped default is k = 10, 2 passes);
- ``median k``: the same with the coordinate-wise median of the k best instead of
  their mean;
- ``softmin t``: every chain weighted by ``exp(-(E - E_min) / T)`` with ``T = t ×
  (median E - E_min)`` over the candidates (the palm from all chains, then each
  finger from all candidates, two passes), instead of the k best weighted alike.

Prints the mean joint error (mm) of each over the frames; the README quotes the run.

    python benchmarks/selection_experiment.py --frames 100
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

import handsearch.search.hso as hso
from handsearch.data.sources import load_frames
from handsearch.hand.skeleton import FINGERS
from handsearch.search import build
from handsearch.search.recombine import _lowest, recombine_mean

Selection = Callable[[Callable[[np.ndarray], np.ndarray], np.ndarray, np.ndarray], np.ndarray]


def finger_rounds(
    energy: Callable[[np.ndarray], np.ndarray],
    chains: np.ndarray,
    pose: np.ndarray,
    combine: Callable[[np.ndarray, np.ndarray], np.ndarray],
    passes: int = 2,
) -> np.ndarray:
    """Each finger in turn set to ``combine(candidates' finger, their energies)``."""
    for _ in range(passes):
        for finger in FINGERS:
            joints = list(finger)
            candidates = np.repeat(pose[None], len(chains), axis=0)
            candidates[:, joints] = chains[:, joints]
            pose = pose.copy()
            pose[joints] = combine(candidates[:, joints], energy(candidates))
    return pose


def median_of_best(k: int) -> Selection:
    def combine(points: np.ndarray, energies: np.ndarray) -> np.ndarray:
        return np.median(points[_lowest(energies, k)], axis=0)

    return lambda energy, chains, golden: finger_rounds(
        energy, chains, combine(chains, golden), combine
    )


def softmin(t: float) -> Selection:
    def combine(points: np.ndarray, energies: np.ndarray) -> np.ndarray:
        e = np.where(np.isnan(energies), np.inf, energies)
        finite = e[np.isfinite(e)]
        weights = np.exp(-(e - finite.min()) / (t * (np.median(finite) - finite.min()) + 1e-12))
        return np.einsum("n,n...->...", weights / weights.sum(), points)

    return lambda energy, chains, golden: finger_rounds(
        energy, chains, combine(chains, golden), combine
    )


def mean_of_best(k: int, passes: int) -> Selection:
    return lambda energy, chains, golden: recombine_mean(
        energy, chains, k=k, passes=passes, energies=golden
    )[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="synthetic:third:test")
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args()
    frames = list(load_frames(args.data, args.frames))
    captured: list[tuple] = []
    shipped = hso.recombine_mean

    def keep(energy, chains, **options):  # the pipeline's own call, recorded
        captured.append((energy, chains.copy(), options["energies"].copy()))
        return shipped(energy, chains, **options)

    hso.recombine_mean = keep
    pipeline, _ = build(regressor="cnn", optimizer="pso", chains=100, samples=150,
                        select="recombine")  # fmt: skip
    rng = np.random.default_rng(0)
    for lo in range(0, len(frames), 4):
        pipeline.estimate(frames[lo : lo + 4], rng=rng)
    hso.recombine_mean = shipped
    truth = [f.joints for f in frames]
    selections: dict[str, Selection] = {
        "golden pick": lambda energy, chains, golden: chains[int(np.nanargmin(golden))],
        "mean k 10, passes 2 (shipped)": mean_of_best(10, 2),
        "mean k 10, passes 3": mean_of_best(10, 3),
        "mean k 15, passes 2": mean_of_best(15, 2),
        "median k 10": median_of_best(10),
        "median k 20": median_of_best(20),
        **{f"softmin t {t}": softmin(t) for t in (0.02, 0.05, 0.1, 0.2, 0.4)},
    }
    print(f"{len(frames)} frames of {args.data}; mean joint error (mm)")
    for name, select in selections.items():
        errors = [np.linalg.norm(select(e, c, g) - t, axis=-1).mean()
                  for (e, c, g), t in zip(captured, truth)]  # fmt: skip
        print(f"  {name:32s} {np.mean(errors):6.2f}", flush=True)


if __name__ == "__main__":
    main()
