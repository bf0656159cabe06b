"""Optimizer benchmark: PSO and CMA-ES against their libraries, final energies at equal budgets.

1. Overhead. On the same cheap energy (the sphere in d = 15, the size of a finger
   layer), the time per PSO iteration *outside* the energy — the optimizer's own
   cost — of ``minimize("pso", ...)`` against ``pyswarms.single.GlobalBestPSO``, with
   the same swarm (S = 30, initial positions from the same samples), options and
   velocity clamp; energy time is measured around each call and subtracted. Each is
   the best of ``--repeat`` interleaved runs in this process, and ``ratio`` = pso / pyswarms.
   ``pso_batched_us_per_problem_iter`` is the same for ``minimize_batch("pso", ...)``
   over ``--batch`` problems at once (the HSO pipeline's N chains), per problem.
2. Batched CMA-ES. Microseconds per problem (a whole search), energy time subtracted, of
   ``minimize_batch("cma", ...)`` (natively batched) against ``minimize_batch("cma-ref",
   ...)`` (one ``cma.CMAEvolutionStrategy`` per problem) on a batch like one HSO layer's:
   ``--cma-batch`` problems (default 400: 4 frames × 100 chains) of dimension
   ``--cma-dim`` (3, one joint) on the sphere, budget ``--cma-budget`` (150) each, best
   of ``--cma-repeat``; ``cma_speedup`` = cma-ref / cma.
3. Final energies, mean over ``--seeds`` problems, of every built-in at the same
   budget (a) on standard test functions (d = ``--dim``; M = budget proposal samples
   Gaussian around a point 1 away from the minimum in every coordinate, scale 1) and
   (b) on a real partial-pose problem: layer 1 (the five PIP joints, d = 15) of
   synthetic third-person frames, silver energy, proposal = ground truth + N(0, 15 mm)
   per coordinate, M = budget = 150 (the thesis' S = 30 × nIter = 5), scale 10 mm;
   ``partial_pose_error_mm`` is the mean PIP error of the result against the ground truth.

    python benchmarks/bench_optimizers.py            # tables
    python benchmarks/bench_optimizers.py --json     # one JSON object
    python benchmarks/bench_optimizers.py --iters 2 --repeat 1 --batch 2 --cma-batch 4 \
        --cma-repeat 1 --cma-budget 20 --budget 20 --seeds 2 --frames 1 --pose-budget 20  # smoke
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable

import numpy as np
import pyswarms

from handsearch.optimizers import BatchProblem, Problem, minimize, minimize_batch
from handsearch.optimizers.testfunctions import FUNCTIONS, SPHERE

BUILTINS = ["naive", "pso", "pso-pyswarms", "cma", "cma-ref", "random", "random-fixed"]
PSO_OPTIONS = {"w": 0.7298, "c1": 1.49618, "c2": 1.49618}
SWARM, OVERHEAD_DIM, VMAX = 30, 15, 1.0


class TimedEnergy:
    """Wraps an energy and accumulates the seconds spent inside it."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        self.fn, self.seconds = fn, 0.0

    def __call__(self, X: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        out = self.fn(X)
        self.seconds += time.perf_counter() - start
        return out


def _best_of(repeat: int, run: Callable[[], tuple[float, float]]) -> float:
    """Smallest (total - energy) seconds over ``repeat`` runs."""
    return min(total - energy for total, energy in (run() for _ in range(repeat)))


def overhead(iters: int, repeat: int, batch: int) -> dict:
    """Microseconds per iteration spent outside the energy: pso, pyswarms, batched pso."""
    from pyswarms.single import GlobalBestPSO

    rng = np.random.default_rng(0)
    initial = rng.normal(1.0, 1.0, (SWARM, OVERHEAD_DIM))
    budget = SWARM * iters  # iters swarm evaluations each

    def ours() -> tuple[float, float]:
        energy = TimedEnergy(SPHERE)
        problem = Problem(energy=energy, initial=initial, scale=1.0)
        start = time.perf_counter()
        minimize("pso", problem, budget, rng=0, vmax=VMAX, **PSO_OPTIONS)
        return time.perf_counter() - start, energy.seconds

    def theirs() -> tuple[float, float]:
        energy = TimedEnergy(SPHERE)
        np.random.seed(0)  # noqa: NPY002  (pyswarms draws from the global generator)
        swarm = GlobalBestPSO(
            n_particles=SWARM,
            dimensions=OVERHEAD_DIM,
            options=dict(PSO_OPTIONS),
            init_pos=initial.copy(),
            velocity_clamp=(-VMAX, VMAX),
        )
        start = time.perf_counter()
        swarm.optimize(energy, iters=iters, verbose=False)
        return time.perf_counter() - start, energy.seconds

    def batched() -> tuple[float, float]:
        energy = TimedEnergy(SPHERE)
        problems = BatchProblem(energy=energy, initial=np.stack([initial] * batch), scale=1.0)
        start = time.perf_counter()
        minimize_batch("pso", problems, budget, rng=0, vmax=VMAX, **PSO_OPTIONS)
        return time.perf_counter() - start, energy.seconds

    ours(), theirs(), batched()  # warm up imports and caches
    # interleaved, so that a change of load on the machine hits both sides alike
    best = {run: np.inf for run in (ours, theirs, batched)}
    for _ in range(repeat):
        for run in best:
            best[run] = min(best[run], _best_of(1, run))
    pso_us, pyswarms_us = 1e6 * best[ours] / iters, 1e6 * best[theirs] / iters
    batched_us = 1e6 * best[batched] / iters / batch
    return {
        "pso_overhead_us_per_iter": round(pso_us, 2),
        "pyswarms_overhead_us_per_iter": round(pyswarms_us, 2),
        "ratio": round(pso_us / pyswarms_us, 4),
        "pso_batched_us_per_problem_iter": round(batched_us, 3),
        "batched_speedup_vs_pyswarms": round(pyswarms_us / batched_us, 1),
        "overhead_setup": {
            "energy": f"sphere, d = {OVERHEAD_DIM}",
            "swarm_size": SWARM,
            "iterations": iters,
            "batch": batch,
            "repeat": repeat,
        },
    }


def cma_batched(batch: int, dim: int, budget: int, repeat: int) -> dict:
    """Microseconds per problem outside the energy: batched ``cma`` against ``cma-ref``."""
    initial = np.random.default_rng(0).normal(1.0, 1.0, (batch, 30, dim))

    def run(name: str) -> tuple[float, float]:
        energy = TimedEnergy(SPHERE)
        problems = BatchProblem(energy=energy, initial=initial, scale=1.0)
        start = time.perf_counter()
        minimize_batch(name, problems, budget, rng=0)
        return time.perf_counter() - start, energy.seconds

    run("cma"), run("cma-ref")  # warm up imports (cma pulls in scipy.stats) and caches
    ours = 1e6 * _best_of(repeat, lambda: run("cma")) / batch
    ref = 1e6 * _best_of(repeat, lambda: run("cma-ref")) / batch
    return {
        "cma_us_per_problem": round(ours, 2),
        "cma_ref_us_per_problem": round(ref, 2),
        "cma_speedup": round(ref / ours, 1),
        "cma_setup": {
            "energy": f"sphere, d = {dim}",
            "batch": batch,
            "budget": budget,
            "repeat": repeat,
        },
    }


def test_functions(dim: int, budget: int, seeds: int) -> dict:
    """Mean final energy per test function and optimizer, ``seeds`` problems each."""
    table: dict[str, dict[str, float]] = {}
    for name, fn in FUNCTIONS.items():
        problems = fn.batch_problem(seeds, dim, np.random.default_rng(1), m=budget, shift=1.0)
        table[name] = {"best_initial_sample": float(fn(problems.initial).min(axis=1).mean())}
        for opt in BUILTINS:
            results = minimize_batch(opt, problems, budget, rng=0)
            table[name][opt] = float(np.mean([r.f for r in results]))
    return table


def partial_pose(frames: int, budget: int, seeds: int) -> tuple[dict, dict] | str:
    """Layer-1 (PIP) search on synthetic frames: mean silver energy and PIP error per optimizer."""
    try:
        from handsearch.data.synthetic import SyntheticConfig, generate_frames
        from handsearch.energy.silver import SilverEnergy
        from handsearch.hand import LAYERS
    except ImportError as exc:  # the energies are written in parallel with this benchmark
        return f"skipped: {exc}"
    ids = np.asarray(LAYERS[1])
    problems, truths = [], []
    rng = np.random.default_rng(2)
    for frame in generate_frames(frames, SyntheticConfig(view="third"), seed=0):
        silver = SilverEnergy(frame)
        truth = frame.joints[ids].reshape(-1)

        def energy(X: np.ndarray, silver: SilverEnergy = silver) -> np.ndarray:
            return silver(X.reshape(len(X), len(ids), 3), ids)

        for _ in range(seeds):
            initial = truth + rng.normal(0.0, 15.0, (budget, truth.size))
            problems.append(Problem(energy=energy, initial=initial, scale=10.0))
            truths.append(truth)
    batch = BatchProblem.from_problems(problems)
    truths_arr = np.array(truths)

    def error_mm(x: np.ndarray) -> float:
        """Mean PIP error (mm) of points ``(B, ..., 15)`` against each problem's truth."""
        offsets = x - truths_arr.reshape((len(x),) + (1,) * (x.ndim - 2) + (-1,))
        return float(np.linalg.norm(offsets.reshape(*x.shape[:-1], len(ids), 3), axis=-1).mean())

    energies = {"best_initial_sample": float(batch.energy(batch.initial).min(axis=1).mean())}
    errors = {"proposal_samples": error_mm(batch.initial)}
    for opt in BUILTINS:
        results = minimize_batch(opt, batch, budget, rng=0)
        energies[opt] = float(np.mean([r.f for r in results]))
        errors[opt] = error_mm(np.array([r.x for r in results]))
    return energies, errors


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--iters", type=int, default=200, help="PSO iterations for the overhead")
    parser.add_argument("--repeat", type=int, default=5, help="overhead runs, best kept")
    parser.add_argument("--batch", type=int, default=100, help="problems in the batched run")
    parser.add_argument("--cma-batch", type=int, default=400, help="problems, batched CMA-ES")
    parser.add_argument("--cma-dim", type=int, default=3, help="dimension, batched CMA-ES")
    parser.add_argument("--cma-budget", type=int, default=150, help="budget, batched CMA-ES")
    parser.add_argument("--cma-repeat", type=int, default=3, help="CMA-ES runs, best kept")
    parser.add_argument("--dim", type=int, default=5, help="test-function dimension")
    parser.add_argument("--budget", type=int, default=300, help="test-function budget")
    parser.add_argument("--pose-budget", type=int, default=150, help="partial-pose budget (M)")
    parser.add_argument("--seeds", type=int, default=5, help="problems per mean")
    parser.add_argument("--frames", type=int, default=3, help="synthetic frames, part (b)")
    args = parser.parse_args(argv)

    report: dict = {
        "benchmark": "optimizers",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pyswarms": pyswarms.__version__,
    }
    report.update(overhead(args.iters, args.repeat, args.batch))
    report.update(cma_batched(args.cma_batch, args.cma_dim, args.cma_budget, args.cma_repeat))
    final = test_functions(args.dim, args.budget, args.seeds)
    pose = partial_pose(args.frames, args.pose_budget, args.seeds)
    if isinstance(pose, str):
        final["partial_pose_layer1"] = {"status": pose}
    else:
        final["partial_pose_layer1"], report["partial_pose_error_mm"] = pose
    report["final_energy"] = final
    report["final_energy_setup"] = {
        "test_functions": {"dim": args.dim, "budget": args.budget, "seeds": args.seeds},
        "partial_pose_layer1": {
            "joints": "PIPs (layer 1), d = 15",
            "budget": args.pose_budget,
            "frames": args.frames,
            "seeds_per_frame": args.seeds,
            "proposal": "ground truth + N(0, 15 mm)",
            "scale_mm": 10.0,
        },
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"pso overhead {report['pso_overhead_us_per_iter']:.1f} us/iter, pyswarms "
        f"{report['pyswarms_overhead_us_per_iter']:.1f} us/iter, ratio {report['ratio']:.3f}; "
        f"batched pso {report['pso_batched_us_per_problem_iter']:.2f} us per problem-iteration"
    )
    print(
        f"cma {report['cma_us_per_problem']:.1f} us per problem, cma-ref "
        f"{report['cma_ref_us_per_problem']:.1f} us per problem (batch of "
        f"{args.cma_batch}, d {args.cma_dim}, budget {args.cma_budget}): "
        f"{report['cma_speedup']:.1f}x"
    )
    for fn, row in final.items():
        cells = "  ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
        )
        print(f"{fn:<20} {cells}")
    if "partial_pose_error_mm" in report:
        cells = "  ".join(f"{k}={v:.1f}" for k, v in report["partial_pose_error_mm"].items())
        print(f"{'PIP error (mm)':<20} {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
