"""Errors and success curves: per-joint 3D error, means per joint and layer, three success rates.

The three success rates of the hand-pose literature, as curves over a threshold D
(mm): the proportion of joints within D of the truth, the proportion of frames whose
*mean* joint error is within D, and the proportion of frames whose *worst* joint
error is within D (the strictest, Taylor et al. 2012). Errors are Euclidean
distances in mm between predicted and true joints, over whatever joints the two
share (our 21, or a data set's own).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_THRESHOLDS_MM",
    "SuccessCurves",
    "evaluate_files",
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


def _finite_rows(values: np.ndarray, path: str | os.PathLike[str], what: str) -> np.ndarray:
    """``values (N, ...)`` of a file of one frame per line, refusing the first non-finite line.

    Finite uvd can still overflow on the way to xyz or to an error (1e200 squared), so
    the converted values are checked, and the message names the file and the line.
    """
    bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
    if bad.any():
        line = int(np.flatnonzero(bad)[0]) + 1
        raise ValueError(
            f"{path} line {line}: the {what} of this frame is not finite (values too large)"
        )
    return values


def _check_finite(value: Any, where: str) -> None:
    """Refuse a result holding NaN or inf anywhere (JSON has no such numbers)."""
    if isinstance(value, dict):
        for key, item in value.items():
            _check_finite(item, f"{where} {key}")
    elif isinstance(value, list):
        for item in value:
            _check_finite(item, where)
    elif isinstance(value, float) and not np.isfinite(value):
        raise ValueError(f"{where} is {value} (values too large)")


def evaluate_files(
    dataset: str,
    ground_truth: str | os.PathLike[str],
    predictions: Sequence[str | os.PathLike[str]],
    names: Sequence[str] | None = None,
    *,
    thresholds: np.ndarray | None = None,
) -> tuple[dict[str, Any], list[tuple[str, SuccessCurves]]]:
    """Evaluate prediction files against a ground-truth file, all in ``dataset``'s uvd format.

    uvd goes to xyz with the data set's own published intrinsics (NYU: fy < 0), so
    published predictions reproduce their published mean errors. Returns the
    JSON-ready result (per prediction: :func:`summarize`) and the success curves.
    """
    from handsearch.data.predictions import format_for, read_uvd

    fmt = format_for(dataset)
    names = list(names) if names is not None else [Path(p).stem for p in predictions]
    if len(names) != len(predictions):
        raise ValueError(f"{len(predictions)} prediction files but {len(names)} names")
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused just below
        truth = _finite_rows(
            fmt.uvd_to_xyz(read_uvd(ground_truth, fmt.joints)), ground_truth, "xyz"
        )
    entries, curves = [], []
    for path, name in zip(predictions, names):
        predicted = read_uvd(path, fmt.joints, what="prediction file")
        if len(predicted) != len(truth):
            raise ValueError(
                f"{path}: {len(predicted)} frames, but the ground truth {ground_truth} has "
                f"{len(truth)}"
            )
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused just below
            xyz = _finite_rows(fmt.uvd_to_xyz(predicted), path, "xyz")
            errors = _finite_rows(joint_errors(xyz, truth), path, "error")
        summary = summarize(
            errors,
            joint_names=fmt.joint_map.names,
            layers=fmt.joint_map.layers,
            thresholds=thresholds,
        )
        _check_finite(summary, f"{path}: the summary")
        entries.append({"name": name, "file": str(path), **summary})
        curves.append((name, success_curves(errors, thresholds)))
    fx, fy, cx, cy = fmt.intrinsics
    result = {
        "dataset": fmt.dataset,
        "ground_truth": str(ground_truth),
        "frames": len(truth),
        "joints": fmt.joints,
        "joint_names": list(fmt.joint_map.names),
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "predictions": entries,
    }
    return result, curves
