"""How wide should HSO draw? The draw spread against selection, on held-out frames.

The thesis jitters the CNN's estimate "with manually set variance" (Chapter 6.1); the
shipped CNNs take their spread from their held-out one-step residuals, and
``HSO(spread=S)`` scales every draw's distance from its proposal's mean by S. This
runs a variant's pipeline at several S on frames of the training distribution that no
shipped model was trained on (by default frames 200,000 on of ``synthetic:third:train``:
the CNN's 72,000 and the forests' 40,000 are the first of that set), with both
selections — the golden pick (the thesis) and the consensus recombination — and
prints the mean joint error (mm) of each, with the chains' best and median.

    python benchmarks/spread_experiment.py --frames 100
    python benchmarks/spread_experiment.py --data synthetic:ego:train \
        --model handsearch/models/cnn-ego.pt --frames 100

The spreads the variants use were chosen from these runs (README, *Proposal spread*);
the test frames are not looked at.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from tqdm import tqdm

from handsearch.data.sources import open_source
from handsearch.metrics.selection import selection_gap
from handsearch.search import build
from handsearch.search.run import run_pipeline


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="HS_CO_P", help="HSO variant (default HS_CO_P)")
    parser.add_argument("--model", default=None, help="the regressor's model file")
    parser.add_argument("--data", default="synthetic:third:train")
    parser.add_argument("--start", type=int, default=200_000, help="first frame")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--spreads", default="0.25,0.5,0.75,1",
                        help="comma-separated spreads S")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    source = open_source(args.data)
    frames = [source[args.start + i] for i in range(args.frames)]
    truth = np.stack([f.joints for f in frames])
    rows = []
    for spread in tqdm([float(s) for s in args.spreads.split(",")], desc="spreads"):
        row = {"spread": spread}
        for select in ("golden", "recombine"):
            pipeline, _ = build(args.variant, model_path=args.model, select=select,
                                spread=spread)  # fmt: skip
            run = run_pipeline(pipeline, frames, len(frames), seed=args.seed)
            done = [i for i, e in enumerate(run.estimates) if e is not None]
            est = [run.estimates[i] for i in done]
            poses = np.stack([e.pose for e in est])
            row[select] = float(np.linalg.norm(poses - truth[done], axis=-1).mean())
            if select == "golden":
                gap = selection_gap([e.chains for e in est], [e.best for e in est],
                                    poses, truth[done])  # fmt: skip
                row["best_chain"] = gap["best_chain"]
                row["median_chain"] = gap["median_chain"]
        rows.append(row)
        tqdm.write(json.dumps({k: round(v, 2) for k, v in row.items()}), file=sys.stderr)
    result = {"variant": args.variant, "model": args.model, "data": args.data,
              "start": args.start, "frames": args.frames, "rows": rows}  # fmt: skip
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
