"""Fit the hand model to the labels of real data sets and gather the fits in a pose bank.

This is ``handsearch data fit-poses``: each source's labels (any ``--data`` spec with
labels) get their own calibrated skeleton and a least-squares fit per frame
(:mod:`handsearch.hand.fitting`), optionally polished by a registered optimizer
(:func:`optimizer_refiner`); the fits become one :class:`~handsearch.data.pose_bank.PoseBank`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from handsearch.data.pose_bank import PoseBank
from handsearch.data.sources import open_labels
from handsearch.hand.fitting import PARAM_SCALE, calibrate_skeleton, fit_labels
from handsearch.optimizers import Problem, make, minimize

__all__ = ["fit_bank", "optimizer_refiner"]


def optimizer_refiner(
    name: str, *, budget: int = 300, seed: int = 0
) -> Callable[[np.ndarray, Callable[[np.ndarray], np.ndarray], Any], np.ndarray]:
    """A ``refine`` for :func:`fit_labels` that runs a registered optimizer from the LSQ fit.

    The optimizer (``handsearch.optimizers``) starts from the least-squares solution
    and 15 points around it (1 % of the parameter scale), with ``budget`` evaluations.
    """
    make(name)  # fail now, with the registry's message, if the name is unknown
    rng = np.random.default_rng(seed)
    scale = PARAM_SCALE * 0.05

    def refine(
        x: np.ndarray, energy: Callable[[np.ndarray], np.ndarray], bounds: Any
    ) -> np.ndarray:
        lo, hi = bounds
        initial = np.clip(x + 0.2 * scale * rng.standard_normal((16, x.size)), lo, hi)
        initial[0] = x
        problem = Problem(energy=energy, initial=initial, scale=scale, lower=lo, upper=hi)
        return minimize(name, problem, budget, rng).x

    return refine


def fit_bank(
    specs: Sequence[str],
    *,
    max_frames: int | None = None,
    every: int = 1,
    progress: Callable[[int], None] | None = None,
    on_total: Callable[[int], None] | None = None,
    refine: Callable[..., np.ndarray] | None = None,
) -> tuple[PoseBank, dict[str, Any]]:
    """Fit the model to the labels of each spec and gather the fits in one bank.

    Each source is fitted on every ``every``-th frame, or evenly subsampled to at most
    ``max_frames``. Returns the bank and a report per source (frames, residuals per
    joint, scale, time, skeleton), which is also stored in the bank's ``meta``.
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    plan = []
    for spec in specs:
        labels = open_labels(spec)
        step = every
        if max_frames is not None:
            step = max(step, math.ceil(len(labels) / max_frames))
        plan.append((spec, labels, np.arange(0, len(labels), step)))
    if on_total:
        on_total(int(sum(len(idx) for _, _, idx in plan)))
    banks, report = [], {}
    for spec, labels, idx in plan:
        skeleton = calibrate_skeleton(labels.xyz, labels.joint_map)
        start = time.perf_counter()
        fit = fit_labels(
            labels.xyz[idx], labels.joint_map, skeleton=skeleton, progress=progress, refine=refine
        )
        seconds = time.perf_counter() - start
        key = labels.dataset
        while key in report:
            key += "+"
        banks.append(PoseBank.from_fit(fit, key, idx))
        per_joint = np.nanmean(fit.per_joint[:, labels.joint_map.mapped], axis=0)
        report[key] = {
            "spec": str(spec),
            "frames": len(labels),
            "fitted": len(idx),
            "step": int(idx[1] - idx[0]) if len(idx) > 1 else 1,
            "mean_residual_mm": float(fit.residual.mean()),
            "median_residual_mm": float(np.median(fit.residual)),
            "p95_residual_mm": float(np.percentile(fit.residual, 95)),
            "per_joint_mm": {
                labels.joint_map.names[k]: float(e)
                for k, e in zip(labels.joint_map.dataset_ids, per_joint)
            },
            "mean_scale": float(fit.scale.mean()),
            "mirrored": labels.joint_map.mirrored,
            "seconds": seconds,
            "skeleton": [float(v) for v in skeleton.to_vector()],
        }
    meta = {"made_by": "handsearch data fit-poses", "report": report}
    return PoseBank.concatenate(banks, meta=meta), report
