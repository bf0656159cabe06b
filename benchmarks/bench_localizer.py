"""Hand localisation on held-out frames with a forearm: centre error and speed, depth vs refined.

For each view (third-person, egocentric), the first ``--frames`` frames of the built-in
test set ``synthetic:VIEW:test`` (seed 7, the realistic recipe: forearm, hand shape,
sensor presets, background; the refiner trains on seed 1): the distance of each
centre from the hand's reference point (centroid of the wrist and the MCPs), median
and p90, for the depth-only estimate and the shipped refiner; and the time per frame
of each, best of ``--repeat`` runs (a refiner with a fine stage also reports its
first stage alone, ``first_stage``), in batches of
``--batch`` frames (the pipeline's batch, 4 by default) and of all frames at once. The
refiner's time is its whole iterated refinement from a given depth start
(``refine_ms``), and with the depth estimate included (``total_ms``); ratios are
against the depth estimate timed in the same run. ``restarted`` is what ``center=refined``
gives: the frames whose walk did not settle walked again from other starts
(:mod:`handsearch.localize.restarts`; ``walked``, ``moved``; its time with the depth
estimate, ``restarted_ms``); ``over_30mm`` counts the frames more than 30 mm off.
Torch runs with ``--threads``.
``--every-step`` turns the file's per-frame stop off (every frame takes all the first
stage's steps, as files before ``stop_mm`` did), for the comparison in the same session.

    python benchmarks/bench_localizer.py --json
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import numpy as np
import torch

from handsearch.camera import estimate_hand_center
from handsearch.data.sources import load_frames
from handsearch.localize import load_localizer, reference_point
from handsearch.localize.restarts import restarted


def best_seconds(fn, repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls after one warm-up, in seconds."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def summary(errors: np.ndarray) -> dict[str, float]:
    """Median and p90 of centre errors (mm), and how many frames are more than 30 mm off."""
    return {"median_mm": round(float(np.median(errors)), 2),
            "p90_mm": round(float(np.percentile(errors, 90)), 2),
            "over_30mm": int(np.sum(errors > 30))}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--model", default=None, help="refiner model (default: the shipped one)")
    parser.add_argument("--iterations", type=int, default=None,
                        help="refinement steps (default: the model file's)")  # fmt: skip
    parser.add_argument("--every-step", action="store_true",
                        help="no per-frame stop: every frame takes every step")  # fmt: skip
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    refiner = load_localizer(args.model)
    if args.iterations is not None or args.every_step:
        refiner = copy.copy(refiner)  # the cached one stays as its file says
        if args.iterations is not None:
            refiner.iterations = args.iterations
        if args.every_step:
            refiner.stop_mm = None
    result: dict = {"frames": args.frames, "data": "synthetic:VIEW:test",
                    "torch_threads": args.threads, "iterations": refiner.iterations,
                    "stop_mm": refiner.stop_mm}  # fmt: skip
    if refiner.fine is not None:
        result["fine_iterations"] = refiner.fine.iterations
    for view in ("third", "ego"):
        frames = list(load_frames(f"synthetic:{view}:test", args.frames))
        refs = reference_point(np.stack([f.joints for f in frames]))
        depth = np.stack([estimate_hand_center(f.depth, f.camera) for f in frames])
        seen: list[int] = []  # the first stage's batch at each step: frames still walking
        refiner.step = lambda d, c, x, seen=seen, step=refiner.step: (
            seen.append(len(x)) or step(d, c, x)
        )
        try:
            refined = refiner.refine(frames, start=depth)
        finally:
            del refiner.step  # the method again
        entry: dict = {
            "depth": summary(np.linalg.norm(depth - refs, axis=1)),
            "refined": summary(np.linalg.norm(refined - refs, axis=1)),
            "first_stage_steps_per_frame": round(sum(seen) / len(frames), 2),
        }
        if refiner.fine is not None:
            first = refiner.refine(frames, start=depth, fine=False)
            entry["first_stage"] = summary(np.linalg.norm(first - refs, axis=1))
        depths, cameras = [f.depth for f in frames], [f.camera for f in frames]
        again, report = restarted(refiner, depths, cameras, depth, refined)
        entry["restarted"] = {**summary(np.linalg.norm(again - refs, axis=1)),
                              "walked": report.walked, "moved": report.moved}  # fmt: skip
        for label, size in (("batch", args.batch), ("all", len(frames))):
            chunks = [(frames[i : i + size], depth[i : i + size])
                      for i in range(0, len(frames), size)]  # fmt: skip

            def depth_only(chunks=chunks):
                for chunk, _ in chunks:
                    [estimate_hand_center(f.depth, f.camera) for f in chunk]

            def refine_only(chunks=chunks):
                for chunk, start in chunks:
                    refiner.refine(chunk, start=start)

            def both(chunks=chunks):
                for chunk, _ in chunks:
                    refiner.refine(chunk)

            def with_restarts(chunks=chunks):
                for chunk, start in chunks:
                    restarted(refiner, [f.depth for f in chunk], [f.camera for f in chunk],
                              start, refiner.refine(chunk, start=start))  # fmt: skip

            n = len(frames)
            depth_ms = 1000 * best_seconds(depth_only, args.repeat) / n
            refine_ms = 1000 * best_seconds(refine_only, args.repeat) / n
            total_ms = 1000 * best_seconds(both, args.repeat) / n
            restarted_ms = 1000 * best_seconds(with_restarts, args.repeat) / n
            entry[f"ms_per_frame_{label}{size}"] = {
                "depth_ms": round(depth_ms, 3),
                "refine_ms": round(refine_ms, 3),
                "total_ms": round(total_ms, 3),
                "restarted_ms": round(restarted_ms + depth_ms, 3),
                "refine_over_depth": round(refine_ms / depth_ms, 2),
                "total_over_depth": round(total_ms / depth_ms, 2),
            }
        result[view] = entry
    if args.json:
        print(json.dumps(result, indent=2))
        return
    for view in ("third", "ego"):
        e = result[view]
        print(f"{view:5}  depth {e['depth']['median_mm']:6.1f} / {e['depth']['p90_mm']:6.1f} mm  "
              f"refined {e['refined']['median_mm']:6.1f} / {e['refined']['p90_mm']:6.1f} mm "
              f"(median / p90), {e['first_stage_steps_per_frame']:.2f} first-stage steps "
              "per frame")  # fmt: skip
        if "first_stage" in e:
            print(f"       first stage alone {e['first_stage']['median_mm']:6.1f} / "
                  f"{e['first_stage']['p90_mm']:6.1f} mm")  # fmt: skip
        for key, t in e.items():
            if key.startswith("ms_per_frame"):
                ratio = t["refine_over_depth"]
                print(f"       {key}: depth {t['depth_ms']:.2f} ms, refine {t['refine_ms']:.2f} "
                      f"ms ({ratio:.2f}x), both {t['total_ms']:.2f} ms")  # fmt: skip


if __name__ == "__main__":
    main()
