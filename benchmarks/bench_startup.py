"""A fresh process's first pose: cold and warm Numba cache, import time, peak memory.

``handsearch run --frames 1`` (the shipped CNN with PSO, N = 100, M = 150, the refined
centre, recombination: what ``make run`` runs, on one frame) in a new Python process,
timed from the shell's side (wall time until the process exits, outputs written):

- ``cold_s``: with an empty Numba cache (``NUMBA_CACHE_DIR`` a fresh directory), so
  every kernel compiles; the cache it writes is then used by
- ``warm_s``: the median of ``--repeat`` processes with that cache (target: 3 s);
- ``import_s``: importing ``handsearch.cli.run`` as the CLI does (``main._handler``: the
  garbage collector paused, then frozen), the share of the warm start
  spent importing (torch, Numba, matplotlib, our modules), median of ``--repeat``;
- ``peak_rss_mb``: the largest resident memory of a warm ``run --frames 1`` process,
  and with ``--full`` also of ``make run``'s command (100 frames) and of ``handsearch
  grid --frames 100`` on ``HS_CO_P`` (target: neither above 1.5 GB).

    python benchmarks/bench_startup.py --json [--repeat 3] [--full]

Wall times depend on the machine's load; compare cold and warm within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HANDSEARCH = [sys.executable, "-m", "handsearch.cli"]


def timed(argv: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall seconds and peak resident memory (MB) of one child process."""
    with tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        child = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(child.pid, 0)  # this child's own rusage
        seconds = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode:
            err.seek(0)
            last = (err.read().decode().strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"{' '.join(argv)} failed: {last}")
    return seconds, usage.ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--full", action="store_true",
        help="also the peak memory of a 100-frame run and grid (minutes)",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-startup-"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(out / "numba")}
    one = [*HANDSEARCH, "run", "--frames", "1", "--quiet", "--force", "--out", str(out / "run")]
    cold, _ = timed(one, env)
    warm = [timed(one, env) for _ in range(args.repeat)]
    importer = ("from handsearch.cli.main import _handler; "
                "_handler('handsearch.cli.run:run_command')")  # fmt: skip
    imports = [timed([sys.executable, "-c", importer], env)[0]
               for _ in range(args.repeat)]  # fmt: skip
    result = {
        "cold_s": round(cold, 2),
        "warm_s": round(statistics.median(s for s, _ in warm), 2),
        "warm_runs_s": [round(s, 2) for s, _ in warm],
        "import_s": round(statistics.median(imports), 2),
        "peak_rss_mb": {"run --frames 1": round(max(m for _, m in warm))},
        "target_warm_s": 3.0,
    }
    if args.full:
        run = [*HANDSEARCH, "run", "--regressor", "cnn", "--optimizer", "pso", "--quiet",
               "--force", "--out", str(out / "run100")]  # fmt: skip
        grid = [*HANDSEARCH, "grid", "--variants", "HS_CO_P", "--frames", "100", "--no-sweep",
                "--quiet", "--out", str(out / "grid")]  # fmt: skip
        result["peak_rss_mb"]["make run (100 frames)"] = round(timed(run, env)[1])
        result["peak_rss_mb"]["grid --frames 100 (HS_CO_P)"] = round(timed(grid, env)[1])
        result["target_peak_rss_mb"] = 1536
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:16} {value}")


if __name__ == "__main__":
    main()
