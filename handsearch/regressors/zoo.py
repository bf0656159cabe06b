"""Regressors by name, and the default trained models that ship inside the package."""

from __future__ import annotations

from pathlib import Path

from handsearch.regressors.base import Regressor
from handsearch.regressors.cnn import HierCNN, HolisticCNN
from handsearch.regressors.forest import HierForest, HolisticForest
from handsearch.regressors.mdn import HMDN, MDN, SGN

__all__ = ["MODEL_DIR", "REGRESSORS", "default_model_path", "load_regressor", "make_regressor"]

#: Regressor classes by registered name.
REGRESSORS: dict[str, type] = {
    "cnn": HierCNN,
    "cnn-holistic": HolisticCNN,
    "forest": HierForest,
    "forest-holistic": HolisticForest,
    "sgn": SGN,
    "mdn": MDN,
    "hmdn": HMDN,
}

#: Where the shipped default models live.
MODEL_DIR = Path(__file__).resolve().parent.parent / "models"
_SUFFIX = {"cnn": ".pt", "cnn-holistic": ".pt", "forest": ".npz", "forest-holistic": ".npz",
           "sgn": ".pt", "mdn": ".pt", "hmdn": ".pt"}  # fmt: skip


def _known() -> str:
    return ", ".join(sorted(REGRESSORS))


def make_regressor(name: str, **options) -> Regressor:
    """An untrained regressor of a registered kind."""
    if name not in REGRESSORS:
        raise ValueError(f"unknown regressor {name!r}; known regressors: {_known()}")
    return REGRESSORS[name](**options)


def default_model_path(name: str) -> Path:
    """The file of the shipped default model of a regressor."""
    if name not in REGRESSORS:
        raise ValueError(f"unknown regressor {name!r}; known regressors: {_known()}")
    return MODEL_DIR / f"{name}{_SUFFIX[name]}"


def load_regressor(name: str, path: str | Path | None = None) -> Regressor:
    """A trained regressor: the shipped default model of ``name``, or the model in ``path``."""
    if name not in REGRESSORS:
        raise ValueError(f"unknown regressor {name!r}; known regressors: {_known()}")
    file = Path(path) if path is not None else default_model_path(name)
    if not file.is_file():
        hint = (f"train it with 'handsearch train {name} --out {file}'" if path is None
                else "check the path")  # fmt: skip
        raise FileNotFoundError(f"no {name} model at {file}; {hint}")
    return REGRESSORS[name].load(file)
