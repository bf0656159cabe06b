"""Wall time of one grid on the three ways to run it: --jobs 1, --jobs 2, a local Ray of 2 CPUs.

The grid is ``--frames`` frames (default 40) of the built-in third-person test set
and four variants (default ``HierForest,HS_FO_N,HS_FO_P,HS_CO_P`` at N=100, M=150, the
grid's defaults), each run as its own ``handsearch grid`` command into a fresh
output directory, as a user would run it: ``wall_s`` includes everything a command
pays — imports, spawning workers or starting Ray, loading models, compiling kernels.
The three grids must give the same errors (``max_error_diff_mm``), as
``tests/test_scale_ray.py`` holds on a small grid.

``tasks`` and ``task_s`` (the mean seconds of one task of 4 frames, per variant) are
what a paper estimate for a larger set needs: wall ≈ tasks × task_s / cores.

    python benchmarks/bench_backends.py --json
    python benchmarks/bench_backends.py --frames 2 --N 2 --M 4   # a smoke test

Run it on an otherwise idle machine: the JSON records the load average at the start.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from handsearch.data.sources import load_frames
from handsearch.search.grid import BATCH

DATA = "synthetic:third:test"
VARIANTS = "HierForest,HS_FO_N,HS_FO_P,HS_CO_P"
#: name -> the command line's backend flags
RUNS = {
    "jobs1": ["--jobs", "1"],
    "jobs2": ["--jobs", "2"],
    "ray2": ["--backend", "ray", "--jobs", "2"],
}


def _time_grid(args: argparse.Namespace, flags: list[str], out: Path) -> tuple[dict, np.ndarray]:
    """Run ``handsearch grid`` with ``flags``; its timings and its errors (cells, frames, 21)."""
    command = [sys.executable, "-m", "handsearch.cli", "grid", "--data", DATA, "--variants",
               args.variants, "--frames", str(args.frames), "--N", str(args.N), "--M",
               str(args.M), "--no-sweep", "--out", str(out), "--quiet", *flags]  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if done.returncode:
        sys.exit(f"bench_backends: {' '.join(flags)} failed: {done.stderr.strip()[-2000:]}")
    task_s, errors = {}, []
    for key in args.variants.split(","):
        metrics = json.loads((out / "cells" / f"{key}.json").read_text())
        task_s[key] = metrics["ms_per_frame"] * BATCH / 1000
        workers = metrics["jobs"]
        with np.load(out / "cells" / f"{key}.npz") as arrays:
            errors.append(arrays["errors"])
    return {"workers": workers, "wall_s": wall, "task_s": task_s}, np.stack(errors)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--N", type=int, default=100)
    parser.add_argument("--M", type=int, default=150)
    parser.add_argument("--variants", default=VARIANTS, help="comma-separated variants")
    args = parser.parse_args()
    cells = args.variants.split(",")
    result: dict = {"frames": args.frames, "cells": cells, "N": args.N, "M": args.M,
                    "cpu_count": os.cpu_count(), "load_avg_1min": os.getloadavg()[0],
                    "tasks": len(cells) * -(-args.frames // BATCH)}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("HANDSEARCH_CACHE", str(Path(tmp) / "cache"))
        load_frames(DATA, args.frames)  # the test set's cache, built once, before any timing
        errors = {}
        for name, flags in RUNS.items():
            result[name], errors[name] = _time_grid(args, flags, Path(tmp) / name)
    result["max_error_diff_mm"] = max(float(np.abs(e - errors["jobs1"]).max())
                                      for e in errors.values())  # fmt: skip
    if args.json:
        print(json.dumps(result))
        return
    for name, flags in RUNS.items():
        r = result[name]
        print(f"{' '.join(flags):<22} {r['workers']} workers  {r['wall_s']:8.1f} s wall")
    print(f"{result['tasks']} tasks; max error difference {result['max_error_diff_mm']:.2g} mm")


if __name__ == "__main__":
    main()
