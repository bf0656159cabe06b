"""``handsearch eval`` (prediction files) and ``handsearch eval-dist`` (density regressors)."""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path

from handsearch.cli.centers import center_source
from handsearch.cli.checks import data_spec
from handsearch.cli.common import (
    UsageError,
    check_memory,
    check_out_dir,
    float64_bytes,
)
from handsearch.cli.parsers.evaluate import EVAL_DIST_FRAMES
from handsearch.data.shards import atomic_write_bytes
from handsearch.data.sources import load_frames
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.metrics import evaluate_files
from handsearch.regressors.zoo import load_regressor
from handsearch.report.curves import plot_success_curves
from handsearch.report.distributions import evaluate_and_write, format_table
from handsearch.report.frames import save_figure
from handsearch.scale import make_backend

__all__ = ["eval_command", "eval_dist_command"]


def eval_command(args: argparse.Namespace) -> int:
    """Mean errors, per layer, and success rates of prediction files against ground truth."""
    names = args.names or [Path(p).stem for p in args.pred]
    if len(names) != len(args.pred):
        raise UsageError(
            f"handsearch eval: {len(args.pred)} prediction files but {len(names)} --names"
        )
    result, curves = evaluate_files(args.dataset, args.gt, args.pred, names)
    text = json.dumps(result, indent=2, allow_nan=False)  # refuses NaN/inf: not JSON
    if args.json:
        print(text)
    else:
        width = max(11, *(len(n) for n in names))
        layers = list(result["predictions"][0]["per_layer_mm"])
        head = "".join(f"{name.split()[0]:>7}" for name in layers)
        print(f"{'predictions':<{width}}  {'frames':>6}  {'mean mm':>8}{head}  "
              f"{'max<=20':>8}  {'max<=40':>8}")  # fmt: skip
        for entry in result["predictions"]:
            per_layer = "".join(
                f"{'-':>7}" if v is None else f"{v:7.2f}" for v in entry["per_layer_mm"].values()
            )
            success = entry["success"]
            t = success["thresholds_mm"]
            within = success["frames_max_within"]
            at20 = within[t.index(20.0)] if 20.0 in t else float("nan")
            at40 = within[t.index(40.0)] if 40.0 in t else float("nan")
            print(
                f"{entry['name']:<{width}}  {entry['frames']:>6}  {entry['mean_mm']:8.3f}"
                f"{per_layer}  {100 * at20:7.1f}%  {100 * at40:7.1f}%"
            )
    if args.out:
        out = Path(args.out)
        atomic_write_bytes(out / "metrics.json", (text + "\n").encode())
        title = f"{args.dataset.upper()}: {result['frames']} frames, {result['joints']} joints"
        save_figure(plot_success_curves(curves, title=title), out / "success.png")
        print(f"wrote {out / 'metrics.json'} and {out / 'success.png'}")
    return 0


def eval_dist_command(args: argparse.Namespace) -> int:
    """Sample-based errors of a density regressor (Chapter 6.6), written to ``--out``."""
    data_spec("eval-dist", args.data)
    center = center_source("eval-dist", args.center, args.data)
    most = args.frames or EVAL_DIST_FRAMES
    check_memory("eval-dist", float64_bytes(most, max(args.samples), NUM_JOINTS, 3),
                 "frames x max(K) samples x 21 joints x 3 x 8 bytes",
                 {"--frames": most, "--samples": max(args.samples)},
                 ["--frames", "--samples"])  # fmt: skip
    out = check_out_dir("eval-dist", args.out)
    regressor = load_regressor(args.regressor, args.model)
    frames = load_frames(args.data, args.frames, default=EVAL_DIST_FRAMES)
    count = len(frames)
    chosen = [frames[i] for i in range(count)]
    centers = None if args.center == "depth" else center.centers(chosen, range(count))
    config = {"data": args.data, "model": args.model, "center": args.center}
    with make_backend(args.backend, jobs=args.jobs, address=args.address) as backend:
        metrics = evaluate_and_write(
            regressor, chosen, args.samples, out, seed=args.seed, config=config,
            centers=centers, backend=backend,
            load_regressor=partial(load_regressor, args.regressor, args.model),
            load_frames=partial(load_frames, args.data, count),
        )  # fmt: skip
    print(format_table(metrics))
    print(f"wrote {out / 'metrics.json'}, {out / 'success.png'}, {out / 'samples.png'}")
    return 0
