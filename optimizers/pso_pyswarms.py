"""The same inertia PSO as :mod:`~handsearch.optimizers.pso`, driven through ``pyswarms.backend``.

A reference implementation to check ours against: the swarm state is a
``pyswarms.backend.swarms.Swarm``, and the update is pyswarms' own
``compute_velocity`` (velocity handler ``"unmodified"``, i.e. clamp only),
``compute_position`` (boundary handler ``"nearest"``, i.e. clip), ``compute_pbest`` and
the ``Star`` (global-best) topology. Options, defaults, swarm initialisation and the
budget-to-nIter mapping are those of :class:`~handsearch.optimizers.pso.PSO`.

Random numbers. pyswarms draws U1 and U2 from NumPy's *global* legacy generator; to
keep the project's seeding rule (every random number from the Generator passed in),
the two draws inside ``compute_velocity`` are routed to ``rng.uniform`` for the
duration of the call. Because :class:`PSO` draws the same numbers in the same order,
both give the same trajectory for the same seed, to the last bit; a test holds them to
it. The routing swaps one module attribute of pyswarms for the call, so this variant
is not thread-safe; it is for cross-checking, not for speed (no batching, one
problem at a time).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np

from handsearch.optimizers.protocol import Problem
from handsearch.optimizers.pso import PSO
from handsearch.optimizers.registry import register

__all__ = ["PyswarmsPSO"]


class _RandomFrom:
    """Stands in for ``numpy.random`` with ``uniform`` drawn from a Generator."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def uniform(self, low: float = 0.0, high: float = 1.0, size: Any = None) -> np.ndarray:
        return self._rng.uniform(low, high, size)

    def __getattr__(self, name: str) -> Any:
        return getattr(np.random, name)


class _NumpyWith:
    """Stands in for the ``numpy`` module with ``random`` replaced."""

    def __init__(self, random: _RandomFrom) -> None:
        self.random = random

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)


@contextlib.contextmanager
def _pyswarms_draws_from(rng: np.random.Generator) -> Iterator[None]:
    from pyswarms.backend import operators

    saved = operators.np
    operators.np = _NumpyWith(_RandomFrom(rng))
    try:
        yield
    finally:
        operators.np = saved


@register("pso-pyswarms")
class PyswarmsPSO(PSO):
    """The same inertia PSO through pyswarms.backend, to check `pso` against (not batched)."""

    batched = False

    def _setup(self, problem: Problem, rng: np.random.Generator, budget: int | None) -> None:
        # imported here, not at module level: pyswarms is only needed by those who use it
        from pyswarms.backend.handlers import BoundaryHandler, VelocityHandler
        from pyswarms.backend.swarms import Swarm
        from pyswarms.backend.topology import Star

        S = min(self.swarm_size, problem.initial.shape[0])
        position = np.clip(problem.initial[:S], problem.lower, problem.upper)
        swarm = Swarm(
            position=position,
            velocity=np.zeros_like(position),
            options={"w": self.w, "c1": self.c1, "c2": self.c2},
        )
        swarm.pbest_pos = position.copy()
        swarm.pbest_cost = np.full(S, np.inf)
        swarm.best_pos = position[0].copy()
        swarm.best_cost = np.inf
        self.swarm_ = swarm
        self.clamp_ = (-self.vmax * problem.scale, self.vmax * problem.scale)
        self.bounds_ = (problem.lower, problem.upper) if problem.bounded else None
        self._topology = Star()
        self._vh = VelocityHandler(strategy="unmodified")
        self._bh = BoundaryHandler(strategy="nearest")
        self._moved = True

    def _ask(self) -> np.ndarray:
        from pyswarms.backend import operators

        swarm = self.swarm_
        if not self._moved:
            with _pyswarms_draws_from(self.rng_):
                swarm.velocity = operators.compute_velocity(swarm, self.clamp_, self._vh)
            swarm.position = operators.compute_position(swarm, self.bounds_, self._bh)
        self._moved = False
        return swarm.position

    def _tell(self, X: np.ndarray, f: np.ndarray) -> None:
        from pyswarms.backend import operators

        swarm = self.swarm_
        k = len(X)  # a prefix of the swarm when the budget ran out
        swarm.position = swarm.position.copy()
        swarm.position[:k] = X
        cost = np.full(swarm.n_particles, np.inf)
        cost[:k] = f
        swarm.current_cost = cost
        swarm.pbest_pos, swarm.pbest_cost = operators.compute_pbest(swarm)
        swarm.best_pos, swarm.best_cost = self._topology.compute_gbest(swarm)
