"""Finger-wise recombination of HSO's chains: the chains hold the answer, one pick does not.

HSO keeps N full-pose chains per frame and the golden energy picks one; a chain rarely
has all five fingers right, while the chains together hold almost every joint to a
few millimetres (issue 17). :func:`recombine` starts from the golden pick and, for
each finger in turn, tries that finger's chain (MCP, PIP, DIP, tip) from every chain
in place of the current one, keeping the candidate whose whole pose has the lowest
golden energy — the greedy form. Passes repeat the round over the five fingers until
none changes or ``passes`` are done. A :class:`~handsearch.energy.GoldenEnergy` scores
each finger's candidates rendering only that finger's spheres over the rest of the
pose, rendered once (:mod:`handsearch.energy.golden_swap`). The current pose is
always among the candidates, so the golden energy of the result is never higher than
the pick's. Cost: up to
``passes × 5 × N`` golden evaluations per frame, one call of N per finger.

:func:`recombine_mean` is the consensus form: it starts from the mean of the ``k``
chains of lowest golden energy (the palm from a cluster of chains, not one) and sets
each finger to the mean of its ``k`` best candidates instead of the single best. The
golden energy ranks hypotheses well but picks the best one poorly (its minimum is often
a few millimetres off), so averaging the top of its ranking cancels much of that error:
on 100 built-in test frames (HS_CO_P, N = 100) the greedy form gave 11.2 mm and the
consensus form with ``k = 10`` 9.5, against 13.0 for the golden pick, at the same
number of golden evaluations. Its result may have a higher golden energy than the pick.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from handsearch.energy.golden_swap import swapped_poses
from handsearch.hand.skeleton import FINGERS

__all__ = ["RECOMBINE_AVERAGE", "SELECTIONS", "recombine", "recombine_mean"]

#: How HSO chooses its answer among the chains (``HSO(select=...)``): the golden pick,
#: recombination, the learned verifier's pick (:mod:`handsearch.verify`), or the chain
#: whose two within-frame ranks (verifier and golden energy) sum lowest.
SELECTIONS: tuple[str, ...] = ("golden", "recombine", "verifier", "verifier+golden")
#: How many of the best chains and candidates HSO's recombination averages by default
#: (``HSO(recombine_average=)``; 1: the greedy form).
RECOMBINE_AVERAGE = 10


def _check_chains(chains: np.ndarray) -> np.ndarray:
    chains = np.asarray(chains, dtype=np.float64)
    if chains.ndim != 3 or chains.shape[1:] != (21, 3):
        raise ValueError(f"chains must have shape (N, 21, 3), got {chains.shape}")
    return chains


def _check_passes(passes: int) -> None:
    if passes < 1:
        raise ValueError(f"passes must be >= 1, got {passes}")


def recombine(
    golden: Callable[[np.ndarray], np.ndarray],
    chains: np.ndarray,
    start: int,
    *,
    passes: int = 1,
    energies: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """The greedy finger-wise recombination of one frame's chains: pose ``(21, 3)``, energy.

    ``golden`` maps poses ``(P, 21, 3)`` to energies ``(P,)``; ``chains`` ``(N, 21, 3)``;
    ``start`` the chain to begin from (the golden pick); ``energies`` the chains' golden
    energies if known (saves one evaluation).
    """
    chains = _check_chains(chains)
    if not 0 <= start < len(chains):
        raise ValueError(f"start chain {start} out of range for {len(chains)} chains")
    _check_passes(passes)
    pose = chains[start].copy()
    energy = float(energies[start]) if energies is not None else float(golden(pose[None])[0])
    for _ in range(passes):
        changed = False
        for finger in FINGERS:
            joints = list(finger)
            scores = _finger_energies(golden, pose, joints, chains)
            best = int(np.argmin(scores))
            if scores[best] < energy:
                pose, energy, changed = pose.copy(), float(scores[best]), True
                pose[joints] = chains[best, joints]
        if not changed:
            break
    return pose, energy


def recombine_mean(
    golden: Callable[[np.ndarray], np.ndarray],
    chains: np.ndarray,
    *,
    k: int = 10,
    passes: int = 1,
    energies: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """The consensus recombination of one frame's chains: pose ``(21, 3)``, its energy.

    ``golden`` maps poses ``(P, 21, 3)`` to energies ``(P,)``; ``chains`` ``(N, 21, 3)``;
    ``k`` how many of the best chains (and, per finger, of the best candidates) are
    averaged (``k = 1``: the golden pick, then each finger the single best candidate);
    ``energies`` the chains' golden energies if known (saves one evaluation).
    """
    chains = _check_chains(chains)
    _check_passes(passes)
    if not (isinstance(k, (int, np.integer)) and k >= 1):
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    k = min(int(k), len(chains))
    energies = golden(chains) if energies is None else np.asarray(energies, dtype=np.float64)
    if energies.shape != (len(chains),):
        raise ValueError(f"{len(chains)} chains but energies of shape {energies.shape}")
    pose = chains[_lowest(energies, k)].mean(axis=0)
    for _ in range(passes):
        for finger in FINGERS:
            joints = list(finger)
            best = _lowest(_finger_energies(golden, pose, joints, chains), k)
            pose = pose.copy()
            pose[joints] = chains[best][:, joints].mean(axis=0)
    return pose, float(golden(pose[None])[0])


def _finger_energies(
    golden: Callable[[np.ndarray], np.ndarray], pose: np.ndarray, joints: list[int],
    chains: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Energies of ``pose`` with ``joints`` taken from each chain in turn: ``(N,)``.

    A golden energy renders only the swapped finger's spheres
    (:meth:`~handsearch.energy.GoldenEnergy.swapped`); any other callable scores the
    swapped poses whole.
    """
    swapped = getattr(golden, "swapped", None)
    if swapped is not None:
        return swapped(pose, joints, chains[:, joints])
    return golden(swapped_poses(pose, joints, chains[:, joints]))


def _lowest(energies: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` lowest energies (NaN last), lowest first."""
    order = np.argsort(np.where(np.isnan(energies), np.inf, energies), kind="stable")
    return order[:k]
