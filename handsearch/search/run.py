"""A run as ``handsearch run`` does it: frames in, HSO estimates, metrics and files out.

Writes ``OUT/metrics.json`` (a contract scripts read: ``mean_error_mm``,
``per_layer_mm`` (4), ``per_joint_mm`` (21), ``within_mm`` (threshold mm → fraction
of joints), ``fps``, ``frames``, ``variant``, ``config``, plus the success curves),
``OUT/predictions_uvd.txt`` (one frame per line, 21 joints as ``u v d`` in the
frames' camera; for a real data set, its own published joints and format) and
``OUT/success.png``. The built-in default data is ``synthetic:third:test``
(:mod:`handsearch.data.builtin`; the shipped models were trained on other frames).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.data.frame import Frame
from handsearch.data.predictions import write_predictions, write_uvd
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.skeleton import JOINT_NAMES, LAYERS, NUM_JOINTS
from handsearch.metrics import success_curves
from handsearch.report.curves import plot_success_curves
from handsearch.report.frames import save_figure
from handsearch.search.hso import HSO, Estimate
from handsearch.search.variants import Variant

__all__ = [
    "run_pipeline",
    "summarize_run",
    "write_outputs",
]

WITHIN_MM = (10, 20, 30, 40)


def run_pipeline(
    pipeline: HSO,
    frames: Sequence[Frame],
    count: int,
    *,
    seed: int = 0,
    batch: int = 4,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[Estimate], float]:
    """Estimates for the first ``count`` frames and the wall time they took (s)."""
    rng = np.random.default_rng(seed)
    estimates: list[Estimate] = []
    started = time.perf_counter()
    for start in range(0, count, batch):
        chunk = [frames[i] for i in range(start, min(count, start + batch))]
        estimates.extend(pipeline.estimate(chunk, rng))
        if progress:
            progress(len(chunk))
    return estimates, time.perf_counter() - started


def _errors(frames: Sequence[Frame], estimates: list[Estimate]) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint errors ``(N, 21)`` mm and which joints are labelled in every frame ``(21,)``."""
    truth = np.stack([frames[i].joints for i in range(len(estimates))]).astype(np.float64)
    errors = np.linalg.norm(np.stack([e.pose for e in estimates]) - truth, axis=-1)
    labelled = np.ones(NUM_JOINTS, dtype=bool)
    for i in range(len(estimates)):
        labelled &= np.asarray(frames[i].meta.get("labelled", labelled), dtype=bool)
    return errors, labelled


def summarize_run(
    frames: Sequence[Frame], estimates: list[Estimate], seconds: float, variant: Variant,
    config: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """The ``metrics.json`` contract of a run (errors over the joints labelled in every frame)."""
    errors, labelled = _errors(frames, estimates)
    scored = errors[:, labelled]
    per_joint = [float(e) if ok else None for e, ok in zip(errors.mean(axis=0), labelled)]
    layers = [float(errors[:, [j for j in ids if labelled[j]]].mean())
              if any(labelled[j] for j in ids) else None for ids in LAYERS]  # fmt: skip
    timing = {k: 1000 * float(np.mean([e.seconds[k] for e in estimates]))
              for k in estimates[0].seconds}  # fmt: skip
    return {
        "mean_error_mm": float(scored.mean()),
        "per_layer_mm": layers,
        "per_joint_mm": per_joint,
        "joint_names": list(JOINT_NAMES),
        "within_mm": {str(t): float((scored <= t).mean()) for t in WITHIN_MM},
        "fps": len(estimates) / seconds,
        "ms_per_frame": 1000 * seconds / len(estimates),
        "ms_per_frame_by_stage": timing,
        "frames": len(estimates),
        "variant": variant.name,
        "config": config,
        "success": success_curves(scored).as_dict(),
    }


def write_outputs(
    out: Path, metrics: dict[str, Any], frames: Sequence[Frame], estimates: list[Estimate],
    dataset: str | None,
) -> None:  # fmt: skip
    """``metrics.json``, ``predictions_uvd.txt`` and ``success.png`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "metrics.json", (json.dumps(metrics, indent=2) + "\n").encode())
    poses = np.stack([e.pose for e in estimates])
    if dataset in ("icvl", "nyu", "msra", "bighand"):
        write_predictions(out / "predictions_uvd.txt", poses, dataset)
    else:
        uvd = np.stack([frames[i].camera.xyz_to_uvd(p) for i, p in enumerate(poses)])
        write_uvd(out / "predictions_uvd.txt", uvd)
    errors, labelled = _errors(frames, estimates)
    curves = success_curves(errors[:, labelled])
    title = f"{metrics['variant']}: {metrics['frames']} frames"
    fig = plot_success_curves([(metrics["variant"], curves)], title=title)
    save_figure(fig, out / "success.png")
