"""Input checks shared by the optimizer protocol: arrays, options, seeds and budgets.

Every check raises at the boundary with a message that names the argument, the owner
(a problem, an optimizer, an energy) and what was expected, scikit-learn style, so that
a mistake surfaces where it was made rather than deep inside a search.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = [
    "all_finite",
    "as_generator",
    "callable_name",
    "check_budget",
    "check_fraction",
    "check_nonnegative",
    "check_positive",
    "check_positive_int",
    "first_bad",
]


def as_generator(rng: Any, *, owner: str = "rng") -> np.random.Generator:
    """A ``numpy.random.Generator`` from a Generator, an int seed or a SeedSequence.

    ``None`` is refused on purpose: the project's convention is that every stochastic
    function is seeded explicitly, so that the same seed gives the same result.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (numbers.Integral, np.random.SeedSequence)) and not isinstance(rng, bool):
        return np.random.default_rng(rng)
    raise TypeError(
        f"{owner} must be a numpy.random.Generator, an int seed or a numpy.random.SeedSequence, "
        f"got {type(rng).__name__}"
    )


def check_budget(budget: Any) -> int:
    """The budget as an int: energy evaluations, at least one."""
    if isinstance(budget, bool) or not isinstance(budget, numbers.Integral):
        raise TypeError(
            f"budget must be an integer number of energy evaluations, got {budget!r} "
            f"({type(budget).__name__})"
        )
    if budget < 1:
        raise ValueError(f"budget must be >= 1 energy evaluation, got {int(budget)}")
    return int(budget)


def check_positive_int(value: Any, option: str, owner: str) -> int:
    """An integer option that must be >= 1."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{owner}: option {option} must be an integer >= 1, got {value!r}")
    return int(value)


def _real(value: Any, option: str, owner: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or np.isnan(value):
        raise ValueError(f"{owner}: option {option} must be a real number, got {value!r}")
    return float(value)


def check_positive(value: Any, option: str, owner: str, *, allow_inf: bool = False) -> float:
    """A real option that must be > 0 (and finite unless ``allow_inf``)."""
    x = _real(value, option, owner)
    if not x > 0 or (np.isinf(x) and not allow_inf):
        bound = "> 0" if allow_inf else "finite and > 0"
        raise ValueError(f"{owner}: option {option} must be {bound}, got {value!r}")
    return x


def check_nonnegative(value: Any, option: str, owner: str) -> float:
    """A finite real option that must be >= 0."""
    x = _real(value, option, owner)
    if not (0 <= x < np.inf):
        raise ValueError(f"{owner}: option {option} must be finite and >= 0, got {value!r}")
    return x


def check_fraction(value: Any, option: str, owner: str) -> float:
    """A real option in (0, 1]."""
    x = _real(value, option, owner)
    if not 0 < x <= 1:
        raise ValueError(f"{owner}: option {option} must be in (0, 1], got {value!r}")
    return x


def callable_name(fn: Callable[..., Any]) -> str:
    """A short name for a callable (an energy) to put in error messages."""
    label = getattr(fn, "label", None)
    if isinstance(label, str):
        return label
    qualname = getattr(fn, "__qualname__", None)
    if isinstance(qualname, str) and not isinstance(fn, type):
        module = getattr(fn, "__module__", None)
        return f"{module}.{qualname}" if module and module != "builtins" else qualname
    return type(fn).__name__


def all_finite(arr: np.ndarray) -> bool:
    """Whether every entry is finite; one reduction in the common case (a hot-path check).

    A sum is finite when all entries are, unless it overflows (entries near 1e308;
    NumPy then warns): only then, or when some entry really is NaN or infinite, is the
    elementwise test run.
    """
    if np.isfinite(np.add.reduce(arr, axis=None)):
        return True
    return bool(np.isfinite(arr).all())


def first_bad(mask: np.ndarray) -> tuple[int, ...]:
    """Index of the first True entry of ``mask`` (C order)."""
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(mask)), mask.shape))
