"""Standard optimisation test functions with known minima, and problems built on them.

Each function maps points ``(..., d) -> (...)``, so the same function is a
:class:`Problem` energy ``(P, d) -> (P,)`` and a :class:`BatchProblem` energy
``(B, P, d) -> (B, P)``. :meth:`TestFunction.problem` makes a search like the HSO one:
proposal samples Gaussian around a point ``shift`` away from the minimum in every
coordinate, with ``scale`` equal to their spread. Used by the tests and by
``benchmarks/bench_optimizers.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from handsearch.optimizers.protocol import BatchProblem, Problem

__all__ = ["ACKLEY", "FUNCTIONS", "RASTRIGIN", "ROSENBROCK", "SPHERE", "TestFunction"]


@dataclass(frozen=True)
class TestFunction:
    """A test function: ``fn``, its usual domain per coordinate, argmin and minimum."""

    __test__ = False  # not a pytest test class

    name: str
    fn: Callable[[np.ndarray], np.ndarray]
    domain: tuple[float, float]
    argmin_value: float = 0.0
    f_min: float = 0.0

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return self.fn(np.asarray(X, dtype=np.float64))

    def argmin(self, d: int) -> np.ndarray:
        """The minimiser in dimension d."""
        return np.full(d, self.argmin_value)

    def _samples(self, lead: tuple[int, ...], d: int, m: int, shift: float, spread: float, rng):
        centre = self.argmin(d) + shift
        return centre + spread * rng.standard_normal(lead + (m, d))

    def problem(
        self,
        d: int,
        rng: np.random.Generator,
        *,
        m: int = 30,
        shift: float = 1.0,
        spread: float = 1.0,
        bounded: bool = False,
    ) -> Problem:
        """A problem in dimension d: m samples ``N(argmin + shift, spread^2)``, scale ``spread``."""
        lo, hi = self.domain if bounded else (None, None)
        return Problem(
            energy=self,
            initial=self._samples((), d, m, shift, spread, rng),
            scale=spread,
            lower=lo,
            upper=hi,
        )

    def batch_problem(
        self,
        b: int,
        d: int,
        rng: np.random.Generator,
        *,
        m: int = 30,
        shift: float = 1.0,
        spread: float = 1.0,
        bounded: bool = False,
    ) -> BatchProblem:
        """B problems like :meth:`problem`, scored by the function in one call."""
        lo, hi = self.domain if bounded else (None, None)
        return BatchProblem(
            energy=self,
            initial=self._samples((b,), d, m, shift, spread, rng),
            scale=spread,
            lower=lo,
            upper=hi,
        )

    @property
    def label(self) -> str:
        """Its name in error messages."""
        return self.name


def _sphere(X: np.ndarray) -> np.ndarray:
    return np.sum(X**2, axis=-1)


def _rosenbrock(X: np.ndarray) -> np.ndarray:
    a, b = X[..., :-1], X[..., 1:]
    return np.sum(100.0 * (b - a**2) ** 2 + (1.0 - a) ** 2, axis=-1)


def _rastrigin(X: np.ndarray) -> np.ndarray:
    return 10.0 * X.shape[-1] + np.sum(X**2 - 10.0 * np.cos(2 * np.pi * X), axis=-1)


def _ackley(X: np.ndarray) -> np.ndarray:
    r = np.sqrt(np.mean(X**2, axis=-1))
    c = np.mean(np.cos(2 * np.pi * X), axis=-1)
    return -20.0 * np.exp(-0.2 * r) - np.exp(c) + 20.0 + np.e


SPHERE = TestFunction("sphere", _sphere, (-5.12, 5.12))
ROSENBROCK = TestFunction("rosenbrock", _rosenbrock, (-5.0, 10.0), argmin_value=1.0)
RASTRIGIN = TestFunction("rastrigin", _rastrigin, (-5.12, 5.12))
ACKLEY = TestFunction("ackley", _ackley, (-32.768, 32.768))

FUNCTIONS: dict[str, TestFunction] = {f.name: f for f in (SPHERE, ROSENBROCK, RASTRIGIN, ACKLEY)}
