"""Simulated annealing for handsearch, registered through the handsearch.optimizers entry point.

The same optimizer as ``examples/custom_optimizer.py`` (read that file for the
walk-through); here it is not decorated with ``@register``: the entry point ``sa`` in
``pyproject.toml`` registers it when handsearch first looks up its optimizers.
"""

from __future__ import annotations

import numpy as np

from handsearch.optimizers import Optimizer

__all__ = ["SimulatedAnnealing"]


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
