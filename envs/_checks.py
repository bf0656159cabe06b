"""Argument checks shared by the environments: each error names the argument it is about.

Types are refused with a ``TypeError`` (``samples="16"``), values with a ``ValueError``
(``samples=0``, ``reward_scale=nan``, an unknown option key); sizes that cannot fit in
memory are refused before anything is allocated. Integers are Python or numpy
integers (not ``bool``, not floats), real numbers any ``numbers.Real`` but ``bool``.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.data.sources import open_source
from handsearch.localize.centers import CenterSource, resolve_center
from handsearch.regressors.base import Regressor
from handsearch.regressors.zoo import REGRESSORS, load_model_file, load_regressor

__all__ = [
    "DEFAULT_FRAMES",
    "MAX_INT",
    "as_actions",
    "check_center",
    "check_choice",
    "check_data",
    "check_frame",
    "check_frame_indices",
    "check_int",
    "check_real",
    "check_reset_mask",
    "check_reset_options",
    "resolve_regressor",
]

#: The largest count an environment takes (Gymnasium's spaces hold counts as int64).
MAX_INT = 2**62

#: Frames an environment uses when ``frames`` is not given (fewer if the data has fewer).
DEFAULT_FRAMES = 200


def _type(value: Any) -> str:
    return type(value).__name__


def check_int(name: str, value: Any, *, low: int = 1, high: int = MAX_INT) -> int:
    """``value`` as an int in ``low..high``; a ``TypeError``/``ValueError`` naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {value!r} ({_type(value)})")
    if not low <= value <= high:
        if high != MAX_INT:
            bound = f"in {low}..{high}"
        else:
            bound = f">= {low}" if value < low else f"<= {high} (2**62)"
        raise ValueError(f"{name} must be an integer {bound}, got {value!r}")
    return int(value)


def check_real(name: str, value: Any, *, positive: bool = False) -> float:
    """``value`` as a finite float (and > 0 if ``positive``), naming ``name`` when it is not."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({_type(value)})")
    x = float(value)
    if not np.isfinite(x) or (positive and not x > 0):
        need = "finite and > 0" if positive else "finite"
        raise ValueError(f"{name} must be {need}, got {value!r}")
    return x


def check_choice(name: str, value: Any, choices: Sequence[str | None], known: str = "known") -> Any:
    """``value`` if it is one of ``choices`` (strings, or None); ``known`` heads the list."""
    if not (value is None or isinstance(value, str)) or value not in choices:
        names = ", ".join("None" if c is None else c for c in choices)
        raise ValueError(f"unknown {name} {value!r}; {known}: {names}")
    return value


def check_data(data: Any) -> str:
    """``data`` if it is a data spec string (its meaning is checked where it is opened)."""
    if not isinstance(data, str):
        raise TypeError(f"data must be a data spec string, got {data!r} ({_type(data)})")
    return data


def check_reset_options(options: Any, accepted: Collection[str]) -> Mapping[str, Any]:
    """The ``reset`` options as a mapping ({} for None); unknown keys are refused by name."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(f"options must be a dict or None, got {options!r} ({_type(options)})")
    unknown = [key for key in options if key not in accepted]
    if unknown:
        known = ", ".join(sorted(accepted)) if accepted else "none"
        raise ValueError(
            f"unknown reset option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(repr(k) for k in unknown)}; accepted: {known}"
        )
    return options


def check_frame(options: Mapping[str, Any], count: int) -> int | None:
    """The frame index ``options["frame"]`` asks for (None: draw one), checked."""
    index = options.get("frame")
    if index is None:
        return None
    return check_int("options['frame']", index, low=0, high=count - 1)


def check_reset_mask(mask: Any, num_envs: int, started: bool) -> np.ndarray:
    """A vector env's ``options["reset_mask"]``: a bool array ``(num_envs,)`` resetting at
    least one copy (every copy on the first reset), checked and copied."""
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (num_envs,):
        raise ValueError(
            f"options['reset_mask'] must be a bool array of shape ({num_envs},), got {mask!r}"
        )
    if not mask.any():
        raise ValueError("options['reset_mask'] must reset at least one copy")
    if not started and not mask.all():
        raise ValueError("the first reset() must reset every copy (no reset_mask)")
    return mask.copy()


def check_frame_indices(frames: Any, count: int, total: int) -> np.ndarray | None:
    """A vector env's ``options["frame"]``: one index in ``0..total-1`` per copy reset
    (``count`` of them), as int64 (None: draw them)."""
    if frames is None:
        return None
    array = np.asarray(frames)
    if array.shape != (count,) or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"options['frame'] must be {count} integer frame indices (one per "
                         f"copy reset), got {frames!r}")  # fmt: skip
    if array.min() < 0 or array.max() >= total:
        raise ValueError(f"options['frame'] must be in 0..{total - 1}, got {frames!r}")
    return array.astype(np.int64)


def as_actions(actions: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """``actions`` as a float64 array of exactly ``shape``, finite; errors name ``name``.

    The shape is checked before anything is reshaped, so a ``(3, 6)`` array is not
    taken for an ``(18,)`` one.
    """
    array = np.asarray(actions)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
            or array.dtype == np.bool_):  # fmt: skip
        raise TypeError(f"{name} must hold real numbers, got dtype {array.dtype}")
    array = array.astype(np.float64, copy=False)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or inf")
    return array


def as_choices(actions: Any, shape: tuple[int, ...], n: int, name: str = "action") -> np.ndarray:
    """``actions`` as an int64 array of exactly ``shape``, each a choice in ``0..n-1``
    (whole numbers in a float array are taken too); errors name ``name``."""
    array = np.asarray(actions)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise TypeError(f"{name} must hold integers, got dtype {array.dtype}")
    if not (np.isfinite(array).all() and np.all(array == np.round(array))):
        raise ValueError(f"{name} must hold whole numbers (a choice in 0..{n - 1}), got {array}")
    if array.size and (array.min() < 0 or array.max() >= n):
        raise ValueError(f"{name} must be in 0..{n - 1}, got {array}")
    return array.astype(np.int64)


def resolve_regressor(regressor: Any) -> Regressor:
    """The regressor an environment's ``regressor`` argument names.

    A shipped regressor's name (``"forest"``), a model file written by a regressor's
    ``save`` (``.npz`` or ``.pt``; its kind is read from the file's header), or a
    :class:`~handsearch.regressors.base.Regressor` instance, used as it is.
    """
    if isinstance(regressor, Regressor):
        return regressor
    if isinstance(regressor, str) and regressor in REGRESSORS:
        return load_regressor(regressor)
    if isinstance(regressor, (str, Path)):
        path = Path(regressor)
        if path.suffix in (".npz", ".pt") or isinstance(regressor, Path) or path.is_file():
            return load_model_file(path)
        raise ValueError(
            f"unknown regressor {regressor!r}; known regressors: {', '.join(sorted(REGRESSORS))}"
            " (or a model file .npz/.pt, or a Regressor instance)"
        )
    raise TypeError(
        "regressor must be a shipped regressor's name, a model file path or a Regressor "
        f"instance, got {regressor!r} ({_type(regressor)})"
    )


def check_center(center: Any, data: str) -> CenterSource:
    """The :class:`~handsearch.localize.CenterSource` an environment's ``center`` names.

    ``depth``, ``refined`` (``refined:FILE.pt``), ``gt``, a centre file with one line per
    frame of ``data``, or a ``CenterSource``; anything else is refused naming ``center``.
    """
    if isinstance(center, (str, Path)):
        return resolve_center(os.fspath(center), count=lambda: len(open_source(data)))
    if isinstance(center, CenterSource):
        return center
    raise TypeError(
        f"center must be 'depth', 'refined', 'gt', a centre file path or a CenterSource, got "
        f"{center!r} ({_type(center)})"
    )
