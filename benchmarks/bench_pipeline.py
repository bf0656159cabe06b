"""Frames per second of the HSO variants on the built-in synthetic test set.

For each named variant with a shipped model, runs the pipeline on ``--frames`` frames
(after one warm-up frame) and reports ``fps`` and ``ms_per_frame``; the HSO variants
use ``--N`` chains and ``--M`` samples per layer (PSO: swarm 30 × 5 iterations for
M = 150, the setting of Chapter 5.4.3).

    python benchmarks/bench_pipeline.py --json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile

import torch

from handsearch.data.sources import load_frames
from handsearch.regressors.zoo import default_model_path
from handsearch.search import VARIANTS, build
from handsearch.search.run import run_pipeline


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--N", type=int, default=100)
    parser.add_argument("--M", type=int, default=150)
    parser.add_argument("--batch", type=int, default=4, help="frames per pipeline call")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS))
    args = parser.parse_args()
    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as cache:
        os.environ.setdefault("HANDSEARCH_CACHE", cache)
        frames = load_frames("synthetic:third:test", args.frames + 1)
        result = {}
        for name in args.variants:
            if not default_model_path(VARIANTS[name].regressor).is_file():
                continue
            pipeline, _ = build(name, chains=args.N, samples=args.M)
            run_pipeline(pipeline, [frames[args.frames]], 1, batch=1)  # warm-up
            seconds = run_pipeline(pipeline, frames, args.frames, batch=args.batch).seconds
            result[name] = {
                "fps": args.frames / seconds,
                "ms_per_frame": 1000 * seconds / args.frames,
                "N": pipeline.chains,
                "M": pipeline.samples,
            }
    if args.json:
        print(json.dumps(result))
        return
    for name, r in result.items():
        print(
            f"{name:<16} {r['fps']:7.1f} frames/s  {r['ms_per_frame']:8.1f} ms/frame  "
            f"N={r['N']} M={r['M']}"
        )


if __name__ == "__main__":
    main()
