"""Input checks shared by the optimizer protocol: arrays, options, seeds and budgets.

Every check raises at the boundary with a message that names the argument, the owner
(a problem, an optimizer, an energy) and what was expected, scikit-learn style, so that
a mistake surfaces where it was made rather than deep inside a search.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = [
    "MAX_BUDGET",
    "all_finite",
    "as_energies",
    "as_generator",
    "callable_name",
    "check_budget",
    "check_fraction",
    "check_nonnegative",
    "check_positive",
    "check_positive_int",
    "first_bad",
]


#: The most energy evaluations a budget may ask for (the loop counts them in int64).
MAX_BUDGET = 10**18


def _short(value: Any) -> str:
    """``repr(value)``, cut to a readable length for an error message."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def as_generator(rng: Any, *, owner: str = "") -> np.random.Generator:
    """A ``numpy.random.Generator`` from a Generator, an int seed >= 0 or a SeedSequence.

    ``None`` is refused on purpose: the project's convention is that every stochastic
    function is seeded explicitly, so that the same seed gives the same result.
    ``owner`` prefixes the message (``"pso: "``).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    if isinstance(rng, numbers.Integral) and not isinstance(rng, bool):
        if rng < 0:
            raise ValueError(f"{owner}rng must be a seed >= 0, got rng={int(rng)}")
        return np.random.default_rng(int(rng))
    raise TypeError(
        f"{owner}rng must be a numpy.random.Generator, an int seed or a "
        f"numpy.random.SeedSequence, got rng={_short(rng)} ({type(rng).__name__})"
    )


def check_budget(budget: Any) -> int:
    """The budget as an int: energy evaluations, at least one and at most :data:`MAX_BUDGET`."""
    if isinstance(budget, bool) or not isinstance(budget, numbers.Integral):
        raise TypeError(
            f"budget must be an integer number of energy evaluations, got budget={_short(budget)} "
            f"({type(budget).__name__})"
        )
    if budget < 1:
        raise ValueError(f"budget must be >= 1 energy evaluation, got budget={int(budget)}")
    if budget > MAX_BUDGET:
        raise ValueError(
            f"budget must be at most 10**18 energy evaluations, got budget={int(budget)}"
        )
    return int(budget)


def as_energies(values: Any, energy: Callable[..., Any]) -> np.ndarray:
    """What ``energy`` returned, as float64; anything that is not numbers names the energy.

    Integers and floats convert; strings, complex numbers, dates or objects that are
    not numbers are refused (NumPy would say only ``could not convert string to float``,
    or drop an imaginary part with a warning).
    """
    if type(values) is np.ndarray and values.dtype == np.float64:  # the common case, as is
        return values
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError) as exc:  # ragged lists
        raise ValueError(
            f"energy {callable_name(energy)} returned {_short(values)}, not an array of "
            f"numbers ({exc})"
        ) from None
    if raw.dtype.kind in "iuf":
        return raw.astype(np.float64, copy=False)
    if raw.dtype.kind == "O":
        try:
            return np.array([float(v) for v in raw.ravel()], dtype=np.float64).reshape(raw.shape)
        except (TypeError, ValueError):
            pass  # an object that is no number: refused just below
    raise ValueError(
        f"energy {callable_name(energy)} returned {raw.dtype} values, not numbers "
        f"(got {_short(values)}); an energy returns one real number per point"
    )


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
    if math.isfinite(np.add.reduce(arr.ravel())):  # (math, not np: a scalar is faster)
        return True
    return bool(np.isfinite(arr).all())


def first_bad(mask: np.ndarray) -> tuple[int, ...]:
    """Index of the first True entry of ``mask`` (C order)."""
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(mask)), mask.shape))
