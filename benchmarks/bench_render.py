"""Benchmark of the sphere renderer: Numba kernel vs NumPy reference, in the same run.

Renders a batch of hand hypotheses (the sphere model of random articulations and
global rotations, ~400 mm in front of the ICVL camera) into the cube crop
(``Crop(...).crop_camera``, default 250 mm cube, 64×64) with both methods and reports
hypotheses per second and their ratio. The fast kernel is warmed up (compiled or
loaded from Numba's cache) first and timed as the best of ``--repeat`` runs; the
reference is timed as the best of ``--reference-repeat`` runs. ``fast_into`` is the
same kernel writing into reused output buffers (``render_spheres_into``), which
saves the page faults of fresh output arrays.

    python benchmarks/bench_render.py            # table
    python benchmarks/bench_render.py --json     # one JSON object
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numba
import numpy as np
from scipy.spatial.transform import Rotation

from handsearch.camera import Camera, Crop
from handsearch.hand.kinematics import NUM_PARAMS, forward_kinematics, sample_articulations
from handsearch.hand.shape import HandShape
from handsearch.hand.spheres import build_spheres
from handsearch.render.rasterize import render_spheres, render_spheres_into

DEPTH_MM = 400.0


def hand_spheres(
    batch: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Sphere sets of ``batch`` random hand poses centred at (0, 0, DEPTH_MM), and their source."""
    shape = HandShape.default()
    params = np.zeros((batch, NUM_PARAMS))
    params[:, 6:] = sample_articulations(batch, rng)
    params[:, :3] = Rotation.random(batch, rng=rng).as_rotvec()
    joints = forward_kinematics(params, shape)
    joints += np.array([0.0, 0.0, DEPTH_MM]) - joints.mean(axis=1, keepdims=True)
    spheres = build_spheres(joints, shape)
    return spheres.centers, spheres.radii, spheres.labels, "handsearch.hand (build_spheres)"


def _random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


def _best_time(fn, repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times), float(np.median(times))


def run(args: argparse.Namespace) -> dict:
    if args.threads:
        numba.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    centers, radii, labels, source = hand_spheres(args.batch, rng)
    camera = Crop(
        Camera.preset("icvl"), np.array([0.0, 0.0, DEPTH_MM]), cube_mm=args.cube, size=args.size
    ).crop_camera

    start = time.perf_counter()
    render_spheres(centers, radii, labels, camera, method="fast")  # compile or load cache
    warmup_s = time.perf_counter() - start

    def fast():
        return render_spheres(centers, radii, labels, camera, method="fast")

    def reference():
        return render_spheres(centers, radii, labels, camera, method="reference")

    depth_buf = np.empty((args.batch, camera.height, camera.width), dtype=np.float32)
    parts_buf = np.empty((args.batch, camera.height, camera.width), dtype=np.int8)

    def fast_into():
        render_spheres_into(centers, radii, labels, camera, depth_buf, parts_buf)

    fast_best, fast_median = _best_time(fast, args.repeat)
    into_best, _ = _best_time(fast_into, args.repeat)
    ref_best, _ = _best_time(reference, args.reference_repeat)
    depth_f, parts_f = fast()
    depth_r, parts_r = reference()
    return {
        "fast_hyp_per_s": args.batch / fast_best,
        "reference_hyp_per_s": args.batch / ref_best,
        "ratio": ref_best / fast_best,
        "fast_median_hyp_per_s": args.batch / fast_median,
        "fast_into_hyp_per_s": args.batch / into_best,
        "fast_best_s": fast_best,
        "reference_best_s": ref_best,
        "batch": args.batch,
        "spheres": int(labels.shape[0]),
        "radius_mm": [float(np.min(radii)), float(np.max(radii))],
        "crop_size": args.size,
        "cube_mm": args.cube,
        "hand_depth_mm": DEPTH_MM,
        "mm_per_pixel": DEPTH_MM / camera.fx,
        "hand_pixel_fraction": float(np.mean(depth_f > 0)),
        "max_depth_diff_mm": float(np.max(np.abs(depth_f - depth_r))),
        "label_mismatch_fraction": float(np.mean(parts_f != parts_r)),
        "sphere_source": source,
        "repeat": args.repeat,
        "reference_repeat": args.reference_repeat,
        "numba_threads": numba.get_num_threads(),
        "warmup_s": warmup_s,
        "numba": numba.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--batch", type=int, default=100, help="hypotheses per call (100)")
    parser.add_argument("--size", type=int, default=64, help="crop size in pixels (64)")
    parser.add_argument("--cube", type=float, default=250.0, help="crop cube side in mm (250)")
    parser.add_argument("--repeat", type=int, default=50, help="timed runs of the kernel (50)")
    parser.add_argument(
        "--reference-repeat", type=int, default=2, help="timed runs of the reference (2)"
    )
    parser.add_argument("--threads", type=int, default=0, help="Numba threads (0: default)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    args = parser.parse_args(argv)
    for name in ("batch", "size", "repeat", "reference_repeat"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    result = run(args)
    if args.json:
        print(json.dumps(result))
        return 0
    print(
        f"render_spheres: {result['batch']} hypotheses x {result['spheres']} spheres "
        f"({result['sphere_source']}), {args.size}x{args.size} crop, "
        f"{result['mm_per_pixel']:.1f} mm/px, {result['numba_threads']} threads"
    )
    print(f"{'method':<10} {'hyp/s':>12} {'best s':>10}")
    print(f"{'fast':<10} {result['fast_hyp_per_s']:>12,.0f} {result['fast_best_s']:>10.5f}")
    into_s = result["batch"] / result["fast_into_hyp_per_s"]
    print(f"{'fast_into':<10} {result['fast_into_hyp_per_s']:>12,.0f} {into_s:>10.5f}")
    print(
        f"{'reference':<10} {result['reference_hyp_per_s']:>12,.0f}"
        f" {result['reference_best_s']:>10.5f}"
    )
    print(
        f"ratio {result['ratio']:,.0f}x; max depth difference {result['max_depth_diff_mm']:.2g} mm"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
