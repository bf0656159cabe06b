"""Evaluate prediction files in a data set's published format against its ground truth.

This is ``handsearch eval``: both files in the community's uvd text format, converted
to xyz with the data set's own intrinsics, then the errors and success curves of
:mod:`handsearch.metrics.joints`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.data.predictions import format_for, read_uvd
from handsearch.metrics.joints import SuccessCurves, joint_errors, success_curves, summarize

__all__ = ["evaluate_files"]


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
