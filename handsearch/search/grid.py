"""The Chapter 5 grid: every variant (and an M × N sweep) on the same frames, resumable.

A *cell* is one pipeline configuration — a named variant of Table 5.1 at its N and
M, or a sweep point ``HS_CO_N@N10,M30`` of Figs. 5.9/5.10. Each finished cell is
written to ``OUT/cells/<key>.json`` (its metrics and configuration) and
``OUT/cells/<key>.npz`` (per-frame joint errors and times), atomically; a rerun with
the same data, frames and seed skips it, so an interrupted grid continues where it
stopped. A cell's frames are split into tasks of ``BATCH`` frames that run on a
backend (:mod:`handsearch.scale`: ``jobs`` local processes with ``cores / jobs``
threads each, or Ray); the driver writes the cells. Every batch of frames draws from
its own seeded generator, so results do not depend on the backend or on ``jobs``.

``models`` maps a regressor's name to another model file than its shipped one (the
egocentric twins of Chapter 4's five, say): every variant of that regressor loads it,
and the file's digest joins the cells' configuration.

``ms_per_frame`` is the time one worker spends on a frame (batch time over its
frames); ``fps`` is the grid's throughput over all workers.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.data.builtin import SyntheticSource, source_digest
from handsearch.data.shards import atomic_write_bytes
from handsearch.data.sources import load_frames, open_source
from handsearch.energy.observation import NEAR_MODES
from handsearch.localize.centers import resolve_center
from handsearch.localize.hand_size import CROP_SCALES, SCALE_BAND, SCALE_LIMITS
from handsearch.localize.refiner import DEFAULT_LOCALIZER
from handsearch.localize.restarts import RESTART_RECIPE
from handsearch.metrics import joint_errors
from handsearch.metrics.selection import SELECTION_KEYS, selection_gap
from handsearch.names import DEFAULT_CENTER
from handsearch.optimizers.registry import describe
from handsearch.regressors.zoo import MODEL_DIR, REGRESSORS, default_model_path, model_file_kind
from handsearch.safe_load import load_npz
from handsearch.scale import Backend, LocalBackend, Shared
from handsearch.search.hso import SEARCH_SILVER, SELECTION_GOLDEN, Estimate
from handsearch.search.recombine import RECOMBINE_AVERAGE
from handsearch.search.run import summarize_run
from handsearch.search.variants import VARIANTS, build

__all__ = [
    "SWEEP_M",
    "SWEEP_N",
    "Cell",
    "GridResult",
    "grid_cells",
    "grid_models",
    "load_cell",
    "run_cell",
    "run_grid",
]

#: The sweep of Figs. 5.9/5.10: naive HSO with each regressor at every M × N.
SWEEP_VARIANTS = ("HS_FO_N", "HS_CO_N")
SWEEP_M = (1, 30, 150)
SWEEP_N = (1, 3, 10, 30, 100)
BATCH = 4  # frames per pipeline call, and the unit of seeding
#: Model files that replace regressors' shipped ones: ``((regressor, path), ...)``,
#: sorted (hashable and picklable, so it keys a worker's pipeline and reaches Ray).
Models = tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Cell:
    """One configuration of the grid: a variant at N chains and M samples."""

    variant: str
    chains: int = 100
    samples: int = 150
    sweep: bool = False

    @property
    def key(self) -> str:
        """File-safe name: the variant, plus ``@N..,M..`` for sweep points."""
        return f"{self.variant}@N{self.chains},M{self.samples}" if self.sweep else self.variant


def grid_cells(
    variants: Sequence[str] | None = None,
    *,
    chains: int = 100,
    samples: int = 150,
    sweep: bool = True,
    sweep_m: Sequence[int] = SWEEP_M,
    sweep_n: Sequence[int] = SWEEP_N,
) -> list[Cell]:
    """The cells of a grid: each variant at (N, M), then the sweep points (if ``sweep``)."""
    names = list(VARIANTS) if variants is None else list(variants)
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown variant {unknown[0]!r}; known variants: {', '.join(VARIANTS)}")
    cells = [Cell(v, VARIANTS[v].chains or chains, samples) for v in names]
    if sweep:
        cells += [Cell(v, n, m, sweep=True) for v in SWEEP_VARIANTS for m in sweep_m
                  for n in sweep_n]  # fmt: skip
    return cells


@dataclass
class GridResult:
    """A finished cell: its metrics (the ``metrics.json`` contract) and per-frame arrays."""

    cell: Cell
    metrics: dict[str, Any]
    errors: np.ndarray  # (frames, 21) mm
    seconds: np.ndarray  # (frames,) worker seconds per frame


def grid_models(
    models: Mapping[str, str | os.PathLike[str]] | None, variants: Sequence[str] | None = None
) -> Models:
    """``models`` checked and in the grid's form: known regressors, files that exist.

    With ``variants``, a regressor that none of them uses is an error too (a typo
    would otherwise leave the shipped model in place without a word).
    """
    out = []
    for name, path in sorted((models or {}).items()):
        if name not in REGRESSORS:
            raise ValueError(f"unknown regressor {name!r} in the model files; known "
                             f"regressors: {', '.join(sorted(REGRESSORS))}")  # fmt: skip
        if not Path(path).is_file():
            raise FileNotFoundError(f"no {name} model at {path}; check the path")
        kind, wanted = model_file_kind(path), REGRESSORS[name].kind
        if kind != wanted:  # before any cell: a worker would fail on it much later
            raise ValueError(f"{path}: holds a {kind} model; regressor {name!r} loads "
                             f"{wanted} models")  # fmt: skip
        out.append((name, os.fspath(path)))
    if variants is not None:
        used = {VARIANTS[v].regressor for v in variants if v in VARIANTS}
        unused = [name for name, _ in out if name not in used]
        if unused:
            raise ValueError(f"no variant of the grid uses regressor {unused[0]!r}, whose "
                             "model file was given")  # fmt: skip
    return tuple(out)


# --- workers ----------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _frames_loader(data: str, count: int) -> Callable[[], list]:
    """What a worker on the driver's machine runs to get the frames (picklable)."""
    return partial(load_frames, data, count)


def _estimate_batches(
    cell: Cell,
    frames: Shared,
    count: int,
    seed: int,
    starts: Sequence[int],
    center: str = DEFAULT_CENTER,
    models: Models = (),
) -> list[tuple[int, np.ndarray, float, np.ndarray | None, np.ndarray]]:
    """Each batch starting at ``starts``: (start, poses, seconds, selection gaps or None,
    crop scales).

    One task of a backend: ``frames`` is the backend's handle to the grid's frames
    (fetched once per worker), the pipeline is built once per worker and cell. The
    gaps are :func:`handsearch.metrics.selection.selection_gap`'s numbers per frame
    ``(n, 6)``, for pipelines with more than one chain.

    ``center`` is a ``center=`` name (a string, so that it reaches worker processes);
    ``models`` the grid's model files (:func:`grid_models`).
    """
    if _WORKER.get("cell") != (cell, center, models):
        path = dict(models).get(VARIANTS[cell.variant].regressor)
        pipeline, _ = build(cell.variant, chains=cell.chains, samples=cell.samples,
                            center=center, model_path=path)  # fmt: skip
        _WORKER.update(cell=(cell, center, models), pipeline=pipeline)
    pipeline, frames = _WORKER["pipeline"], frames.get()
    out = []
    for start in starts:
        indices = range(start, min(count, start + BATCH))
        chunk = [frames[i] for i in indices]
        rng = np.random.default_rng([seed, start])
        t0 = time.perf_counter()
        estimates = pipeline.estimate(chunk, rng, indices=indices)
        seconds = time.perf_counter() - t0
        gaps = None
        if all(e.chains.shape[0] > 1 for e in estimates):  # the selection gap, per frame
            gaps = np.array([list(selection_gap([e.chains], [e.best], [e.pose],
                                                [np.asarray(f.joints, dtype=np.float64)]).values())
                             for e, f in zip(estimates, chunk)])  # fmt: skip
        scales = np.array([e.crop_scale for e in estimates])
        out.append((start, np.stack([e.pose for e in estimates]), seconds, gaps, scales))
    return out


# --- cells ------------------------------------------------------------------------------
def _config(
    cell: Cell,
    data: str,
    frames: int,
    seed: int,
    center: str = DEFAULT_CENTER,
    models: Models = (),
) -> dict[str, Any]:
    """What a cell was run with; a finished cell is reused only for the same configuration.

    Besides the names, the configuration holds digests of what the names stand for —
    the regressor's model file, the localizer's with a refined centre, a synthetic
    set's recipe — so a retrained model or a changed generator reruns the cell
    instead of reusing numbers measured with something else.
    """
    spec = VARIANTS[cell.variant]
    path = dict(models).get(spec.regressor)
    config = {"data": data, "frames": frames, "seed": seed, "regressor": spec.regressor,
              "optimizer": spec.optimizer, "N": cell.chains, "M": cell.samples,
              "cell": asdict(cell), "center": center,
              "inputs": _input_digests(spec.regressor, data, center, path)}  # fmt: skip
    if path is not None:  # only then: the shipped models' cells keep their configuration
        config["model"] = path
    # every cell's crops are sized for the hand (issue 13), which changes every number
    config["crop_scale"] = {"mode": CROP_SCALES[0], "band": list(SCALE_BAND),
                            "limits": list(SCALE_LIMITS)}  # fmt: skip
    if spec.optimizer is not None:  # a name can change what it means (cma: package -> batched)
        config["optimizer_class"] = _optimizer_class(spec.optimizer)
    if spec.sampling:  # what the energies make of depth nearer than the cube (issue 13)
        config["near"] = NEAR_MODES[0]
        config["golden"] = dict(SELECTION_GOLDEN)  # how the chains are selected (issue 17)
        config["silver"] = dict(SEARCH_SILVER)  # what the search charges (the behind cap)
    if spec.spread != 1.0:  # a variant's draws tightened (HSO(spread=))
        config["spread"] = spec.spread
    if spec.select == "recombine":  # so can the recombination (greedy -> consensus)
        config["recombine_average"] = RECOMBINE_AVERAGE
    if spec.options:
        config["options"] = {key: str(value) for key, value in spec.options}
    if spec.optimizer == "rl":  # a retrained policy reruns the cell
        policy = dict(spec.options).get("policy", "rl")
        config["inputs"]["policy"] = _file_digest(MODEL_DIR / f"{policy}.pt")
    return config


def _optimizer_class(name: str) -> str | None:
    """``module.Class`` of the optimizer registered as ``name`` (None: not found)."""
    for info in describe():
        if info.name == name and info.cls is not None:
            return f"{info.cls.__module__}.{info.cls.__qualname__}"
    return None


def _file_digest(path: Path) -> str | None:
    """The first 12 hex digits of a file's SHA-256 (None: no such file)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12] if path.is_file() else None


def _input_digests(
    regressor: str, data: str, center: str, model: str | None = None
) -> dict[str, str | None]:
    """Digests of the model files and synthetic recipe a cell's numbers depend on."""
    file = default_model_path(regressor) if model is None else Path(model)
    digests = {"model": _file_digest(file)}
    if center == "refined" or center.startswith("refined:"):
        refiner = DEFAULT_LOCALIZER if center == "refined" else center.removeprefix("refined:")
        digests["localizer"] = _file_digest(Path(refiner))
        digests["restarts"] = json.dumps(RESTART_RECIPE, sort_keys=True)  # they decide too
    elif Path(center).is_file():
        digests["centers"] = _file_digest(Path(center))
    source = open_source(data)
    if isinstance(source, SyntheticSource):
        digests["data"] = source_digest(source)
    return digests


def load_cell(directory: str | Path, cell: Cell, config: dict[str, Any]) -> GridResult | None:
    """A finished cell from ``directory/cells`` if it was run with this configuration.

    None when the cell has not finished (no JSON: it is written last) or was run with
    another configuration; a corrupt cell (truncated arrays, JSON that is not a cell's
    metrics) also gives None, with a warning naming the file, so that it runs again.
    """
    base = Path(directory) / "cells" / cell.key
    meta_path, arrays_path = base.with_suffix(".json"), base.with_suffix(".npz")
    if not meta_path.exists():
        return None
    bad = meta_path
    try:
        metrics = json.loads(meta_path.read_text())
        if not isinstance(metrics, dict):
            raise ValueError(f"holds a JSON {type(metrics).__name__}, not a cell's metrics")
        if metrics.get("config") != config:
            return None  # another experiment: run it again
        bad = arrays_path
        arrays = load_npz(arrays_path, "grid cell file")
        missing = [k for k in ("errors", "seconds") if k not in arrays]
        if missing:
            raise ValueError(f"lacks array {missing[0]!r}")
        errors, seconds = arrays["errors"], arrays["seconds"]
        frames = config["frames"]
        if errors.shape != (frames, 21) or seconds.shape != (frames,):
            raise ValueError(
                f"arrays of shape {errors.shape} and {seconds.shape}, expected ({frames}, 21) "
                f"and ({frames},)"
            )
        if errors.dtype.kind != "f" or seconds.dtype.kind != "f":
            raise ValueError(f"arrays of dtype {errors.dtype} and {seconds.dtype}, not floats")
    except (OSError, ValueError) as exc:
        reason = str(exc).removeprefix(f"{bad}: ")
        warnings.warn(
            f"{bad}: corrupt grid cell ({reason}); running cell {cell.key} again",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    return GridResult(cell, metrics, errors, seconds)


def _save_cell(directory: Path, result: GridResult) -> None:
    base = directory / "cells" / result.cell.key
    base.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez(buffer, errors=result.errors, seconds=result.seconds)
    atomic_write_bytes(base.with_suffix(".npz"), buffer.getvalue())
    # the JSON last: its presence marks the cell finished
    text = json.dumps(result.metrics, indent=2) + "\n"
    atomic_write_bytes(base.with_suffix(".json"), text.encode())


def run_cell(
    cell: Cell,
    data: str,
    frames: Sequence[Any],
    count: int,
    *,
    seed: int = 0,
    backend: Backend | None = None,
    shared: Shared | None = None,
    progress: Callable[[int], None] | None = None,
    center: str = DEFAULT_CENTER,
    models: Models = (),
) -> GridResult:
    """Run one cell on the first ``count`` frames, one task per batch of ``BATCH`` frames.

    The tasks run on ``backend`` (default: in this process); ``shared`` is its handle to
    ``frames`` (made here when not given). Every batch is seeded from its first frame's
    index, so the numbers do not depend on the backend or its workers.
    ``center`` names where the crops go (:func:`handsearch.localize.resolve_center`);
    ``models`` replaces regressors' shipped model files (:func:`grid_models`).
    """
    own = backend is None
    backend = LocalBackend(1) if backend is None else backend
    if shared is None:
        shared = backend.share(frames, f"grid-frames:{data}:{count}", _frames_loader(data, count))
    tasks = [(cell, shared, count, seed, [start], center, models)
             for start in range(0, count, BATCH)]  # fmt: skip
    wall = time.perf_counter()
    done = []
    try:
        for _, part in backend.map(_estimate_batches, tasks):
            done.extend(part)
            if progress:
                progress(sum(len(b[1]) for b in part))
    finally:
        if own:
            backend.close()
    wall = time.perf_counter() - wall
    done.sort(key=lambda b: b[0])
    poses = np.concatenate([b[1] for b in done])
    seconds = np.concatenate([np.full(len(b[1]), b[2] / len(b[1])) for b in done])
    scales = np.concatenate([b[4] for b in done])
    estimates = [Estimate(p, p[None], np.full((1, 4), np.nan), np.full(1, np.nan), 0,
                          {"total": float(t)}, crop_scale=float(c))
                 for p, t, c in zip(poses, seconds, scales)]  # fmt: skip
    metrics = summarize_run(frames, estimates, wall, VARIANTS[cell.variant],
                            _config(cell, data, count, seed, center, models))  # fmt: skip
    metrics.update(key=cell.key, backend=backend.name, jobs=backend.workers,
                   ms_per_frame=1000 * float(seconds.mean()))  # fmt: skip
    metrics.pop("ms_per_frame_by_stage", None)
    if all(b[3] is not None for b in done):
        gaps = np.concatenate([b[3] for b in done]).mean(axis=0)
        metrics["selection_mm"] = dict(zip(SELECTION_KEYS, (float(g) for g in gaps)))
    truth = np.stack([frames[i].joints for i in range(count)]).astype(np.float64)
    return GridResult(cell, metrics, joint_errors(poses, truth), seconds)


def run_grid(
    cells: Sequence[Cell],
    data: str,
    count: int,
    out: str | Path,
    *,
    seed: int = 0,
    jobs: int = 1,
    backend: Backend | None = None,
    on_cell: Callable[[GridResult, bool], None] | None = None,
    progress: Callable[[Cell], Callable[[int], None] | None] | None = None,
    center: str | os.PathLike[str] = DEFAULT_CENTER,
    models: Mapping[str, str | os.PathLike[str]] | None = None,
) -> list[GridResult]:
    """Run (or reuse) every cell; ``on_cell(result, reused)`` after each.

    The cells' tasks run on ``backend`` (default: the local one with ``jobs``
    processes, made here and closed at the end; a given backend is left open). The
    driver alone writes ``out``, a cell as soon as its last task is back, so an
    interrupted grid keeps its finished cells whichever backend ran them.
    ``center`` (``depth``, ``refined``, ``gt`` or a centre file) is checked against the
    data before any cell runs, and recorded in each cell's configuration, as is
    ``models`` (regressor name -> model file in place of the shipped one).
    """
    out = Path(out)
    frames = load_frames(data, count)
    if count > len(frames):
        raise ValueError(f"--frames {count} is larger than the {len(frames)} frames of {data}")
    center = os.fspath(center)
    model_files = grid_models(models, [c.variant for c in cells])
    # a bad name, or a centre file of another length than the data, fails here, once
    resolve_center(center, count=lambda: len(open_source(data)))
    results: list[GridResult] = []
    own = backend is None
    backend = LocalBackend(jobs) if backend is None else backend
    shared = None
    try:
        for cell in cells:
            config = _config(cell, data, count, seed, center, model_files)
            result = load_cell(out, cell, config)
            reused = result is not None
            if result is None:
                if shared is None:  # the frames go to the workers once, for every cell
                    shared = backend.share(frames, f"grid-frames:{data}:{count}",
                                           _frames_loader(data, count))  # fmt: skip
                bar = progress(cell) if progress else None
                result = run_cell(cell, data, frames, count, seed=seed, backend=backend,
                                  shared=shared, progress=bar, center=center,
                                  models=model_files)  # fmt: skip
                _save_cell(out, result)
            results.append(result)
            if on_cell:
                on_cell(result, reused)
    finally:
        if own:
            backend.close()
    return results
