"""Real articulations kept as a pose bank: fitted finger angles the generator can draw from.

A :class:`PoseBank` stores the finger angles fitted to real labels
(:func:`handsearch.hand.fitting.fit_labels`, gathered by
:func:`handsearch.data.bank_fitting.fit_bank`) with their scale, global rotation,
residual and source, as plain arrays in an ``.npz`` that loads without pickle. The
synthetic generator draws articulations from a bank instead of its sampler when given
one (``SyntheticConfig(poses=...)``, ``data synth --poses``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.fitting import PoseFit
from handsearch.hand.kinematics import forward_kinematics, joint_limits
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import FINGERS
from handsearch.safe_load import load_npz

__all__ = ["BUNDLED_BANK", "BankError", "PoseBank", "load_bank", "nearest_pose_distance"]

#: The bank fitted to the ICVL and NYU test labels that ships with the package.
BUNDLED_BANK = Path(__file__).parent / "banks" / "icvl_nyu_test.npz"


class BankError(ValueError):
    """A pose bank file is missing, corrupt or not in the expected format."""


# --- the bank -----------------------------------------------------------------------------
_BANK_SCHEMA: dict[str, tuple[str, tuple[int | None, ...]]] = {
    "angles": ("f", (None, 20)),
    "scales": ("f", (None,)),
    "rotations": ("f", (None, 3)),
    "residuals": ("f", (None,)),
    "sources": ("U", (None,)),
    "frames": ("i", (None,)),
}


@dataclass(frozen=True, eq=False)
class PoseBank:
    """Real articulations: finger angles ``(N, 20)`` rad with where each came from.

    ``scales`` the fitted uniform scale of the data set's skeleton, ``rotations`` the
    global rotation (rotation vector, camera frame, of the right hand that was fitted),
    ``residuals`` the mean fitting residual in mm, ``sources`` the data set of each
    row and ``frames`` its frame index there; ``meta`` is free JSON-able information
    (skeletons, how it was made). Two banks are equal when their arrays are.
    """

    angles: np.ndarray
    scales: np.ndarray
    rotations: np.ndarray
    residuals: np.ndarray
    sources: np.ndarray
    frames: np.ndarray
    meta: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        arrays = {key: np.asarray(getattr(self, key)) for key in _BANK_SCHEMA}
        _validate_bank("PoseBank", arrays)
        object.__setattr__(self, "angles", arrays["angles"].astype(np.float32))
        object.__setattr__(self, "scales", arrays["scales"].astype(np.float32))
        object.__setattr__(self, "rotations", arrays["rotations"].astype(np.float32))
        object.__setattr__(self, "residuals", arrays["residuals"].astype(np.float32))
        object.__setattr__(self, "sources", arrays["sources"].astype(str))
        object.__setattr__(self, "frames", arrays["frames"].astype(np.int32))
        object.__setattr__(self, "meta", dict(self.meta or {}))

    def __len__(self) -> int:
        return int(self.angles.shape[0])

    def digest(self) -> str:
        """A short content hash (recorded in ``synth.json``, so resuming checks the bank)."""
        h = hashlib.sha256()
        for key in _BANK_SCHEMA:
            h.update(np.ascontiguousarray(getattr(self, key)).tobytes())
        return h.hexdigest()[:16]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PoseBank) and self.digest() == other.digest()

    def __hash__(self) -> int:
        return hash(self.digest())

    def describe(self) -> dict[str, Any]:
        """Rows, sources and digest: what ``synth.json`` records about the bank."""
        names, counts = np.unique(self.sources, return_counts=True)
        return {
            "rows": len(self),
            "sources": {str(k): int(c) for k, c in zip(names, counts)},
            "digest": self.digest(),
        }

    def summary(self) -> dict[str, dict[str, float]]:
        """Per source: rows, mean and median fitting residual (mm), mean scale."""
        out = {}
        for name in np.unique(self.sources):
            rows = self.sources == name
            out[str(name)] = {
                "rows": int(rows.sum()),
                "mean_residual_mm": float(self.residuals[rows].mean()),
                "median_residual_mm": float(np.median(self.residuals[rows])),
                "mean_scale": float(self.scales[rows].mean()),
            }
        return out

    def select(self, rows: np.ndarray | Sequence[int]) -> PoseBank:
        """The bank of some rows (a boolean mask or indices)."""
        rows = np.asarray(rows)
        if rows.dtype != bool:
            rows = rows.astype(np.int64)
        return PoseBank(
            self.angles[rows],
            self.scales[rows],
            self.rotations[rows],
            self.residuals[rows],
            self.sources[rows],
            self.frames[rows],
            self.meta,
        )

    def sample(self, n: int, rng: np.random.Generator | int | None) -> np.ndarray:
        """``(n, 20)`` finger angles drawn uniformly with replacement."""
        if len(self) == 0:
            raise ValueError("cannot sample from an empty pose bank")
        rng = np.random.default_rng(rng)
        return self.angles[rng.integers(0, len(self), size=n)].astype(np.float64)

    @classmethod
    def concatenate(cls, banks: Sequence[PoseBank], meta: dict[str, Any] | None = None) -> PoseBank:
        """One bank with the rows of several."""
        return cls(
            *(np.concatenate([getattr(b, key) for b in banks]) for key in _BANK_SCHEMA),
            meta=meta,
        )

    @classmethod
    def from_fit(cls, fit: PoseFit, source: str, frames: np.ndarray | None = None) -> PoseBank:
        """The bank of a :class:`PoseFit` of one data set."""
        n = len(fit.params)
        return cls(
            fit.params[:, 6:],
            fit.scale,
            fit.params[:, :3],
            fit.residual,
            np.full(n, source),
            np.arange(n) if frames is None else frames,
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the bank as a compressed ``.npz`` of plain arrays, atomically."""
        buffer = io.BytesIO()
        arrays = {key: getattr(self, key) for key in _BANK_SCHEMA}
        arrays["sources"] = arrays["sources"].astype(f"<U{max(1, _max_len(self.sources))}")
        arrays["meta"] = np.array(json.dumps(self.meta))
        np.savez_compressed(buffer, **arrays)
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PoseBank:
        """Read a bank written by :meth:`save`, checking every key (never unpickles)."""
        path = Path(path)
        if not path.is_file():
            raise BankError(f"{path}: pose bank not found")
        arrays = load_npz(path, ".npz pose bank", error=BankError)  # headers checked first
        _validate_bank(str(path), arrays)
        meta: dict[str, Any] = {}
        if "meta" in arrays:
            try:
                meta = json.loads(str(arrays["meta"]))
            except json.JSONDecodeError as exc:
                raise BankError(f"{path}: key 'meta' is not JSON ({exc})") from exc
        return cls(*(arrays[key] for key in _BANK_SCHEMA), meta=meta)

    def canonical_joints(self, shape: HandShape | None = None) -> np.ndarray:
        """The articulations as joints ``(N, 21, 3)`` of ``shape`` with no global motion."""
        params = np.zeros((len(self), 26))
        params[:, 6:] = self.angles
        return forward_kinematics(params, shape or HandShape.default())


def _max_len(strings: np.ndarray) -> int:
    return max((len(s) for s in strings.tolist()), default=1)


def _validate_bank(where: str, arrays: dict[str, np.ndarray]) -> None:
    missing = [key for key in _BANK_SCHEMA if key not in arrays]
    if missing:
        raise BankError(
            f"{where}: missing key(s) {', '.join(missing)}; a pose bank needs "
            f"{', '.join(_BANK_SCHEMA)}"
        )
    n = arrays["angles"].shape[0] if arrays["angles"].ndim else -1
    for key, (kind, spec) in _BANK_SCHEMA.items():
        arr = arrays[key]
        expected = tuple(n if s is None else s for s in spec)
        if arr.dtype.kind != kind and not (kind == "i" and arr.dtype.kind == "u"):
            raise BankError(f"{where}: key {key!r} has dtype {arr.dtype}, expected kind {kind!r}")
        if arr.shape != expected:
            raise BankError(f"{where}: key {key!r} has shape {arr.shape}, expected {expected}")
        if kind == "f" and not np.all(np.isfinite(arr)):
            raise BankError(f"{where}: key {key!r} contains NaN or inf")
    lower, upper = joint_limits()
    angles = arrays["angles"]
    if np.any(angles < lower[6:] - 1e-4) or np.any(angles > upper[6:] + 1e-4):
        raise BankError(f"{where}: key 'angles' has values outside the joint limits")
    if np.any(arrays["scales"] <= 0):
        raise BankError(f"{where}: key 'scales' must be positive")


def load_bank(spec: str | os.PathLike[str] | PoseBank | None) -> PoseBank | None:
    """A bank from a path, the word ``bundled`` (the shipped ICVL+NYU test bank), or None."""
    if spec is None or isinstance(spec, PoseBank):
        return spec
    if str(spec) == "bundled":
        return PoseBank.load(BUNDLED_BANK)
    return PoseBank.load(spec)


# --- realism ------------------------------------------------------------------------------
def nearest_pose_distance(
    queries: np.ndarray,
    references: np.ndarray,
    *,
    shape: HandShape | None = None,
    chunk: int = 256,
) -> np.ndarray:
    """For each query articulation, the distance (mm) to the nearest reference articulation.

    Articulations are finger angles ``(N, 20)``; the distance is the mean over the 15
    finger joints (PIP, DIP, TIP) of their 3D distance with the palm held fixed, on
    ``shape`` (default hand). It measures how far a set of poses is from another
    without any viewpoint.
    """
    shape = shape or HandShape.default()

    def joints(angles: np.ndarray) -> np.ndarray:
        params = np.zeros((len(angles), 26))
        params[:, 6:] = angles
        finger = [j for chain in FINGERS for j in chain[1:]]
        return forward_kinematics(params, shape)[:, finger]

    q = joints(np.asarray(queries, dtype=np.float64))
    r = joints(np.asarray(references, dtype=np.float64))
    best = np.full(len(q), np.inf)
    for start in range(0, len(r), chunk):
        block = r[start : start + chunk]
        dist = np.linalg.norm(q[:, None] - block[None], axis=-1).mean(axis=-1)
        best = np.minimum(best, dist.min(axis=1))
    return best


# --- building a bank from label files -----------------------------------------------------
