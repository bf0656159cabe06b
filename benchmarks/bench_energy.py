"""Benchmark of the energies: silver joint evaluations/s, fused golden vs render-then-compare.

On a synthetic third-person frame (ICVL camera), scores hypotheses around the ground
truth (10 mm noise per joint):

* ``silver_joint_evals_per_s`` — joints scored per second by the silver energy
  (layer-1 partial poses, 5 joints each, in batches of ``--silver-batch``);
* ``golden_hyp_per_s`` — full poses per second of the fused golden kernel in the
  64×64 crop (batches of ``--batch``);
* ``golden_reference_hyp_per_s`` — the unfused reference in the same run: render the
  batch to images with the fast renderer, then compare in NumPy;
* ``ratio`` — fused / unfused; ``golden_numpy_reference_hyp_per_s`` is the all-NumPy
  reference (renderer included) for scale;
* ``golden_swap_finger_hyp_per_s`` — the recombination's call: one pose with the index
  finger taken from each of ``--batch`` hypotheses (``GoldenEnergy.swapped``: one
  render of the rest, then the finger's spheres per candidate), against
  ``golden_swap_whole_pose_hyp_per_s``, the same poses scored whole; ``swap_ratio``.

Timings are the best of ``--repeat`` interleaved runs.

    python benchmarks/bench_energy.py --json
"""

from __future__ import annotations

import argparse
import json
import time

import numba
import numpy as np

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy, SilverEnergy
from handsearch.hand import LAYERS


def best_time(fn, repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--batch", type=int, default=1000, help="golden hypotheses per call")
    parser.add_argument("--silver-batch", type=int, default=3000, help="silver hypotheses per call")
    parser.add_argument("--repeat", type=int, default=20, help="timed runs (best is kept)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    frame = next(generate_frames(1, SyntheticConfig(view="third"), seed=args.seed))
    truth = frame.joints.astype(np.float64)
    poses = truth + rng.normal(0, 10, (args.batch, 21, 3))
    ids = list(LAYERS[1])
    partial = truth[ids] + rng.normal(0, 10, (args.silver_batch, len(ids), 3))

    silver = SilverEnergy(frame)
    golden = GoldenEnergy(frame)
    silver(partial, ids)
    golden(poses[:8])
    golden.reference(poses[:8], method="fast")
    t_silver = best_time(lambda: silver(partial, ids), args.repeat)
    t_fused = t_unfused = np.inf
    for _ in range(args.repeat):  # interleaved so both see the same machine state
        t_fused = min(t_fused, best_time(lambda: golden(poses), 1))
        t_unfused = min(t_unfused, best_time(lambda: golden.reference(poses, method="fast"), 1))
    # the recombination's call: one pose, one finger (index: MCP, PIP, DIP, tip) from each
    # of the batch's poses, scored over one render of the rest against the whole pose
    finger = [2, 9, 10, 11]
    swapped = np.repeat(truth[None], args.batch, axis=0)
    swapped[:, finger] = poses[:, finger]
    golden.swapped(truth, finger, poses[:8, finger])
    t_swap = t_whole = np.inf
    for _ in range(args.repeat):
        t_swap = min(t_swap, best_time(lambda: golden.swapped(truth, finger, poses[:, finger]), 1))
        t_whole = min(t_whole, best_time(lambda: golden(swapped), 1))
    np.testing.assert_allclose(golden.swapped(truth, finger, poses[:50, finger]),
                               golden(swapped[:50]), atol=1e-8)  # fmt: skip
    small = poses[:20]
    t_numpy = best_time(lambda: golden.reference(small, method="reference"), 2)
    np.testing.assert_allclose(golden(poses[:50]), golden.reference(poses[:50]), atol=1e-4)

    result = {
        "silver_joint_evals_per_s": args.silver_batch * len(ids) / t_silver,
        "golden_hyp_per_s": args.batch / t_fused,
        "golden_reference_hyp_per_s": args.batch / t_unfused,
        "ratio": t_unfused / t_fused,
        "golden_numpy_reference_hyp_per_s": len(small) / t_numpy,
        "golden_swap_finger_hyp_per_s": args.batch / t_swap,
        "golden_swap_whole_pose_hyp_per_s": args.batch / t_whole,
        "swap_ratio": t_whole / t_swap,
        "crop": [golden.observation.camera.width, golden.observation.camera.height],
        "batch": args.batch,
        "silver_batch": args.silver_batch,
        "numba_threads": numba.get_num_threads(),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"silver: {result['silver_joint_evals_per_s']:,.0f} joint evaluations/s")
    print(
        f"golden fused: {result['golden_hyp_per_s']:,.0f} hyp/s; render-then-compare: "
        f"{result['golden_reference_hyp_per_s']:,.0f} hyp/s; ratio {result['ratio']:.2f}x; "
        f"all-NumPy: {result['golden_numpy_reference_hyp_per_s']:,.0f} hyp/s"
    )
    print(
        f"golden, one finger swapped: {result['golden_swap_finger_hyp_per_s']:,.0f} hyp/s "
        f"over one render of the rest, {result['golden_swap_whole_pose_hyp_per_s']:,.0f} "
        f"scoring each pose whole; ratio {result['swap_ratio']:.2f}x"
    )


if __name__ == "__main__":
    main()
