"""Proposal speed of the regressors: one frame with 100 chains, per layer, on this machine.

For each regressor with a shipped model, times ``propose`` for a batch of 100 chains
of one frame (``ms_per_layer_batch100``, the mean over the four layers, and each
layer's time), and for 100 frames with one chain each (``ms_per_frame_layer``). Best
of ``--repeat`` runs after a warm-up.

    python benchmarks/bench_regressors.py --json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.regressors import Context, CropBatch
from handsearch.regressors.zoo import REGRESSORS, default_model_path, load_regressor


def best_ms(fn, repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls, in ms."""
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--chains", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(2)
    frames = list(generate_frames(100, SyntheticConfig(view="third"), seed=3))
    many = CropBatch.from_frames(frames)
    one = many.subset([0])
    rng = np.random.default_rng(0)
    fixed = (one.joints[:, None] + rng.normal(0, 0.02, (1, args.chains, 21, 3))).astype(float)
    fixed_many = many.joints[:, None].astype(float)
    result = {}
    for name in REGRESSORS:
        if not default_model_path(name).is_file():
            continue
        model = load_regressor(name)

        def timed(batch, context_fixed, repeat, model=model):
            return [best_ms(lambda lyr=lyr: model.propose(batch, Context(lyr, context_fixed)),
                            repeat) for lyr in range(4)]  # fmt: skip

        layers = timed(one, fixed, args.repeat)
        per_frame = [t / len(many) for t in timed(many, fixed_many, max(2, args.repeat // 3))]
        result[name] = {
            "ms_per_layer_batch100": float(np.mean(layers)),
            "ms_layers_batch100": [round(x, 3) for x in layers],
            "ms_per_frame_layer": float(np.mean(per_frame)),
            "chains": args.chains,
        }
    if args.json:
        print(json.dumps(result))
        return
    for name, r in result.items():
        print(
            f"{name:<16} {r['ms_per_layer_batch100']:7.2f} ms per layer (100 chains)   "
            f"{r['ms_per_frame_layer']:7.3f} ms per frame and layer"
        )


if __name__ == "__main__":
    main()
