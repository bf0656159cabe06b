"""Real articulations: fit the 26-DoF hand to joint labels and keep the result as a pose bank.

The fit is a bounded least-squares problem per frame (``scipy.optimize.least_squares``,
trust-region reflective, the joint limits of :func:`handsearch.hand.joint_limits` as
bounds): find the global rotation and translation, the 20 finger angles and a
uniform scale whose joints are nearest to the labelled joints that have a
counterpart in our skeleton. The hand shape is the data set's own skeleton,
calibrated once from its labels (:func:`calibrate_skeleton`): benchmarks place their
joints differently (ICVL's fingers are about 30 % shorter relative to its palm than
ours), and fitting the wrong bone lengths would bend the fingers to make up the
difference. The global rotation starts from Kabsch alignments of the labelled joints
with 64 template articulations; in a sequence the previous frame's fit is tried too.
Data sets whose labelled hands are mirror images of our right hand (ICVL) are
fitted mirrored; angles do not depend on the side.

A :class:`PoseBank` stores the fitted finger angles with their scale, global
rotation, residual and source, as plain arrays in an ``.npz`` that loads without
pickle. The synthetic generator draws articulations from a bank instead of its
sampler when given one (``SyntheticConfig(poses=...)``, ``data synth --poses``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from handsearch.data.datasets.base import JointMap
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.alignment import kabsch
from handsearch.hand.kinematics import forward_kinematics, joint_limits, sample_articulations
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import FINGERS, NUM_JOINTS, PALM
from handsearch.safe_load import load_npz

__all__ = [
    "BUNDLED_BANK",
    "SCALE_BOUNDS",
    "BankError",
    "PoseBank",
    "PoseFit",
    "calibrate_skeleton",
    "fit_labels",
    "load_bank",
    "nearest_pose_distance",
]

#: Bounds of the uniform scale fitted on top of the data set's skeleton.
SCALE_BOUNDS = (0.6, 1.6)
#: The bank fitted to the ICVL and NYU test labels that ships with the package.
BUNDLED_BANK = Path(__file__).parent / "banks" / "icvl_nyu_test.npz"
_MIRROR = np.array([-1.0, 1.0, 1.0])
_X_SCALE = np.r_[np.ones(3), np.full(3, 10.0), np.ones(20), 0.1]


class BankError(ValueError):
    """A pose bank file is missing, corrupt or not in the expected format."""


# --- skeleton calibration ---------------------------------------------------------------
def calibrate_skeleton(labels: np.ndarray, joint_map: JointMap) -> HandShape:
    """The hand shape whose bone lengths match a data set's labels ``(N, K, 3)`` (mm).

    A bone between two labelled joints gets their median distance; a span over an
    unlabelled joint (ICVL's PIP -> TIP) gets the 95th percentile of the distance
    (nearly straight fingers), split in our default proportions. The palm template
    is scaled by the median size ratio of the labelled palm joints when there are
    three or more; bones and palm the labels do not reach keep our proportions,
    scaled by the median ratio of those they do.
    """
    labels = np.asarray(labels, dtype=np.float64)
    ours = joint_map.to_ours(labels)  # (N, 21, 3), NaN where unlabelled
    base = HandShape.default()
    bones = base.bone_lengths.copy()
    known = np.zeros((5, 3), dtype=bool)
    ratios: list[float] = []
    labelled = joint_map.labelled
    for f, chain in enumerate(FINGERS):
        positions = [k for k, j in enumerate(chain) if labelled[j]]
        for a, b in zip(positions[:-1], positions[1:]):
            dist = np.linalg.norm(ours[:, chain[a]] - ours[:, chain[b]], axis=-1)
            dist = dist[np.isfinite(dist)]
            if dist.size == 0:
                continue
            length = np.median(dist) if b == a + 1 else np.percentile(dist, 95)
            default = base.bone_lengths[f, a:b]
            bones[f, a:b] = default * length / default.sum()
            known[f, a:b] = True
            ratios.append(length / default.sum())
    overall = float(np.median(ratios)) if ratios else 1.0
    palm_ids = [j for j in PALM if labelled[j]]
    palm_scale = overall
    if len(palm_ids) >= 3:
        obs = ours[:, palm_ids]
        obs = obs[np.isfinite(obs).all(axis=(1, 2))]
        if len(obs):
            tpl = base.palm[palm_ids]
            spread = np.sqrt(((tpl - tpl.mean(axis=0)) ** 2).sum())
            sizes = np.sqrt(((obs - obs.mean(axis=1, keepdims=True)) ** 2).sum(axis=(1, 2)))
            palm_scale = float(np.median(sizes) / spread)
    bones = np.where(known, bones, base.bone_lengths * overall)
    return HandShape(base.palm * palm_scale, bones, base.thickness * palm_scale, palm_scale)


# --- fitting ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseFit:
    """The fitted model of N frames.

    ``params`` ``(N, 26)`` and ``scale`` ``(N,)`` (of the skeleton), ``joints``
    ``(N, 21, 3)`` mm the model's joints in the labels' frame, ``residual`` ``(N,)``
    the mean distance (mm) between fitted and labelled joints, ``per_joint`` ``(N, K)``
    that distance per dataset joint (NaN for joints without counterpart). For a
    mirrored data set, ``params`` describe the mirror image (a right hand) and
    ``joints`` are mirrored back.
    """

    params: np.ndarray
    scale: np.ndarray
    joints: np.ndarray
    residual: np.ndarray
    per_joint: np.ndarray
    skeleton: HandShape


@lru_cache(maxsize=1)
def _template_angles() -> np.ndarray:
    return np.concatenate([np.zeros((1, 20)), sample_articulations(63, rng=0)])


def _model(x: np.ndarray, skeleton: HandShape) -> np.ndarray:
    """Joints ``(P, 21, 3)`` of parameter rows ``(P, 27)``: the 26 of the model and a scale."""
    joints = forward_kinematics(x[:, :26], skeleton)
    wrist = x[:, None, 3:6]
    return x[:, 26, None, None] * (joints - wrist) + wrist


def _initial_guesses(obs: np.ndarray, ids: np.ndarray, templates: np.ndarray) -> np.ndarray:
    """Parameter rows ``(T, 27)``: each template articulation rigidly aligned to ``obs``."""
    tpl = templates[:, ids]  # (T, M, 3)
    rot, trans = kabsch(obs, tpl)  # R @ obs + t ≈ template
    inv = np.transpose(rot, (0, 2, 1))  # template -> observation
    x = np.zeros((len(tpl), 27))
    x[:, :3] = Rotation.from_matrix(inv).as_rotvec()
    x[:, 3:6] = -np.einsum("pij,pj->pi", inv, trans)  # the template's wrist is at the origin
    x[:, 6:26] = _template_angles()
    x[:, 26] = 1.0
    return x


def fit_labels(
    labels: np.ndarray,
    joint_map: JointMap,
    *,
    skeleton: HandShape | None = None,
    fit_scale: bool = True,
    warm_start: bool = True,
    progress: Callable[[int], None] | None = None,
    refine: Callable[[np.ndarray, Callable[[np.ndarray], np.ndarray], Any], np.ndarray]
    | None = None,
) -> PoseFit:
    """Fit the kinematic model to labelled joints ``(N, K, 3)`` (mm, our camera frame).

    Only joints with a counterpart (and finite labels) are fitted. ``skeleton`` is the
    data set's calibrated shape (:func:`calibrate_skeleton` of these labels when not
    given); ``fit_scale`` fits a uniform scale of it in :data:`SCALE_BOUNDS`;
    ``warm_start`` also tries the previous frame's solution as a starting point
    (labels in sequence order). ``refine(x, energy, bounds)``, when given, may improve
    each least-squares solution with another optimizer (batched ``energy(X (P, 27))
    -> (P,)``, the mean joint distance); the better of the two is kept.
    """
    labels = np.asarray(labels, dtype=np.float64)
    if labels.ndim != 3 or labels.shape[1:] != (joint_map.size, 3):
        raise ValueError(
            f"{joint_map.dataset} labels must have shape (N, {joint_map.size}, 3), "
            f"got {labels.shape}"
        )
    if skeleton is None:
        skeleton = calibrate_skeleton(labels, joint_map)
    frame_labels = labels * _MIRROR if joint_map.mirrored else labels
    ours = joint_map.to_ours(frame_labels)  # (N, 21, 3)
    lower, upper = joint_limits()
    lo = np.concatenate([lower, [SCALE_BOUNDS[0] if fit_scale else 1.0 - 1e-9]])
    hi = np.concatenate([upper, [SCALE_BOUNDS[1] if fit_scale else 1.0 + 1e-9]])
    inner_lo = np.where(np.isfinite(lo), lo + 1e-7, lo)
    inner_hi = np.where(np.isfinite(hi), hi - 1e-7, hi)
    tparams = np.zeros((len(_template_angles()), 26))
    tparams[:, 6:] = _template_angles()
    templates = forward_kinematics(tparams, skeleton)
    n = len(labels)
    params = np.zeros((n, 26))
    scale = np.ones(n)
    joints = np.zeros((n, NUM_JOINTS, 3))
    residual = np.full(n, np.nan)
    previous: np.ndarray | None = None
    step = 1e-6
    for i in range(n):
        ids = np.flatnonzero(np.isfinite(ours[i]).all(axis=1))
        if len(ids) < 3:
            raise ValueError(
                f"{joint_map.dataset} frame {i}: {len(ids)} labelled joints; a fit needs 3 or more"
            )
        obs = ours[i, ids]

        def fun(x: np.ndarray, ids: np.ndarray = ids, obs: np.ndarray = obs) -> np.ndarray:
            return (_model(x[None], skeleton)[0, ids] - obs).ravel()

        def jac(x: np.ndarray, ids: np.ndarray = ids) -> np.ndarray:
            rows = np.repeat(x[None], 28, axis=0)
            rows[1:] += np.eye(27) * step
            out = _model(rows, skeleton)[:, ids].reshape(28, -1)
            return ((out[1:] - out[0]) / step).T

        guesses = _initial_guesses(obs, ids, templates)
        if warm_start and previous is not None:
            guesses = np.concatenate([guesses, previous[None]])
        start_cost = np.linalg.norm(_model(guesses, skeleton)[:, ids] - obs, axis=-1).mean(axis=1)
        x0 = np.clip(guesses[int(np.argmin(start_cost))], inner_lo, inner_hi)
        solution = least_squares(
            fun,
            x0,
            jac=jac,
            bounds=(lo, hi),
            method="trf",
            x_scale=_X_SCALE,
            ftol=1e-6,
            xtol=1e-6,
            gtol=1e-6,
        )
        x = solution.x
        if refine is not None:

            def energy(X: np.ndarray, ids: np.ndarray = ids, obs: np.ndarray = obs) -> np.ndarray:
                X = np.clip(np.atleast_2d(X), lo, hi)
                return np.linalg.norm(_model(X, skeleton)[:, ids] - obs, axis=-1).mean(axis=1)

            candidate = np.clip(refine(x, energy, (lo, hi)), lo, hi)
            if energy(candidate[None])[0] < energy(x[None])[0]:
                x = candidate
        model = _model(x[None], skeleton)[0]
        params[i], scale[i], joints[i] = x[:26], x[26], model
        residual[i] = np.linalg.norm(model[ids] - obs, axis=-1).mean()
        previous = x
        if progress:
            progress(1)
    if joint_map.mirrored:
        joints = joints * _MIRROR
    fitted = joint_map.from_ours(joints, fill_palm=True)
    per_joint = np.linalg.norm(fitted - labels, axis=-1)
    per_joint[:, ~joint_map.mapped] = np.nan
    return PoseFit(params, scale, joints, residual, per_joint, skeleton)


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
def optimizer_refiner(
    name: str, *, budget: int = 300, seed: int = 0
) -> Callable[[np.ndarray, Callable[[np.ndarray], np.ndarray], Any], np.ndarray]:
    """A ``refine`` for :func:`fit_labels` that runs a registered optimizer from the LSQ fit.

    The optimizer (``handsearch.optimizers``) starts from the least-squares solution
    and 15 points around it (1 % of the parameter scale), with ``budget`` evaluations.
    """
    from handsearch.optimizers import Problem, make, minimize

    make(name)  # fail now, with the registry's message, if the name is unknown
    rng = np.random.default_rng(seed)
    scale = _X_SCALE * 0.05

    def refine(
        x: np.ndarray, energy: Callable[[np.ndarray], np.ndarray], bounds: Any
    ) -> np.ndarray:
        lo, hi = bounds
        initial = np.clip(x + 0.2 * scale * rng.standard_normal((16, x.size)), lo, hi)
        initial[0] = x
        problem = Problem(energy=energy, initial=initial, scale=scale, lower=lo, upper=hi)
        return minimize(name, problem, budget, rng).x

    return refine


def fit_bank(
    specs: Sequence[str],
    *,
    max_frames: int | None = None,
    every: int = 1,
    progress: Callable[[int], None] | None = None,
    on_total: Callable[[int], None] | None = None,
    refine: Callable[..., np.ndarray] | None = None,
) -> tuple[PoseBank, dict[str, Any]]:
    """Fit the model to the labels of each spec and gather the fits in one bank.

    Each source is fitted on every ``every``-th frame, or evenly subsampled to at most
    ``max_frames``. Returns the bank and a report per source (frames, residuals per
    joint, scale, time, skeleton), which is also stored in the bank's ``meta``.
    """
    import math
    import time

    from handsearch.data.sources import open_labels

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    plan = []
    for spec in specs:
        labels = open_labels(spec)
        step = every
        if max_frames is not None:
            step = max(step, math.ceil(len(labels) / max_frames))
        plan.append((spec, labels, np.arange(0, len(labels), step)))
    if on_total:
        on_total(int(sum(len(idx) for _, _, idx in plan)))
    banks, report = [], {}
    for spec, labels, idx in plan:
        skeleton = calibrate_skeleton(labels.xyz, labels.joint_map)
        start = time.perf_counter()
        fit = fit_labels(
            labels.xyz[idx], labels.joint_map, skeleton=skeleton, progress=progress, refine=refine
        )
        seconds = time.perf_counter() - start
        key = labels.dataset
        while key in report:
            key += "+"
        banks.append(PoseBank.from_fit(fit, key, idx))
        per_joint = np.nanmean(fit.per_joint[:, labels.joint_map.mapped], axis=0)
        report[key] = {
            "spec": str(spec),
            "frames": len(labels),
            "fitted": len(idx),
            "step": int(idx[1] - idx[0]) if len(idx) > 1 else 1,
            "mean_residual_mm": float(fit.residual.mean()),
            "median_residual_mm": float(np.median(fit.residual)),
            "p95_residual_mm": float(np.percentile(fit.residual, 95)),
            "per_joint_mm": {
                labels.joint_map.names[k]: float(e)
                for k, e in zip(labels.joint_map.dataset_ids, per_joint)
            },
            "mean_scale": float(fit.scale.mean()),
            "mirrored": labels.joint_map.mirrored,
            "seconds": seconds,
            "skeleton": [float(v) for v in skeleton.to_vector()],
        }
    meta = {"made_by": "handsearch data fit-poses", "report": report}
    return PoseBank.concatenate(banks, meta=meta), report
