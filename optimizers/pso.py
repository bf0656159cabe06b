"""Inertia-weight particle swarm optimisation (Shi & Eberhart 1998): thesis eqs. 5.3–5.4, Alg. 1.

Per particle i, with U1, U2 ~ U(0, 1) drawn per particle and dimension::

    v_i <- w v_i + c1 U1 (pbest_i - y_i) + c2 U2 (gbest - y_i)      (5.3, with inertia w)
    v_i <- clip(v_i, -vmax * scale, +vmax * scale)                   (per-dimension clamp)
    y_i <- clip(y_i + v_i, lower, upper)                             (5.4, then the bounds)

then ``pbest_i`` is replaced when the new energy is strictly lower, and ``gbest`` is the
best ``pbest`` (the first on ties) — Algorithm 1 of the thesis, global-best topology.

Swarm and budget. The swarm is the first ``S = min(swarm_size, M)`` proposal samples,
with zero initial velocity, so the first evaluation is exactly the naive optimizer's on
those S samples. That initial evaluation counts against the budget: a budget N gives
``nIter = N // S`` evaluations of the swarm (the initial one and ``nIter - 1`` moves),
plus a last partial round of ``N % S`` particles when S does not divide N. The
thesis' fair comparison ``nIter × S = M`` (S = 30, nIter = 5, M = 150) is therefore
``minimize("pso", problem, budget=M)`` against ``minimize("naive", ...)`` on the same
M samples. (Algorithm 1 is silent on whether the initial swarm is scored; it must be,
for pbest to exist, so here it is counted.)

Defaults. The thesis does not give w, c1, c2; we use the standard ``w = 0.7298``,
``c1 = c2 = 1.49618`` (Eberhart & Shi 2000: Clerc's constriction coefficients written
as an inertia weight, convergent without a velocity clamp). ``vmax = 1`` clamps a step
to one ``scale`` per dimension — the size of the proposal's own uncertainty — so the
refinement stays in the neighbourhood the regressor believes in.

:class:`PSO` is natively batched: B problems advance together, every update is one
NumPy expression over ``(B, S, d)`` arrays, with no Python loop over particles or
problems. The random numbers are drawn as ``rng.uniform(0, 1, (B, S, d))``, U1 before
U2, so a batch of one consumes exactly the stream that ``pyswarms`` would (see
:mod:`handsearch.optimizers.pso_pyswarms`).
"""

from __future__ import annotations

import numba
import numpy as np

from handsearch.optimizers._validation import check_nonnegative, check_positive, check_positive_int
from handsearch.optimizers.protocol import BatchProblem, Optimizer
from handsearch.optimizers.registry import register

__all__ = ["PSO"]


@numba.njit(cache=True)
def _move_swarms(x, v, pbest, gbest, u, w, c1, c2, vclamp, lower, upper, bounded):
    """Eqs. 5.3-5.4 in place on ``(B, S, d)`` swarms: ``v`` then ``x``.

    The same operations, in the same order, as the NumPy form
    ``w*v + (c1*U1)*(pbest - x) + (c2*U2)*(gbest - x)``, then the clamps; ``vclamp``,
    ``lower`` and ``upper`` are ``(B, 1, d)``, ``gbest`` ``(B, d)``.
    """
    n_b, n_s, n_d = x.shape
    for b in range(n_b):
        for i in range(n_s):
            for k in range(n_d):
                xi = x[b, i, k]
                vi = w * v[b, i, k] + (c1 * u[0, b, i, k]) * (pbest[b, i, k] - xi)
                vi = vi + (c2 * u[1, b, i, k]) * (gbest[b, k] - xi)
                vmax = vclamp[b, 0, k]
                vi = max(vi, -vmax)
                vi = min(vi, vmax)
                v[b, i, k] = vi
                xi = xi + vi
                if bounded:
                    xi = min(max(xi, lower[b, 0, k]), upper[b, 0, k])
                x[b, i, k] = xi


@numba.njit(cache=True)
def _tell_swarms(X, F, x, pbest_x, pbest_f):
    """The told points ``X (B, k, d)`` become the swarms' first k positions; pbest in place.

    A particle's best is replaced only when the new energy is strictly lower.
    """
    n_d = X.shape[2]
    for b in range(F.shape[0]):
        for i in range(F.shape[1]):
            better = F[b, i] < pbest_f[b, i]
            if better:
                pbest_f[b, i] = F[b, i]
            for k in range(n_d):  # element loops: slice assignment costs a view per row
                x[b, i, k] = X[b, i, k]
                if better:
                    pbest_x[b, i, k] = X[b, i, k]


@register("pso")
class PSO(Optimizer):
    """Inertia-weight PSO (eqs. 5.3-5.4), swarm from the proposal samples, velocity clamp."""

    batched = True

    def __init__(
        self,
        swarm_size: int = 30,
        w: float = 0.7298,
        c1: float = 1.49618,
        c2: float = 1.49618,
        vmax: float = 1.0,
    ) -> None:
        owner = type(self).__name__
        self.swarm_size = check_positive_int(swarm_size, "swarm_size", owner)
        self.w = check_nonnegative(w, "w", owner)
        self.c1 = check_nonnegative(c1, "c1", owner)
        self.c2 = check_nonnegative(c2, "c2", owner)
        self.vmax = check_positive(vmax, "vmax", owner, allow_inf=True)

    def initial_needed(self, budget: int) -> int:
        """The swarm: the first ``min(swarm_size, budget)`` samples."""
        return min(self.swarm_size, budget)

    def _setup_batch(
        self, batch: BatchProblem, rng: np.random.Generator, budget: int | None
    ) -> None:
        S = min(self.swarm_size, batch.initial.shape[1])
        self.lower_ = batch.lower[:, None, :]
        self.upper_ = batch.upper[:, None, :]
        self.position_ = np.clip(batch.initial[:, :S], self.lower_, self.upper_)
        self.velocity_ = np.zeros_like(self.position_)
        self.vclamp_ = self.vmax * batch.scale[:, None, :]
        self.pbest_x_ = self.position_.copy()
        self.pbest_f_ = np.full(self.position_.shape[:2], np.inf)
        self._moved = True  # the initial swarm is asked as it is
        self._bounded = bool(np.isfinite(self.lower_).any() or np.isfinite(self.upper_).any())

    @property
    def gbest_x_(self) -> np.ndarray:
        """``(B, d)``: each problem's global best position (the best point told)."""
        return self._best_x

    @property
    def gbest_f_(self) -> np.ndarray:
        """``(B,)``: each problem's global best energy."""
        return self._best_f

    def _ask_batch(self) -> np.ndarray:
        if not self._moved:
            self._move()
        self._moved = False
        return self.position_

    def _move(self) -> None:
        """One update of eqs. 5.3-5.4 for every particle of every problem, in place.

        Written as in-place ufuncs for speed, in the same floating-point order as
        ``w*v + (c1*U1)*(pbest - y) + (c2*U2)*(gbest - y)``, which is pyswarms' order.
        One ``rng.random((2, B, S, d))`` gives the same numbers as pyswarms' two
        ``uniform(0, 1, (S, d))`` draws when B = 1. One Numba loop does the
        arithmetic, in NumPy's order and rounding (no fast-math), without temporaries.
        """
        x = self.position_
        u = self.rng_.random((2, *x.shape))  # U1 then U2, each filled in C order
        _move_swarms(x, self.velocity_, self.pbest_x_, self._best_x, u, self.w, self.c1,
                     self.c2, self.vclamp_, self.lower_, self.upper_, self._bounded)  # fmt: skip

    def _tell_batch(self, X: np.ndarray, F: np.ndarray) -> None:
        # X may be a prefix of the swarm when the budget ran out
        _tell_swarms(X, F, self.position_, self.pbest_x_, self.pbest_f_)
        # gbest is the best point told so far, which the base class already keeps (the
        # first particle on ties, as in pyswarms' Star topology): see `gbest_x_`.
