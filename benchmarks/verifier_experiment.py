"""Does the learned verifier pick better HSO chains than the golden energy (issue 17)?

    python benchmarks/verifier_experiment.py [--model FILE] [--data SPEC] [--frames 100]
                                             [--seed 0] [--variant V] [--out DIR]

Runs ``--variant`` (default HS_CO_P; N = 100, M = 150, the shipped models) on the first
``--frames`` frames of ``--data`` (default the built-in test set), keeps every chain,
renders each into its frame's crop and compares, on the same hypotheses: the golden
energy's pick, the verifier's pick (``select="verifier"``), the pick by the sum of both
within-frame ranks (``"verifier+golden"``), the best and the median chain; the within-
frame rank correlation of each score with the true error; and the verifier's cost per
hypothesis (render and score). Prints JSON and writes ``DIR/verifier.json``. Train
the verifier with ``handsearch train verifier`` (README, *A learned verifier*).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from handsearch.data.sources import load_frames
from handsearch.regressors.inputs import CropBatch
from handsearch.verify import load_verifier, rank_sum_pick, render_hypotheses
from handsearch.verify.hypotheses import collect_hypotheses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="verifier file (default: the shipped one)")
    parser.add_argument("--data", default="synthetic:third:test")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0, help="HSO's search seed")
    parser.add_argument("--variant", default="HS_CO_P", help="whose chains are picked from")
    parser.add_argument("--out", default="runs/verifier")
    args = parser.parse_args()
    verifier = load_verifier(args.model)
    frames = list(load_frames(args.data, args.frames))
    hyp = collect_hypotheses(frames, variant=args.variant, seed=args.seed)
    t0 = time.perf_counter()
    score = np.stack([verifier.score(o, r.astype(np.float32))
                      for o, r in zip(hyp.observed, hyp.rendered)])  # fmt: skip
    score_us = (time.perf_counter() - t0) / score.size * 1e6
    crop = CropBatch.from_frames(frames[:1]).crops[0]  # the render's own cost, N poses
    poses = np.repeat(frames[0].joints[None], hyp.errors.shape[1], axis=0)
    t1 = time.perf_counter()
    render_hypotheses(poses, crop)
    render_us = (time.perf_counter() - t1) / len(poses) * 1e6
    err, golden, rows = hyp.errors, hyp.golden, np.arange(len(hyp))
    combined = np.array([rank_sum_pick(s, g) for s, g in zip(score, golden)])  # HSO's own
    result = {
        "data": args.data, "frames": len(frames), "chains": int(err.shape[1]),
        "model": str(args.model or "shipped verifier.pt"), "seed": args.seed,
        "variant": args.variant,
        "golden_pick_mm": float(err[rows, np.argmin(golden, axis=1)].mean()),
        "verifier_pick_mm": float(err[rows, np.argmin(score, axis=1)].mean()),
        "verifier_plus_golden_pick_mm": float(err[rows, combined].mean()),
        "best_chain_mm": float(err.min(axis=1).mean()),
        "median_chain_mm": float(np.median(err, axis=1).mean()),
        "verifier_rank_correlation": float(np.mean([spearmanr(s, e)[0]
                                                    for s, e in zip(score, err)])),
        "golden_rank_correlation": float(np.mean([spearmanr(g, e)[0]
                                                  for g, e in zip(golden, err)])),
        "verifier_us_per_hypothesis": {"render": render_us, "score": score_us},
    }  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "verifier.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
