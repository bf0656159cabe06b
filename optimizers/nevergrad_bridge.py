"""``nevergrad:<Name>``: any Nevergrad optimizer by its registry name, when nevergrad is installed.

``make("nevergrad:NGOpt")``, ``make("nevergrad:CMA")``, ``make("nevergrad:OnePlusOne",
num_workers=4)``... The optional extra installs it: ``pip install 'handsearch[nevergrad]'``;
without it ``make`` raises an ImportError that says so.

Nevergrad searches a normalised space ``z`` with ``x = mean + spread * z``, where mean
and spread are those of the proposal samples (the problem's ``scale`` where the samples
do not spread), so Nevergrad's default unit step is one proposal standard deviation.
Bounds are passed to Nevergrad only when every one is finite (its arrays are either
bounded or not); the loop clips asked points in every case. The budget is passed to the
Nevergrad optimizer (NGOpt chooses its algorithm from it). Each ask returns
``num_workers`` candidates, told together. Randomness comes from a ``RandomState``
seeded from the Generator passed in. Not batched.

Known incompatibility: with NumPy >= 2.4, Nevergrad 1.0.12's meta-model (used by NGOpt
and some other portfolios in low dimension) fails in ``float(array)``; plain members
such as ``CMA``, ``OnePlusOne``, ``DE`` and ``PSO`` work.
"""

from __future__ import annotations

import difflib
from typing import Any

import numpy as np

from handsearch.optimizers._validation import check_positive_int
from handsearch.optimizers.protocol import Optimizer, Problem
from handsearch.optimizers.registry import register_family

__all__ = ["INSTALL_HINT", "NevergradOptimizer"]

INSTALL_HINT = "pip install 'handsearch[nevergrad]'"


def _nevergrad() -> Any:
    try:
        import nevergrad
    except ImportError as exc:
        raise ImportError(
            f"nevergrad:<Name> optimizers need the optional dependency nevergrad, which is not "
            f"installed ({exc}); install it with: {INSTALL_HINT}"
        ) from exc
    return nevergrad


class NevergradOptimizer(Optimizer):
    """Any Nevergrad optimizer (``method``, its registry name) behind ask/tell."""

    def __init__(self, method: str = "NGOpt", num_workers: int = 1) -> None:
        ng = _nevergrad()
        known = ng.optimizers.registry
        if method not in known:
            close = difflib.get_close_matches(str(method), list(known), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ValueError(f"nevergrad has no optimizer {method!r}{hint}")
        self.method = method
        self.num_workers = check_positive_int(num_workers, "num_workers", type(self).__name__)

    def _setup(self, problem: Problem, rng: np.random.Generator, budget: int | None) -> None:
        ng = _nevergrad()
        samples = problem.initial
        spread = samples.std(axis=0) if len(samples) > 1 else np.zeros(problem.dim)
        self.mean_ = samples.mean(axis=0)
        self.spread_ = np.where(spread > 0, spread, problem.scale)
        z0 = (np.clip(self.mean_, problem.lower, problem.upper) - self.mean_) / self.spread_
        bounds: dict[str, np.ndarray] = {}
        if np.isfinite(problem.lower).all() and np.isfinite(problem.upper).all():
            bounds = {
                "lower": (problem.lower - self.mean_) / self.spread_,
                "upper": (problem.upper - self.mean_) / self.spread_,
            }
        param = ng.p.Array(init=z0, **bounds)
        param.random_state = np.random.RandomState(int(rng.integers(2**32)))
        self.ng_ = ng.optimizers.registry[self.method](
            parametrization=param, budget=budget, num_workers=self.num_workers
        )
        self._candidates: list[Any] = []

    def _ask(self) -> np.ndarray:
        self._candidates = [self.ng_.ask() for _ in range(self.num_workers)]
        z = np.array([c.value for c in self._candidates], dtype=np.float64)
        return self.mean_ + self.spread_ * z

    def _tell(self, X: np.ndarray, f: np.ndarray) -> None:
        for candidate, loss in zip(self._candidates, f):
            self.ng_.tell(candidate, float(loss))


def _build(method: str, /, **options: Any) -> Optimizer:
    """``make("nevergrad:<method>", **options)``: the method comes from the name."""
    if options.pop("method", method) != method:
        raise ValueError(f"optimizer 'nevergrad:{method}': option method is set by the name")
    accepted = [k for k in NevergradOptimizer.option_names() if k != "method"]
    for key in options:
        if key not in accepted:
            raise ValueError(
                f"optimizer 'nevergrad:{method}' has no option {key!r}; its options are: "
                f"{', '.join(accepted)}"
            )
    return NevergradOptimizer(method=method, **options)


def _description() -> str:
    try:
        import nevergrad
    except ImportError:
        return (
            f"any Nevergrad optimizer by name, e.g. nevergrad:CMA (not installed: {INSTALL_HINT})"
        )
    return (
        f"any Nevergrad optimizer by name, e.g. nevergrad:CMA "
        f"(nevergrad {nevergrad.__version__}, {len(nevergrad.optimizers.registry)} optimizers)"
    )


register_family("nevergrad", _build, description=_description)
