"""Parsers of ``handsearch eval`` and ``handsearch eval-dist``."""

from __future__ import annotations

import argparse

from handsearch.cli.common import (
    MAX_FRAMES,
    MAX_SEED,
    add_backend,
    add_center,
    add_int,
    int_list,
)
from handsearch.names import EVAL_DATASETS

__all__ = ["EVAL_DIST_FRAMES", "MAX_DIST_SAMPLES", "add_parsers"]

#: Frames ``eval-dist`` uses without --frames: all of the data, up to this many.
EVAL_DIST_FRAMES = 100
#: Samples per joint at most (K of --samples).
MAX_DIST_SAMPLES = 100_000

_HANDLERS = "handsearch.cli.evaluate"


def add_parsers(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    """Add ``eval`` and ``eval-dist``."""
    evaluate = jobs.add_parser(
        "eval",
        help="mean errors and success curves of predictions",
        formatter_class=fmt,
        description="Evaluate predictions in the community's uvd text format (one frame per "
        "line, joints as u v d) against ground truth in the same format: mean 3D error, "
        "per layer, and the three success rates. With --out, writes DIR/metrics.json and "
        "DIR/success.png.",
    )
    evaluate.add_argument(
        "--dataset", required=True, choices=sorted(EVAL_DATASETS), help="whose joints and camera"
    )
    evaluate.add_argument("--gt", required=True, metavar="FILE", help="ground-truth uvd file")
    evaluate.add_argument("pred", nargs="+", metavar="PRED", help="prediction uvd file(s)")
    evaluate.add_argument(
        "--names", nargs="+", default=None, metavar="NAME", help="names of the predictions"
    )
    evaluate.add_argument("--out", default=None, metavar="DIR", help="write metrics and figure")
    evaluate.add_argument("--json", action="store_true", help="print JSON instead of a table")
    evaluate.set_defaults(handler=f"{_HANDLERS}:eval_command")

    eval_dist = jobs.add_parser(
        "eval-dist", help="sample-based errors of a density regressor (Chapter 6.6)",
        formatter_class=fmt,
        description="Draw K samples per joint from the distributions of SGN, MDN or HMDN "
                    "and measure them, visible and occluded joints apart: the expected "
                    "error of a sample (Table 6.1), the minimum error of K samples (Fig. "
                    "6.9b) and the set distance between the K samples and the joint's "
                    "labels, truth and alternatives (last row of Table 6.1). Alternative "
                    "labels come with data made by 'handsearch data synth --view ego "
                    "--alternatives 10'; without them the set distance uses the truth "
                    "alone (metrics.json: alternatives false). Writes OUT/metrics.json, "
                    "OUT/success.png (Fig. 6.9a) and OUT/samples.png (Fig. 6.6).",
    )  # fmt: skip
    eval_dist.add_argument("--regressor", required=True, choices=["sgn", "mdn", "hmdn"],
                           help="density regressor to evaluate")  # fmt: skip
    eval_dist.add_argument("--model", default=None, metavar="FILE",
                           help="model file; without it, the shipped model")  # fmt: skip
    eval_dist.add_argument("--data", default="synthetic:ego:test",
                           help="data spec or shard directory (synthetic:ego:test: the "
                                "built-in ego test set, seed 7, no alternatives)")  # fmt: skip
    add_int(eval_dist, "--frames", default=None, high=MAX_FRAMES,
            help=f"frames to use (default: all of --data, up to {EVAL_DIST_FRAMES})")  # fmt: skip
    eval_dist.add_argument("--samples", type=int_list(MAX_DIST_SAMPLES), default=[1, 10, 100],
                           metavar="K1,K2,...",
                           help="sample counts K; max(K) samples are drawn per joint (at most "
                                f"{MAX_DIST_SAMPLES})")  # fmt: skip
    add_center(eval_dist)
    add_int(eval_dist, "--seed", default=0, low=0, high=MAX_SEED,
            help="sampling seed (each chunk of 32 frames is seeded from it and its first "
                 "frame's index)")  # fmt: skip
    add_int(eval_dist, "--jobs", default=1, high=256,
            help="worker processes (local), or CPUs of a local Ray; the chunks of 32 frames "
                 "are split between them")  # fmt: skip
    add_backend(eval_dist, "chunks of frames")
    eval_dist.add_argument("--out", default="runs/eval-dist", metavar="DIR",
                           help="output directory")  # fmt: skip
    eval_dist.set_defaults(handler=f"{_HANDLERS}:eval_dist_command")
