"""``handsearch run`` (HSO on a data set) and ``handsearch grid`` (the Chapter 5 grid)."""

from __future__ import annotations

import argparse
import json
import sys
from functools import partial
from pathlib import Path

from tqdm import tqdm

from handsearch.cli.centers import center_source
from handsearch.cli.checks import check_optimizer, data_spec
from handsearch.cli.common import (
    UsageError,
    check_memory,
    check_out_dir,
    float64_bytes,
)
from handsearch.cli.parsers.run import DEFAULT_PAIR_ROTATIONS, DEFAULT_PAIR_SELECT, RUN_FRAMES
from handsearch.data.sources import load_frames
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.names import ROTATED_REGRESSORS
from handsearch.regressors.zoo import REGRESSORS, default_model_path
from handsearch.scale import Backend, make_backend
from handsearch.search.grid import BATCH, grid_cells, grid_models, run_grid
from handsearch.search.run import run_pipeline, summarize_run, write_outputs
from handsearch.search.variants import VARIANTS, build

__all__ = ["RUN_FILES", "grid_command", "run_command"]

#: The files of a run; an --out holding any of them holds an earlier run.
RUN_FILES = ("metrics.json", "predictions_uvd.txt", "success.png")
_CROP_PIXELS = 64 * 64  # one golden rendering per chain


def _parse_options(pairs: list[str]) -> dict:
    """``k=v`` optimizer options; values parsed as JSON when they can be (numbers, true)."""
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise UsageError(f"handsearch run: --option expects KEY=VALUE, got {pair!r}")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def _search_memory(command: str, batch: int, chains: int, samples: int, frames: int) -> None:
    """Refuse N, M, batch and frames whose arrays cannot fit, before anything is allocated.

    A pipeline call holds M samples of every joint per chain and frame, and one 64×64
    golden rendering per chain (``batch × N × (M × 63 + 4096)`` float64); a run keeps
    every chain's pose of every frame (``frames × N × 63`` float64).
    """
    joints = NUM_JOINTS * 3
    sizes = {"--N": chains, "--M": samples}
    if command == "run":
        sizes["--batch"] = batch
    check_memory(command, float64_bytes(batch, chains, samples * joints + _CROP_PIXELS),
                 f"{batch} frames per call x N x (M x 21 joints x 3 + 64 x 64) x 8 bytes",
                 sizes, list(sizes))  # fmt: skip
    if command == "run":
        check_memory(command, float64_bytes(frames, chains, joints),
                     "frames x N x 21 joints x 3 x 8 bytes, every chain's pose kept",
                     {"--frames": frames, "--N": chains}, ["--frames", "--N"])  # fmt: skip


def _resolve_optimizer(args: argparse.Namespace) -> str | None:
    """The optimizer the command line asks for (None: the regressor alone)."""
    if args.variant:
        return VARIANTS[args.variant].optimizer
    optimizer = args.optimizer or "pso"
    return None if optimizer == "none" else optimizer


def _check_options(args: argparse.Namespace, optimizer: str | None, options: dict) -> None:
    """Options the run would ignore are a usage error, as are ones the optimizer lacks."""
    if options and optimizer is None:
        why = (f"--variant {args.variant}" if args.variant
               else "--optimizer none (the regressor alone)")  # fmt: skip
        raise UsageError(f"handsearch run: --option has no effect: {why} runs no optimizer")
    if options and args.no_silver:
        raise UsageError("handsearch run: --option has no effect: --no-silver runs no search")
    if optimizer is not None:
        check_optimizer("run", optimizer, options)


def _recipe(args: argparse.Namespace, optimizer: str | None, options: dict,
            silver_options: dict, golden_options: dict) -> dict:  # fmt: skip
    """``build()``'s keyword arguments for the command line (picklable: ``center`` by name)."""
    common = dict(chains=args.N, samples=args.M, silver=not args.no_silver, options=options,
                  model_path=args.model, center=args.center, silver_options=silver_options,
                  golden_options=golden_options,
                  recombine_average=args.recombine_average, spread=args.spread,
                  crop_scale=args.crop_scale, verifier=args.verifier)  # fmt: skip
    if args.variant:
        return dict(variant=args.variant, select=args.select, rotations=args.rotations or 1,
                    **common)  # fmt: skip
    regressor = args.regressor or "cnn"
    rotations = args.rotations or (DEFAULT_PAIR_ROTATIONS if regressor in ROTATED_REGRESSORS
                                   else 1)  # fmt: skip
    return dict(regressor=regressor, optimizer=optimizer, space=args.space,
                select=args.select or DEFAULT_PAIR_SELECT, rotations=rotations,
                **common)  # fmt: skip


def run_command(args: argparse.Namespace) -> int:
    """HSO on a data set: a summary on stdout and metrics, predictions and a figure in --out."""
    if args.variant and (args.regressor or args.optimizer or args.space != "joints"):
        raise UsageError(
            "handsearch run: give --variant or --regressor/--optimizer/--space, not both"
        )
    if args.verifier is not None and not (args.select or "").startswith("verifier"):
        raise UsageError("handsearch run: --verifier is used by --select verifier or "
                         "verifier+golden only")  # fmt: skip
    options = _parse_options(args.option)
    spec = data_spec("run", args.data)
    center = center_source("run", args.center, args.data)
    optimizer = _resolve_optimizer(args)
    _check_options(args, optimizer, options)
    deterministic = optimizer is None and not args.no_silver
    chains = 1 if deterministic else (args.variant and VARIANTS[args.variant].chains) or args.N
    most = args.frames or RUN_FRAMES
    _search_memory("run", min(args.batch, most), chains, 0 if deterministic else args.M, most)
    silver_options = {"occlusion": args.silver_occlusion,
                      "behind_cap_mm": args.silver_behind_cap, "near": args.near}  # fmt: skip
    golden_options = {"arm": args.golden_arm, "near": args.near, "tau_mm": args.golden_tau,
                      "background_mm": args.golden_background,
                      "thickness": args.golden_thickness}  # fmt: skip
    recipe = _recipe(args, optimizer, options, silver_options, golden_options)
    pipeline, variant = build(**{**recipe, "center": center})
    out = check_out_dir("run", args.out, earlier=RUN_FILES, force=args.force)
    frames = load_frames(args.data, args.frames, default=RUN_FRAMES)
    count = len(frames)

    def skip(index: int, reason: str) -> None:
        tqdm.write(f"handsearch: warning: frame {index} of {args.data} skipped: {reason}",
                   file=sys.stderr)  # fmt: skip

    with make_backend(args.backend, jobs=args.jobs, address=args.address) as backend:
        desc = variant.name if backend.workers == 1 else f"{variant.name} ({backend.describe()})"
        with tqdm(total=count, desc=desc, unit="frame", disable=args.quiet,
                  file=sys.stderr) as bar:  # fmt: skip
            result = run_pipeline(pipeline, frames, count, seed=args.seed, batch=args.batch,
                                  progress=bar.update, on_skip=skip, backend=backend,
                                  recipe=recipe,
                                  frames_loader=partial(load_frames, args.data, count))  # fmt: skip
    if not result.estimated:
        raise ValueError(
            f"every one of the {count} frames of {args.data} was skipped (no hand found): "
            "nothing to measure"
        )
    config = {"data": args.data, "regressor": variant.regressor, "model": args.model,
              "optimizer": variant.optimizer,
              "N": pipeline.chains, "M": pipeline.samples, "silver": pipeline.silver,
              "space": pipeline.space, "options": options, "seed": args.seed,
              "center": args.center, "silver_options": silver_options,
              "golden_options": golden_options, "select": pipeline.select,
              "recombine_average": pipeline.recombine_average,
              "spread": pipeline.spread, "rotations": recipe["rotations"],
              "verifier": args.verifier,
              "crop_scale": args.crop_scale}  # fmt: skip
    metrics = summarize_run(frames, result.estimates, result.seconds, variant, config,
                            fps=result.fps, warmup_s=result.first_batch_seconds)  # fmt: skip
    metrics.update(backend=args.backend, jobs=backend.workers)
    write_outputs(out, metrics, frames, result.estimates, spec.kind)
    _print_summary(args.data, variant.name, pipeline, metrics, result, out)
    return 0


def _print_summary(data, name, pipeline, metrics, result, out: Path) -> None:
    layers = "  ".join(f"L{i} {x:5.1f}" for i, x in enumerate(metrics["per_layer_mm"])
                       if x is not None)  # fmt: skip
    within = "  ".join(f"<={t} {100 * v:4.1f}%" for t, v in metrics["within_mm"].items())
    skipped = metrics["skipped_frames"]
    also = f" ({len(skipped)} skipped: no hand)" if skipped else ""
    print(f"{name}: {metrics['frames']} frames of {data}{also}, N={pipeline.chains}, "
          f"M={pipeline.samples}")  # fmt: skip
    print(f"mean error     {metrics['mean_error_mm']:.1f} mm")
    print(f"per layer      {layers} mm")
    print(f"joints within  {within}")
    if "selection_mm" in metrics:
        gap = metrics["selection_mm"]
        print(
            f"chains hold    pick {gap['pick']:.1f}  best chain {gap['best_chain']:.1f}  "
            f"best fingers {gap['best_fingers']:.1f}  best joints {gap['best_joints']:.1f} mm"
        )
    if metrics.get("config", {}).get("golden_options", {}).get("thickness") == "fit" and (
        "thickness_scale" in metrics
    ):
        t = metrics["thickness_scale"]
        print(f"hand thickness {t['mean']:.2f} x the default hand's on average, fitted per frame "
              f"({t['min']:.1f}-{t['max']:.1f})")  # fmt: skip
    sized = metrics["crop_scale"]
    if sized["resized_frames"]:
        print(f"crop cube      {sized['min']:.2f}-{sized['max']:.2f} x 250 mm, sized for the hand "
              f"in {sized['resized_frames']} frames")  # fmt: skip
    first = f"first batch {result.first_batch_seconds:.1f} s incl. compilation"
    how = f"steady; {first}" if result.steady else f"one batch only: {first}"
    print(f"speed          {metrics['fps']:.1f} frames/s ({metrics['ms_per_frame']:.0f} ms/frame, "
          f"{how})")  # fmt: skip
    if skipped:
        shown = ", ".join(str(i) for i in skipped[:10]) + (", ..." if len(skipped) > 10 else "")
        print(f"skipped        frames {shown} (NaN lines in predictions_uvd.txt)")
    print(f"wrote {out / 'metrics.json'}, {out / 'predictions_uvd.txt'}, {out / 'success.png'}")


def grid_command(args: argparse.Namespace) -> int:
    """Every variant and the M × N sweep on the same frames, resumable per cell."""
    data_spec("grid", args.data)
    center_source("grid", args.center, args.data)  # a bad --center fails before any cell
    cells = grid_cells(args.variants, chains=args.N, samples=args.M, sweep=not args.no_sweep,
                       sweep_m=args.sweep_M, sweep_n=args.sweep_N)  # fmt: skip
    args.models = _grid_models(args.model or [], [c.variant for c in cells])
    _search_memory("grid", BATCH, max(c.chains for c in cells), max(c.samples for c in cells),
                   args.frames or RUN_FRAMES)  # fmt: skip
    out = check_out_dir("grid", args.out)
    with make_backend(args.backend, jobs=args.jobs, address=args.address) as backend:
        return _grid(args, cells, out, backend)


def _grid_models(pairs: list[tuple[str, str]], variants: list[str]) -> dict[str, str]:
    """``--model`` as regressor -> file; a registered name stands for its shipped file."""
    models: dict[str, str] = {}
    for name, value in pairs:
        if name in models:
            raise UsageError(f"handsearch grid: --model {name}=... is given twice")
        known = value in REGRESSORS and not Path(value).exists()
        models[name] = str(default_model_path(value)) if known else value
    try:
        grid_models(models, variants)
    except (ValueError, FileNotFoundError) as exc:
        raise UsageError(f"handsearch grid: --model: {exc}") from None
    return models


def _grid(args: argparse.Namespace, cells: list, out: Path, backend: Backend) -> int:
    """The grid of ``grid_command`` on ``backend``, one progress bar over every cell."""
    count = len(load_frames(args.data, args.frames, default=RUN_FRAMES))
    resumes = (out / "cells").is_dir()
    note = (f" (resuming: finished cells in {out / 'cells'} with the same data, frames and "
            "seed are kept)") if resumes else ""  # fmt: skip
    print(f"grid: {len(cells)} cells on {count} frames of {args.data} -> {out}{note}",
          file=sys.stderr)  # fmt: skip

    def done(bar, result, reused):  # one bar over every cell's frames; a line per cell
        if reused:
            bar.update(count)
        m = result.metrics
        tag = "kept" if reused else "ran "
        bar.write(f"  {tag} {result.cell.key:<24} {m['mean_error_mm']:6.1f} mm  "
                  f"{m['ms_per_frame']:7.1f} ms/frame", file=sys.stderr)  # fmt: skip

    with tqdm(total=count * len(cells), desc=f"grid ({backend.describe()})", unit="frame",
              disable=args.quiet, file=sys.stderr) as bar:  # fmt: skip
        results = run_grid(cells, args.data, count, out, seed=args.seed, backend=backend,
                           on_cell=partial(done, bar), progress=lambda cell: bar.update,
                           center=args.center, models=args.models)  # fmt: skip
    from handsearch.report.grid import write_grid_report  # its figures: grid only

    files = write_grid_report(results, out, args.data)
    print((out / "report.md").read_text())
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0
