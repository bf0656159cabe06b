"""Errors and success curves: per-joint 3D error, means per joint and layer, three success rates.

The three success rates of the hand-pose literature, as curves over a threshold D
(mm): the proportion of joints within D of the truth, the proportion of frames whose
*mean* joint error is within D, and the proportion of frames whose *worst* joint
error is within D (the strictest, Taylor et al. 2012). Errors are Euclidean
distances in mm between predicted and true joints, over whatever joints the two
share (our 21, or a data set's own).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_THRESHOLDS_MM",
    "LAYER_NAMES",
    "SuccessCurves",
    "joint_errors",
    "layer_errors",
    "success_curves",
    "summarize",
]

#: Thresholds of the success curves: 0 to 80 mm in 1 mm steps.
DEFAULT_THRESHOLDS_MM = np.arange(0.0, 81.0, 1.0)
LAYER_NAMES = ("L0 palm", "L1 PIP", "L2 DIP", "L3 tip")


def joint_errors(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-joint 3D errors ``(N, J)`` mm of predictions and truth ``(N, J, 3)``."""
    predicted = np.asarray(predicted, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if predicted.shape != truth.shape or predicted.ndim != 3 or predicted.shape[2] != 3:
        raise ValueError(
            f"predictions {predicted.shape} and truth {truth.shape} must both be (N, J, 3)"
        )
    if not (np.all(np.isfinite(predicted)) and np.all(np.isfinite(truth))):
        raise ValueError("predictions or truth contain NaN or inf")
    return np.linalg.norm(predicted - truth, axis=-1)


@dataclass(frozen=True)
class SuccessCurves:
    """The three success rates ``(T,)`` at each threshold ``(T,)`` mm."""

    thresholds: np.ndarray
    joints: np.ndarray
    frames_mean: np.ndarray
    frames_max: np.ndarray

    def as_dict(self) -> dict[str, list[float]]:
        """JSON-ready lists."""
        return {
            "thresholds_mm": [float(t) for t in self.thresholds],
            "joints_within": [float(v) for v in self.joints],
            "frames_mean_within": [float(v) for v in self.frames_mean],
            "frames_max_within": [float(v) for v in self.frames_max],
        }


def success_curves(errors: np.ndarray, thresholds: np.ndarray | None = None) -> SuccessCurves:
    """Success rates of per-joint errors ``(N, J)`` over ``thresholds`` (default 0..80 mm)."""
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim != 2 or errors.size == 0:
        raise ValueError(f"errors must be a non-empty (N, J) array, got shape {errors.shape}")
    t = DEFAULT_THRESHOLDS_MM if thresholds is None else np.asarray(thresholds, dtype=np.float64)
    within = errors[None] <= t[:, None, None]  # (T, N, J)
    return SuccessCurves(
        thresholds=t,
        joints=within.mean(axis=(1, 2)),
        frames_mean=(errors.mean(axis=1)[None] <= t[:, None]).mean(axis=1),
        frames_max=(errors.max(axis=1)[None] <= t[:, None]).mean(axis=1),
    )


def layer_errors(errors: np.ndarray, layers: Sequence[int]) -> dict[str, float | None]:
    """Mean error per hierarchy layer, given each joint's layer (None for a layer with no joint)."""
    errors = np.asarray(errors, dtype=np.float64)
    layers = np.asarray(layers)
    if layers.shape != (errors.shape[1],):
        raise ValueError(f"{errors.shape[1]} joints but {layers.shape} layer ids")
    return {
        name: (float(errors[:, layers == k].mean()) if np.any(layers == k) else None)
        for k, name in enumerate(LAYER_NAMES)
    }


def summarize(
    errors: np.ndarray,
    *,
    joint_names: Sequence[str] | None = None,
    layers: Sequence[int] | None = None,
    thresholds: np.ndarray | None = None,
) -> dict[str, Any]:
    """The JSON-ready summary of errors ``(N, J)``: means, per joint, per layer, curves."""
    errors = np.asarray(errors, dtype=np.float64)
    curves = success_curves(errors, thresholds)
    names = (
        list(joint_names) if joint_names is not None else [str(j) for j in range(errors.shape[1])]
    )
    if len(names) != errors.shape[1]:
        raise ValueError(f"{errors.shape[1]} joints but {len(names)} joint names")
    out: dict[str, Any] = {
        "frames": int(errors.shape[0]),
        "joints": int(errors.shape[1]),
        "mean_mm": float(errors.mean()),
        "median_mm": float(np.median(errors)),
        "frame_max_mean_mm": float(errors.max(axis=1).mean()),
        "per_joint_mm": {n: float(e) for n, e in zip(names, errors.mean(axis=0))},
    }
    if layers is not None:
        out["per_layer_mm"] = layer_errors(errors, layers)
    out["success"] = curves.as_dict()
    return out
