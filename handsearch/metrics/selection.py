"""Proposals or selection? How far the chosen pose is from the best the chains hold.

HSO ends with N full-pose chains per frame and one answer. On labelled frames
:func:`selection_gap` says where a variant's error comes from (issue 17), as mean
joint errors in mm over the frames:

* ``answer`` — the pose returned (after recombination, if any);
* ``pick`` — the chain of lowest golden energy (the thesis' answer);
* ``best_chain`` — the chain closest to the truth (an oracle pick);
* ``median_chain`` — the median over chains of their error (a random pick);
* ``best_fingers`` — the pick's palm (wrist and MCPs) with each finger's PIP, DIP and
  tip taken from the chain closest to the truth on that finger (an oracle
  recombination);
* ``best_joints`` — every joint from the chain closest to it (what the chains hold).

A small gap between ``pick`` and ``best_chain`` means the proposals limit the
variant; a large one, the selection.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from handsearch.hand.skeleton import FINGERS

__all__ = ["SELECTION_KEYS", "selection_gap"]

#: The keys of :func:`selection_gap`'s result, in its order.
SELECTION_KEYS = ("answer", "pick", "best_chain", "median_chain", "best_fingers", "best_joints")


def selection_gap(
    chains: Sequence[np.ndarray],
    picks: Sequence[int],
    answers: Sequence[np.ndarray],
    truths: Sequence[np.ndarray],
    labelled: np.ndarray | None = None,
) -> dict[str, float]:
    """The errors above (mm) for frames with chains ``(N, 21, 3)`` each and truths ``(21, 3)``.

    ``labelled`` ``(21,)`` limits every mean to the joints labelled in all frames.
    """
    mask = np.ones(21, dtype=bool) if labelled is None else np.asarray(labelled, dtype=bool)
    rows: dict[str, list[float]] = {k: [] for k in SELECTION_KEYS}
    for poses, pick, answer, truth in zip(chains, picks, answers, truths):
        err = np.linalg.norm(np.asarray(poses) - truth, axis=-1)  # (N, 21)
        per_chain = err[:, mask].mean(axis=1)
        fingers = err[int(pick)].copy()
        for finger in FINGERS:
            joints = list(finger[1:])
            fingers[joints] = err[int(np.argmin(err[:, joints].mean(axis=1))), joints]
        rows["answer"].append(float(np.linalg.norm(answer - truth, axis=-1)[mask].mean()))
        rows["pick"].append(float(per_chain[int(pick)]))
        rows["best_chain"].append(float(per_chain.min()))
        rows["median_chain"].append(float(np.median(per_chain)))
        rows["best_fingers"].append(float(fingers[mask].mean()))
        rows["best_joints"].append(float(err.min(axis=0)[mask].mean()))
    return {k: float(np.mean(v)) for k, v in rows.items()}
