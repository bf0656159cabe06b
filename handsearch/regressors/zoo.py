"""Regressors by name, and the default trained models that ship inside the package."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from handsearch.regressors.base import Regressor
from handsearch.regressors.cnn import HierCNN, HolisticCNN
from handsearch.regressors.forest import HierForest, HolisticForest
from handsearch.regressors.holistic_cascade import HoliDerot, HoliSA
from handsearch.regressors.mdn import HMDN, MDN, SGN

__all__ = [
    "MODEL_DIR",
    "REGRESSORS",
    "default_model_path",
    "load_model_file",
    "load_regressor",
    "make_regressor",
    "model_file_kind",
]

#: Regressor classes by registered name.
REGRESSORS: dict[str, type] = {
    "cnn": HierCNN,
    "cnn-holistic": HolisticCNN,
    "forest": HierForest,
    "forest-holistic": HolisticForest,
    "sgn": SGN,
    "mdn": MDN,
    "hmdn": HMDN,
    "cnn-ego": HierCNN,  # the hierarchical CNN trained on egocentric frames
    "cnn-holi-sa": HoliSA,  # Chapter 4's baselines Holi_SA and Holi_Derot
    "cnn-holi-derot": HoliDerot,
    "cnn-holistic-ego": HolisticCNN,  # Chapter 4's three baselines on egocentric frames
    "cnn-holi-sa-ego": HoliSA,
    "cnn-holi-derot-ego": HoliDerot,
    "cnn-pg": HierCNN,  # the HierCNN fine-tuned through its sampling by policy gradient (7.2.1)
}

#: Where the shipped default models live.
MODEL_DIR = Path(__file__).resolve().parent.parent / "models"
_SUFFIX = {"cnn": ".pt", "cnn-holistic": ".pt", "forest": ".npz", "forest-holistic": ".npz",
           "sgn": ".pt", "mdn": ".pt", "hmdn": ".pt", "cnn-ego": ".pt",
           "cnn-holi-sa": ".pt", "cnn-holi-derot": ".pt", "cnn-holistic-ego": ".pt",
           "cnn-holi-sa-ego": ".pt", "cnn-holi-derot-ego": ".pt", "cnn-pg": ".pt"}  # fmt: skip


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


def model_file_kind(path: str | Path) -> str:
    """The regressor kind a model file's header names (``.npz`` forests, ``.pt`` networks).

    Reads only the header (no code runs: ``allow_pickle=False``, ``weights_only=True``);
    the full checks are the loading class's.
    """
    import json
    import pickle

    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"no model file at {file}")
    if file.suffix == ".npz":
        try:
            with np.load(file, allow_pickle=False) as npz:
                meta = json.loads(npz["meta"].tobytes().decode()) if "meta" in npz.files else None
        except (OSError, ValueError, EOFError, UnicodeDecodeError) as exc:
            raise ValueError(f"{file}: not a readable model file ({exc})") from exc
    elif file.suffix == ".pt":
        import torch

        try:
            blob = torch.load(file, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError:
            raise ValueError(f"{file}: holds objects other than weights; not loaded") from None
        except Exception as exc:  # torch raises many types for corrupt files
            raise ValueError(f"{file}: not a readable model file ({exc})") from exc
        meta = blob.get("meta") if isinstance(blob, dict) else None
    else:
        raise ValueError(f"{file}: a model file ends in .npz (forests) or .pt (networks)")
    kind = meta.get("kind") if isinstance(meta, dict) else None
    if kind not in REGRESSORS:
        raise ValueError(
            f"{file}: not a regressor model file (header kind {kind!r}); "
            f"known regressors: {_known()}"
        )
    return kind


def load_model_file(path: str | Path) -> Regressor:
    """The regressor in a model file, of the kind its header names."""
    return load_regressor(model_file_kind(path), path)
