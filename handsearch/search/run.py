"""A run as ``handsearch run`` does it: frames in, HSO estimates, metrics and files out.

Writes ``OUT/metrics.json`` (a contract scripts read: ``mean_error_mm``,
``per_layer_mm`` (4), ``per_joint_mm`` (21), ``within_mm`` (threshold mm → fraction
of joints), ``fps`` (the steady state, after the first batch), ``warmup_s`` (the
first batch, with Numba's compilation), ``frames`` (estimated), ``skipped_frames``
(indices of frames without a hand), ``variant``, ``config``, plus the success
curves), ``OUT/predictions_uvd.txt`` (one frame per line, 21 joints as ``u v d`` in
the frames' camera — for a real data set, its own published joints and format; a
skipped frame's line is all ``nan``) and ``OUT/success.png``. The built-in default
data is ``synthetic:third:test`` (:mod:`handsearch.data.builtin`; the shipped models
were trained on other frames).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.data.frame import Frame
from handsearch.data.predictions import predictions_to_uvd
from handsearch.data.shards import atomic_write_bytes
from handsearch.energy.observation import hand_problem
from handsearch.hand.skeleton import JOINT_NAMES, LAYERS, NUM_JOINTS
from handsearch.localize.blob import NoHandError
from handsearch.localize.centers import DepthCenters
from handsearch.metrics import joint_errors, success_curves
from handsearch.metrics.selection import selection_gap
from handsearch.report.curves import plot_success_curves
from handsearch.report.frames import save_figure
from handsearch.scale import Backend, LocalBackend, Shared
from handsearch.search.hso import HSO, Estimate
from handsearch.search.variants import Variant, build

__all__ = [
    "PipelineRun",
    "estimate_batch",
    "run_pipeline",
    "summarize_run",
    "write_outputs",
]

WITHIN_MM = (10, 20, 30, 40)


@dataclass
class PipelineRun:
    """What :func:`run_pipeline` did: one estimate per frame, skips, and its timing.

    ``estimates[i]`` is None where frame ``i`` was skipped (``skipped[i]`` says why);
    ``seconds`` is the wall time of the whole run, ``first_batch_seconds`` that of the
    first pipeline call (``first_batch_frames`` frames), which includes Numba's
    compilation and torch's warm-up in a fresh process.
    """

    estimates: list[Estimate | None]
    skipped: dict[int, str]
    seconds: float
    first_batch_seconds: float
    first_batch_frames: int

    @property
    def estimated(self) -> list[Estimate]:
        """The estimates of the frames that were not skipped."""
        return [e for e in self.estimates if e is not None]

    @property
    def steady(self) -> bool:
        """Whether more than one batch ran, so that the steady-state speed is known."""
        return len(self.estimated) > self.first_batch_frames

    @property
    def fps(self) -> float:
        """Frames per second after the first batch (of the whole run if only one ran)."""
        if self.steady:
            rest = self.seconds - self.first_batch_seconds
            return (len(self.estimated) - self.first_batch_frames) / max(rest, 1e-9)
        return len(self.estimated) / max(self.seconds, 1e-9)


def _no_hand(pipeline: HSO, frame: Frame, index: int) -> str | None:
    """Why a frame is skipped (no hand at the depth-only crop nor at the pipeline's centre).

    The depth-only crop can land on a surface nearer than the hand (a tilted table);
    a learned or given centre that finds the hand there keeps the frame.
    """
    reason = hand_problem(frame)
    if reason is None or type(pipeline.center) is DepthCenters or not frame.has_hand:
        return reason
    try:
        pipeline.center.centers([frame], [index])
    except NoHandError as exc:
        return f"{reason}; at the {pipeline.center.name} centre: {exc}"
    return None


#: Pipelines built in this process, by their recipe (see :func:`_pipeline_of`).
_PIPELINES: dict[str, HSO] = {}


def _recipe_key(recipe: dict[str, Any]) -> str:
    return json.dumps(recipe, sort_keys=True, default=str)


def _pipeline_of(recipe: dict[str, Any]) -> HSO:
    """The pipeline ``build(**recipe)`` makes, built once per process and recipe."""
    key = _recipe_key(recipe)
    if key not in _PIPELINES:
        _PIPELINES.clear()  # one pipeline per worker: a run has one recipe
        _PIPELINES[key] = build(**recipe)[0]
    return _PIPELINES[key]


def estimate_batch(
    pipeline: HSO, frames: Sequence[Frame], indices: Sequence[int], seed: int
) -> list[Estimate]:
    """The estimates of one batch of frames (``indices``: their places in the data).

    The batch draws from a generator seeded with ``[seed, indices[0]]``, so a frame's
    estimate depends on its batch alone, not on where or after what the batch ran.
    """
    rng = np.random.default_rng([seed, int(indices[0])])
    return pipeline.estimate([frames[i] for i in indices], rng, indices=list(indices))


def _estimate_task(recipe: dict[str, Any], frames: Shared, indices: list[int],
                   seed: int) -> list[Estimate]:  # fmt: skip
    """One backend task: a batch of frames through the recipe's pipeline."""
    return estimate_batch(_pipeline_of(recipe), frames.get(), indices, seed)


def run_pipeline(
    pipeline: HSO,
    frames: Sequence[Frame],
    count: int,
    *,
    seed: int = 0,
    batch: int = 4,
    progress: Callable[[int], None] | None = None,
    on_skip: Callable[[int, str], None] | None = None,
    backend: Backend | None = None,
    recipe: dict[str, Any] | None = None,
    frames_loader: Callable[[], Sequence[Frame]] | None = None,
) -> PipelineRun:
    """Estimates for the first ``count`` frames, skipping those without a hand.

    A frame in which :func:`~handsearch.energy.observation.hand_problem` finds no hand
    at the depth-only crop, and the pipeline's centre source none at its centre either,
    is not estimated: ``on_skip(index, reason)`` is told at once and its estimate is
    None. The others go through the pipeline ``batch`` at a time; each batch draws
    from its own generator (:func:`estimate_batch`) and tells the pipeline its frames'
    indices (for centres read from a file), so the numbers do not depend on where the
    batches run.

    With a ``backend`` the batches are its tasks: each worker process builds the
    pipeline once from ``recipe`` (:func:`~handsearch.search.variants.build`'s
    keyword arguments, with ``center`` as a name) and gets the frames through the
    backend once (``frames_loader`` makes them again in a local worker process). The
    driver's own process uses ``pipeline``. Without one, everything runs here.
    """
    skipped: dict[int, str] = {}
    batches: list[list[int]] = []
    pending: list[int] = []
    for index in range(count):
        reason = _no_hand(pipeline, frames[index], index)
        if reason is not None:
            skipped[index] = reason
            if on_skip:
                on_skip(index, reason)
            if progress:
                progress(1)
            continue
        pending.append(index)
        if len(pending) == batch:
            batches.append(pending)
            pending = []
    if pending:
        batches.append(pending)
    if backend is not None and (recipe is None or frames_loader is None):
        raise ValueError(
            "run_pipeline: a backend needs the recipe and the frames' loader its workers build from"
        )
    if backend is None or recipe is None or frames_loader is None:
        backend, recipe = LocalBackend(1), {}
        tasks = [(pipeline, frames, indices, seed) for indices in batches]
        fn: Callable[..., list[Estimate]] = estimate_batch
    else:
        _PIPELINES.clear()
        _PIPELINES[_recipe_key(recipe)] = pipeline  # in-process tasks reuse the driver's
        shared = backend.share(frames, f"run-frames:{id(frames)}:{count}", frames_loader)
        tasks = [(recipe, shared, indices, seed) for indices in batches]
        fn = _estimate_task
    estimates: list[Estimate | None] = [None] * count
    first: tuple[float, int] | None = None
    started = time.perf_counter()
    for k, result in backend.map(fn, tasks):
        for i, estimate in zip(batches[k], result):
            estimates[i] = estimate
        if first is None:
            first = (time.perf_counter() - started, len(result))
        if progress:
            progress(len(result))
    seconds = time.perf_counter() - started
    first_seconds, first_frames = first or (seconds, 0)
    return PipelineRun(estimates, skipped, seconds, first_seconds, first_frames)


def _errors(
    frames: Sequence[Frame], estimates: Sequence[Estimate | None]
) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint errors ``(n, 21)`` mm of the estimated frames, and which joints are
    labelled in every one of them ``(21,)``; None estimates (skipped frames) are left out."""
    index = [i for i, e in enumerate(estimates) if e is not None]
    truth = np.stack([frames[i].joints for i in index]).astype(np.float64)
    errors = joint_errors(np.stack([estimates[i].pose for i in index]), truth)
    labelled = np.ones(NUM_JOINTS, dtype=bool)
    for i in index:
        labelled &= np.asarray(frames[i].meta.get("labelled", labelled), dtype=bool)
    return errors, labelled


def summarize_run(
    frames: Sequence[Frame], estimates: Sequence[Estimate | None], seconds: float,
    variant: Variant, config: dict[str, Any], *, fps: float | None = None,
    warmup_s: float | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The ``metrics.json`` contract of a run (errors over the joints labelled in every frame).

    ``estimates[i]`` belongs to frame ``i``; None marks a skipped frame, listed in
    ``skipped_frames`` and left out of every error. ``fps`` defaults to the estimated
    frames over ``seconds``; ``warmup_s`` (the first batch's time) is recorded if given.
    """
    done = [e for e in estimates if e is not None]
    if not done:
        raise ValueError("no frame was estimated: every frame was skipped")
    errors, labelled = _errors(frames, estimates)
    scored = errors[:, labelled]
    per_joint = [float(e) if ok else None for e, ok in zip(errors.mean(axis=0), labelled)]
    layers = [float(errors[:, [j for j in ids if labelled[j]]].mean())
              if any(labelled[j] for j in ids) else None for ids in LAYERS]  # fmt: skip
    timing = {k: 1000 * float(np.mean([e.seconds[k] for e in done])) for k in done[0].seconds}
    fps = len(done) / seconds if fps is None else fps
    metrics = {
        "mean_error_mm": float(scored.mean()),
        "per_layer_mm": layers,
        "per_joint_mm": per_joint,
        "joint_names": list(JOINT_NAMES),
        "within_mm": {str(t): float((scored <= t).mean()) for t in WITHIN_MM},
        "fps": fps,
        "ms_per_frame": 1000 / fps,
        "ms_per_frame_by_stage": timing,
        "frames": len(done),
        "skipped_frames": [i for i, e in enumerate(estimates) if e is None],
        "variant": variant.name,
        "config": config,
        "success": success_curves(scored).as_dict(),
    }
    if warmup_s is not None:
        metrics["warmup_s"] = warmup_s
    cubes = np.array([e.crop_scale for e in done])  # the crop cube sized for the hand
    metrics["crop_scale"] = {"resized_frames": int(np.count_nonzero(cubes != 1.0)),
                             "min": float(cubes.min()), "max": float(cubes.max())}  # fmt: skip
    if all(e.chains.shape[0] > 1 for e in done):  # the gap between the pick and the chains
        index = [i for i, e in enumerate(estimates) if e is not None]
        metrics["selection_mm"] = selection_gap(
            [e.chains for e in done], [e.best for e in done], [e.pose for e in done],
            [np.asarray(frames[i].joints, dtype=np.float64) for i in index], labelled,
        )  # fmt: skip
        scales = np.array([e.thickness for e in done])  # the golden energy's sphere thickness
        metrics["thickness_scale"] = {"mean": float(scales.mean()), "min": float(scales.min()),
                                      "max": float(scales.max())}  # fmt: skip
    return metrics


def write_outputs(
    out: Path, metrics: dict[str, Any], frames: Sequence[Frame],
    estimates: Sequence[Estimate | None], dataset: str | None,
) -> None:  # fmt: skip
    """``metrics.json``, ``predictions_uvd.txt`` and ``success.png`` into ``out``.

    ``predictions_uvd.txt`` has one line per frame; a skipped frame's (None estimate)
    is all ``nan``.
    """
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "metrics.json", (json.dumps(metrics, indent=2) + "\n").encode())
    index = [i for i, e in enumerate(estimates) if e is not None]
    poses = np.stack([estimates[i].pose for i in index])
    if dataset in ("icvl", "nyu", "msra", "bighand"):
        uvd = predictions_to_uvd(poses, dataset)
    else:
        uvd = np.stack([frames[i].camera.xyz_to_uvd(p) for i, p in zip(index, poses)])
    lines = np.full((len(estimates), *uvd.shape[1:]), np.nan)
    lines[index] = uvd
    _write_uvd_lines(out / "predictions_uvd.txt", lines)
    errors, labelled = _errors(frames, estimates)
    curves = success_curves(errors[:, labelled])
    title = f"{metrics['variant']}: {metrics['frames']} frames"
    fig = plot_success_curves([(metrics["variant"], curves)], title=title)
    save_figure(fig, out / "success.png")


def _write_uvd_lines(path: Path, uvd: np.ndarray, decimals: int = 3) -> None:
    """Like :func:`~handsearch.data.predictions.write_uvd`, but a frame without an
    estimate (a NaN row) is written as ``nan`` values rather than refused."""
    rows = uvd.reshape(len(uvd), -1)
    lines = [" ".join(f"{v:.{decimals}f}" for v in row) for row in rows]
    atomic_write_bytes(path, ("\n".join(lines) + "\n" if lines else "").encode())
