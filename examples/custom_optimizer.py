"""A complete custom optimizer — simulated annealing — registered by decorator and compared.

Copy this file and edit it. An optimizer subclasses ``Optimizer``, takes its options as
keyword arguments of ``__init__`` (stored under the same names), and writes three
hooks: ``_setup`` (start afresh), ``_ask`` (points to evaluate, ``(P, d)``) and
``_tell`` (their energies). The base class checks shapes and finiteness, clips to the
bounds and tracks the best point; ``minimize`` owns the loop and the budget. Draw every
random number from ``self.rng_`` so the same seed gives the same result.

The same optimizer, packaged with an entry point so that ``pip install`` makes it
visible to ``handsearch optimizers`` without touching this repository, is in
``examples/sa_plugin``.

    python examples/custom_optimizer.py --budget 600 --seeds 5
"""

from __future__ import annotations

import argparse

import numpy as np

from handsearch.optimizers import Optimizer, minimize, register
from handsearch.optimizers.testfunctions import ROSENBROCK


# --- the optimizer --------------------------------------------------------------------
@register("sa-example")
class SimulatedAnnealing(Optimizer):
    """Simulated annealing: Gaussian moves, Metropolis acceptance, geometric cooling."""

    def __init__(self, step: float = 0.3, t0: float = 0.1, cooling: float = 0.98) -> None:
        if not step > 0 or not t0 > 0 or not 0 < cooling <= 1:
            raise ValueError(f"SimulatedAnnealing: need step > 0, t0 > 0, 0 < cooling <= 1, "
                             f"got step={step}, t0={t0}, cooling={cooling}")  # fmt: skip
        self.step, self.t0, self.cooling = step, t0, cooling

    def _setup(self, problem, rng, budget):
        self.x_, self.f_, self.temperature_ = None, None, None

    def _ask(self):
        if self.x_ is None:  # first round: score the proposal's samples
            return self.problem_.initial
        move = self.step * self.problem_.scale * self.rng_.standard_normal(self.problem_.dim)
        return (self.x_ + move)[None, :]

    def _tell(self, X, f):
        if self.x_ is None:  # start at the best sample; temperature from their spread
            i = int(np.argmin(f))
            self.x_, self.f_ = X[i], f[i]
            self.temperature_ = self.t0 * (float(np.std(f)) or 1.0)
            return
        delta = f[0] - self.f_
        if delta < 0 or self.rng_.random() < np.exp(-delta / self.temperature_):
            self.x_, self.f_ = X[0], f[0]
        self.temperature_ *= self.cooling


# --- a comparison at equal budget -----------------------------------------------------
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=600, help="energy evaluations per run")
    parser.add_argument("--seeds", type=int, default=5, help="runs per optimizer")
    parser.add_argument("--dim", type=int, default=5, help="dimension of the Rosenbrock problem")
    args = parser.parse_args()

    for name in ["naive", "random", "pso", "sa-example"]:
        finals = []
        for seed in range(args.seeds):
            problem = ROSENBROCK.problem(args.dim, np.random.default_rng(seed), m=100)
            finals.append(minimize(name, problem, args.budget, rng=seed).f)
        print(f"{name:<12} mean final energy {np.mean(finals):10.4f} over {args.seeds} seeds")


if __name__ == "__main__":
    main()
