"""Finger-wise recombination of HSO's chains: the chains hold the answer, one pick does not.

HSO keeps N full-pose chains per frame and the golden energy picks one; a chain rarely
has all five fingers right, while the chains together hold almost every joint to a
few millimetres (issue 17). :func:`recombine` starts from the golden pick and, for
each finger in turn, tries that finger's chain (MCP, PIP, DIP, tip) from every chain
in place of the current one, keeping the candidate whose whole pose has the lowest
golden energy — the greedy form. Passes repeat the round over the five fingers until
none changes or ``passes`` are done. The current pose is always among the candidates,
so the golden energy of the result is never higher than the pick's. Cost: up to
``passes × 5 × N`` golden evaluations per frame, one call of N per finger.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from handsearch.hand.skeleton import FINGERS

__all__ = ["SELECTIONS", "recombine"]

#: How HSO chooses its answer among the chains (``HSO(select=...)``).
SELECTIONS: tuple[str, ...] = ("golden", "recombine")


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
    chains = np.asarray(chains, dtype=np.float64)
    if chains.ndim != 3 or chains.shape[1:] != (21, 3):
        raise ValueError(f"chains must have shape (N, 21, 3), got {chains.shape}")
    if not 0 <= start < len(chains):
        raise ValueError(f"start chain {start} out of range for {len(chains)} chains")
    if passes < 1:
        raise ValueError(f"passes must be >= 1, got {passes}")
    pose = chains[start].copy()
    energy = float(energies[start]) if energies is not None else float(golden(pose[None])[0])
    for _ in range(passes):
        changed = False
        for finger in FINGERS:
            joints = list(finger)
            candidates = np.repeat(pose[None], len(chains), axis=0)
            candidates[:, joints] = chains[:, joints]
            scores = golden(candidates)
            best = int(np.argmin(scores))
            if scores[best] < energy:
                pose, energy, changed = candidates[best], float(scores[best]), True
        if not changed:
            break
    return pose, energy
