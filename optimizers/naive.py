"""Naive optimisation: evaluate the proposal's M samples and keep the argmin (thesis §5.3.1).

The thesis' brute force. One round: the single ask returns all M initial samples (the
loop truncates it to the budget, so with budget < M only the first ``budget`` samples
are scored), the tell picks the best, and the optimizer stops. Spending more budget
than M is impossible by construction: draw more samples from the proposal instead.
"""

from __future__ import annotations

import numpy as np

from handsearch.optimizers.protocol import BatchProblem, Optimizer
from handsearch.optimizers.registry import register

__all__ = ["Naive"]


@register("naive")
class Naive(Optimizer):
    """Evaluate the M proposal samples once and keep the best (the thesis' brute force)."""

    batched = True

    def _setup_batch(
        self, batch: BatchProblem, rng: np.random.Generator, budget: int | None
    ) -> None:
        self._done = False

    def _ask_batch(self) -> np.ndarray:
        return self.batch_.initial

    def _tell_batch(self, X: np.ndarray, F: np.ndarray) -> None:
        self._done = True  # the base class has kept the argmin

    def _is_stopped(self) -> bool:
        return getattr(self, "_done", False)
