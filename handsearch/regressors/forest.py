"""Random-forest regressors (Chapter 5, after Tang et al. 2015) with leaf-sample proposals.

Features are depth differences ``I(p + R·o1) - I(p + R·o2)`` in the normalised crop
(whose cube normalisation already scales offsets by depth) around a reference point
``p``: the crop centre for the holistic forest and the palm, the parent joint for a
finger joint, with the offsets rotated by the palm's in-plane angle θ (``R``) so that
every finger is seen upright. Trees are grown by scikit-learn; each leaf keeps the
training targets that reach it, and the proposal for an input is the empirical
distribution of the targets in the leaves it reaches (each tree weighted equally).

With ``augment=K`` the forests also train on K warped copies of every training crop
(:func:`handsearch.regressors.augment.augmented_copies`: the CNNs' rotation, translation
and scale, image and joints alike), drawn from a generator spawned from the fit's seed.

A forest is stored as plain arrays (node tables, leaf sample lists, targets,
offsets) and traversed by a Numba kernel that computes only the features on its
path; nothing is unpickled on load.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.skeleton import FINGERS, LAYERS, NUM_JOINTS
from handsearch.regressors.augment import augmented_copies
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.inputs import CropBatch, in_plane_angle, rotation_2d
from handsearch.regressors.proposals import Empirical, Independent, Proposal
from handsearch.safe_load import check_model_header, load_npz

__all__ = ["Forest", "HierForest", "HolisticForest", "depth_features"]

FORMAT = "handsearch-forest"
VERSION = 1


# --- features -----------------------------------------------------------------------
def _pixel_values(images: np.ndarray, img_idx: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-pixel values at normalised crop coordinates ``uv (n, F, 2)``; outside = 1."""
    size = images.shape[1]
    col = np.floor((uv[..., 0] + 1.0) * 0.5 * size).astype(np.int64)
    row = np.floor((uv[..., 1] + 1.0) * 0.5 * size).astype(np.int64)
    inside = (col >= 0) & (col < size) & (row >= 0) & (row < size)
    values = np.ones(col.shape, dtype=np.float32)
    b = np.broadcast_to(img_idx[:, None], col.shape)
    values[inside] = images[b[inside], row[inside], col[inside]]
    return values


def depth_features(
    images: np.ndarray,
    img_idx: np.ndarray,
    refs: np.ndarray,
    rots: np.ndarray,
    offsets: np.ndarray,
) -> np.ndarray:
    """Depth-difference features ``(n, F)`` float32 of references ``refs (n, 2)``.

    ``offsets`` ``(F, 2, 2)`` are the two probe offsets of each feature in normalised
    crop units, rotated by ``rots (n, 2, 2)``; the probes read ``images[img_idx]``.
    """
    probe1 = refs[:, None, :] + np.einsum("nij,fj->nfi", rots, offsets[:, 0])
    probe2 = refs[:, None, :] + np.einsum("nij,fj->nfi", rots, offsets[:, 1])
    return _pixel_values(images, img_idx, probe1) - _pixel_values(images, img_idx, probe2)


#: References whose features :func:`_training_features` computes at once.
_FEATURE_CHUNK = 4096


def _training_features(
    images: np.ndarray, refs: np.ndarray, rots: np.ndarray, offsets: np.ndarray
) -> np.ndarray:
    """:func:`depth_features` of reference ``i`` in ``images[i]``, a chunk of rows at a time.

    The same numbers as one call; the probes' float64 temporaries (about 40 times the
    features' size) stay bounded however many (augmented) training crops there are.
    """
    n = refs.shape[0]
    out = np.empty((n, offsets.shape[0]), dtype=np.float32)
    for lo in range(0, n, _FEATURE_CHUNK):
        hi = min(lo + _FEATURE_CHUNK, n)
        out[lo:hi] = depth_features(images, np.arange(lo, hi), refs[lo:hi], rots[lo:hi], offsets)
    return out


@numba.njit(cache=True, inline="always")
def _probe(img, size, pu, pv, r00, r01, r10, r11, ou, ov):
    """The crop value at the rotated offset ``(ou, ov)`` from ``(pu, pv)``; outside = 1."""
    u = pu + (r00 * ou + r01 * ov)
    v = pv + (r10 * ou + r11 * ov)
    col = int(np.floor((u + 1.0) * 0.5 * size))
    row = int(np.floor((v + 1.0) * 0.5 * size))
    if 0 <= col < size and 0 <= row < size:
        return img[row, col]
    return np.float32(1.0)


@numba.njit(cache=True, inline="always")
def _descend(node, left, right, feature, threshold, offsets, img, size, pu, pv, r00, r01, r10,
             r11):  # fmt: skip
    """The leaf a tree sends a reference point to: from ``node`` down to a leaf."""
    while left[node] >= 0:
        o = offsets[feature[node]]
        a = _probe(img, size, pu, pv, r00, r01, r10, r11, o[0, 0], o[0, 1])
        b = _probe(img, size, pu, pv, r00, r01, r10, r11, o[1, 0], o[1, 1])
        node = left[node] if a - b <= threshold[node] else right[node]
    return node


@numba.njit(parallel=True, cache=True)
def _apply_kernel(left, right, feature, threshold, roots, offsets, images, img_idx, refs, rots,
                  out):  # fmt: skip
    n = refs.shape[0]
    size = images.shape[1]
    for i in numba.prange(n):
        img = images[img_idx[i]]
        pu = refs[i, 0]
        pv = refs[i, 1]
        r00, r01, r10, r11 = rots[i, 0, 0], rots[i, 0, 1], rots[i, 1, 0], rots[i, 1, 1]
        for t in range(roots.shape[0]):
            out[i, t] = _descend(roots[t], left, right, feature, threshold, offsets, img, size,
                                 pu, pv, r00, r01, r10, r11)  # fmt: skip


@numba.njit(cache=True)
def sample_parts_serial(left, right, feature, threshold, roots, offsets, leaf_start, leaf_count,
                        sample_ids, targets, images, img_idx, refs, rots, local, uniforms,
                        out):  # fmt: skip
    """Traverse K forests per reference and draw M samples of each one's proposal, serially.

    The serial counterpart of :func:`_apply_kernel` followed by the forest's
    :class:`Empirical` proposal, for callers that draw for a few references per call
    (the environments: a parallel launch costs more than the work, and building the
    ``Empirical`` about 0.2 ms). ``roots (K, T)`` are the trees of K forests whose tables
    are concatenated (the five fingers of a layer, or the palm alone); ``refs (n, K, 3)``
    each forest's reference point (the parent joint; zero for the palm), ``rots (n, 2,
    2)`` the in-plane rotation; ``uniforms (n, K, M)`` in [0, 1): a uniform picks a tree
    (each weighs 1/T, as in :meth:`Forest.leaf_samples`), then a sample of its leaf
    uniformly. ``local`` targets are offsets from the reference (u, v rotated, d not:
    :meth:`HierForest._to_local`). Writes the samples, clipped to the crop, to
    ``out[i, m, 3k + ...]`` (forest k's ``dim`` columns at ``k * dim``).

    The traversal is the parallel kernel's (:func:`_descend`; ``tests/test_env_vector.py``
    checks they reach the same leaves). Call it from Python only, never from another
    cached kernel, whose cache would not see a change here.
    """
    n, parts, m = uniforms.shape
    trees = roots.shape[1]
    dim = targets.shape[1]
    size = images.shape[1]
    leaves = np.empty(trees, dtype=np.int64)
    for i in range(n):
        img = images[img_idx[i]]
        r00, r01, r10, r11 = rots[i, 0, 0], rots[i, 0, 1], rots[i, 1, 0], rots[i, 1, 1]
        for k in range(parts):
            pu, pv, pd = refs[i, k, 0], refs[i, k, 1], refs[i, k, 2]
            for t in range(trees):
                leaves[t] = _descend(roots[k, t], left, right, feature, threshold, offsets, img,
                                     size, pu, pv, r00, r01, r10, r11)  # fmt: skip
            base = k * dim
            for j in range(m):
                x = uniforms[i, k, j] * trees
                t = min(int(x), trees - 1)
                leaf = leaves[t]
                count = leaf_count[leaf]
                pick = min(int((x - t) * count), count - 1)
                row = sample_ids[leaf_start[leaf] + pick]
                if local:
                    lu = np.float64(targets[row, 0])
                    lv = np.float64(targets[row, 1])
                    wu = pu + r00 * lu + r01 * lv
                    wv = pv + r10 * lu + r11 * lv
                    wd = pd + np.float64(targets[row, 2])
                    out[i, j, base] = min(max(wu, -1.0), 1.0)
                    out[i, j, base + 1] = min(max(wv, -1.0), 1.0)
                    out[i, j, base + 2] = min(max(wd, -1.0), 1.0)
                else:
                    for d in range(dim):
                        out[i, j, base + d] = min(max(np.float64(targets[row, d]), -1.0), 1.0)


@numba.njit(parallel=True, cache=True)
def _gather_leaves(leaves, leaf_start, leaf_count, sample_ids, targets, samples, weights):
    trees = leaves.shape[1]
    for i in numba.prange(leaves.shape[0]):
        pos = 0
        for t in range(trees):
            leaf = leaves[i, t]
            c = leaf_count[leaf]
            start = leaf_start[leaf]
            w = 1.0 / (trees * c)
            for k in range(c):
                row = sample_ids[start + k]
                for j in range(targets.shape[1]):
                    samples[i, pos + k, j] = targets[row, j]
                weights[i, pos + k] = w
            pos += c


# --- one forest as arrays -------------------------------------------------------------
#: field -> (dtype kind, stored dtype, dimensions) of the arrays of one forest
_FOREST_LAYOUT = {
    "left": ("i", np.int32, 1), "right": ("i", np.int32, 1), "feature": ("i", np.int32, 1),
    "threshold": ("f", np.float64, 1), "roots": ("i", np.int64, 1),
    "leaf_start": ("i", np.int64, 1), "leaf_count": ("i", np.int64, 1),
    "sample_ids": ("i", np.int32, 1), "targets": ("f", np.float32, 2),
    "offsets": ("f", np.float64, 3),
}  # fmt: skip


@dataclass
class Forest:
    """One forest as arrays: node tables of all trees, leaf sample lists and targets."""

    left: np.ndarray  # (nodes,) int32, -1 at leaves
    right: np.ndarray  # (nodes,) int32
    feature: np.ndarray  # (nodes,) int32
    threshold: np.ndarray  # (nodes,) float64
    roots: np.ndarray  # (trees,) int64
    leaf_start: np.ndarray  # (nodes,) int64 into sample_ids
    leaf_count: np.ndarray  # (nodes,) int64
    sample_ids: np.ndarray  # (total,) int32 rows of targets
    targets: np.ndarray  # (n_train, dim) float32
    offsets: np.ndarray  # (F, 2, 2) float64

    FIELDS = ("left", "right", "feature", "threshold", "roots", "leaf_start", "leaf_count",
              "sample_ids", "targets", "offsets")  # fmt: skip

    @classmethod
    def fit(
        cls,
        features: np.ndarray,
        targets: np.ndarray,
        offsets: np.ndarray,
        *,
        trees: int,
        depth: int,
        min_leaf: int,
        seed: int,
        bootstrap: bool = True,
    ) -> Forest:
        """Grow trees on ``features (n, F)`` -> ``targets (n, dim)``; keep the leaf samples."""
        # scikit-learn grows the trees only; inference walks the stored arrays, so a
        # process that only estimates never imports it (0.6 s of a cold start)
        from sklearn.ensemble import RandomForestRegressor

        model = RandomForestRegressor(
            n_estimators=trees, max_depth=depth, min_samples_leaf=min_leaf,
            max_features=0.3, bootstrap=bootstrap, random_state=seed, n_jobs=1,
        )  # fmt: skip
        model.fit(features, targets)
        leaves = model.apply(features)  # (n, trees) leaf node ids of every training sample
        parts = {k: [] for k in ("left", "right", "feature", "threshold", "start", "count", "ids")}
        roots, node_base, id_base = [], 0, 0
        for t, est in enumerate(model.estimators_):
            tree = est.tree_
            nodes = tree.node_count
            roots.append(node_base)
            is_leaf = tree.children_left < 0
            parts["left"].append(np.where(is_leaf, -1, tree.children_left + node_base))
            parts["right"].append(np.where(is_leaf, -1, tree.children_right + node_base))
            parts["feature"].append(np.where(is_leaf, 0, tree.feature))
            parts["threshold"].append(tree.threshold)
            order = np.argsort(leaves[:, t], kind="stable")
            counts = np.bincount(leaves[:, t], minlength=nodes)
            parts["count"].append(counts)
            parts["start"].append(np.concatenate([[0], np.cumsum(counts)[:-1]]) + id_base)
            parts["ids"].append(order)
            node_base += nodes
            id_base += len(order)
        cat = {k: np.concatenate(v) for k, v in parts.items()}
        return cls(
            cat["left"].astype(np.int32), cat["right"].astype(np.int32),
            cat["feature"].astype(np.int32), cat["threshold"].astype(np.float64),
            np.array(roots, dtype=np.int64), cat["start"].astype(np.int64),
            cat["count"].astype(np.int64), cat["ids"].astype(np.int32),
            targets.astype(np.float32), offsets.astype(np.float64),
        )  # fmt: skip

    def apply(
        self, images: np.ndarray, img_idx: np.ndarray, refs: np.ndarray, rots: np.ndarray
    ) -> np.ndarray:
        """Leaf node ``(n, trees)`` reached by each reference."""
        out = np.empty((refs.shape[0], self.roots.shape[0]), dtype=np.int64)
        if refs.shape[0]:
            _apply_kernel(
                self.left, self.right, self.feature, self.threshold, self.roots, self.offsets,
                np.ascontiguousarray(images, dtype=np.float32),
                np.ascontiguousarray(img_idx, dtype=np.int64),
                np.ascontiguousarray(refs, dtype=np.float64),
                np.ascontiguousarray(rots, dtype=np.float64), out,
            )  # fmt: skip
        return out

    def leaf_samples(self, leaves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Targets ``(n, L, dim)`` in the reached leaves and their weights ``(n, L)``.

        Each tree's leaf shares weight 1/trees among its samples; rows are padded to
        the largest union with zero weight.
        """
        counts = self.leaf_count[leaves]  # (n, T)
        width = int(counts.sum(axis=1).max())
        n = leaves.shape[0]
        samples = np.zeros((n, width, self.targets.shape[1]), dtype=np.float64)
        weights = np.zeros((n, width))
        _gather_leaves(leaves, self.leaf_start, self.leaf_count, self.sample_ids, self.targets,
                       samples, weights)  # fmt: skip
        return samples, weights

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The forest's arrays keyed ``prefix/field`` for an ``.npz`` file."""
        return {f"{prefix}/{k}": getattr(self, k) for k in self.FIELDS}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str, where: str) -> Forest:
        """Rebuild a forest from ``arrays``, checking every table before the kernels see it.

        Each array must be there with numbers of the right kind (integers or floats,
        converted to the kernels' dtypes), the right shape and finite values; every
        index (children, features, roots, leaf sample ranges, sample ids) must point
        inside its array, and children after their parent, so that traversal ends.
        """
        parts = {}
        for k, (kind, dtype, ndim) in _FOREST_LAYOUT.items():
            name = f"{prefix}/{k}"
            if name not in arrays:
                raise ValueError(f"{where}: forest file lacks array {name!r}")
            arr = arrays[name]
            ok = arr.dtype.kind in ("iu" if kind == "i" else "f")
            if not ok or arr.ndim != ndim:
                what = "integers" if kind == "i" else "floats"
                raise ValueError(
                    f"{where}: array {name} must hold {what} in {ndim} dimension(s), "
                    f"got {arr.dtype} of shape {arr.shape}"
                )
            if kind == "f" and not np.all(np.isfinite(arr)):
                raise ValueError(f"{where}: array {name} contains NaN or inf")
            if kind == "i" and arr.size and (arr.min() < -1 or arr.max() >= np.iinfo(dtype).max):
                raise ValueError(f"{where}: array {name} has out-of-range values")
            parts[k] = np.ascontiguousarray(arr, dtype=dtype)
        nodes = parts["left"].shape[0]
        for k in ("right", "feature", "threshold", "leaf_start", "leaf_count"):
            if parts[k].shape != (nodes,):
                raise ValueError(
                    f"{where}: array {prefix}/{k} has shape {parts[k].shape}, expected ({nodes},)"
                )
        if parts["offsets"].shape[1:] != (2, 2):
            raise ValueError(
                f"{where}: array {prefix}/offsets has shape {parts['offsets'].shape}, "
                f"expected (F, 2, 2)"
            )
        if nodes == 0 or parts["roots"].shape[0] == 0:
            raise ValueError(f"{where}: forest {prefix} has no trees")
        cls._check_indices(parts, prefix, where)
        return cls(**parts)

    @staticmethod
    def _check_indices(parts: dict[str, np.ndarray], prefix: str, where: str) -> None:
        """Refuse any index that would read outside its array or make traversal loop."""
        nodes = parts["left"].shape[0]
        ids = np.arange(nodes)
        inner = parts["left"] >= 0
        leaf = ~inner
        start, count = parts["leaf_start"][leaf], parts["leaf_count"][leaf]
        total = parts["sample_ids"].shape[0]
        checks = {
            "left": np.any(parts["left"][inner] <= ids[inner])
            | np.any(parts["left"][inner] >= nodes),
            "right": np.any(parts["right"][inner] <= ids[inner])
            | np.any(parts["right"][inner] >= nodes),
            "feature": np.any(parts["feature"][inner] < 0)
            | np.any(parts["feature"][inner] >= len(parts["offsets"])),
            "roots": np.any(parts["roots"] < 0) | np.any(parts["roots"] >= nodes),
            "leaf_start": np.any(start < 0) | np.any(start >= total),
            "leaf_count": np.any(count < 1) | np.any(start + count > total),
            "sample_ids": np.any(parts["sample_ids"] < 0)
            | np.any(parts["sample_ids"] >= len(parts["targets"])),
        }
        meaning = {
            "left": f"children must come after their node and lie in 0..{nodes - 1}",
            "right": f"children must come after their node and lie in 0..{nodes - 1}",
            "feature": f"features must lie in 0..{len(parts['offsets']) - 1}",
            "roots": f"roots must lie in 0..{nodes - 1}",
            "leaf_start": f"leaves must start in the {total} sample ids",
            "leaf_count": f"every leaf holds at least one sample, within the {total} sample ids",
            "sample_ids": f"sample ids must lie in 0..{len(parts['targets']) - 1}",
        }
        for k, bad in checks.items():
            if bad:
                raise ValueError(
                    f"{where}: array {prefix}/{k} has out-of-range indices ({meaning[k]})"
                )


def _random_offsets(rng: np.random.Generator, count: int, radius: float) -> np.ndarray:
    """``count`` probe-offset pairs within ``radius``; half of them probe the reference itself."""
    offsets = rng.uniform(-radius, radius, size=(count, 2, 2))
    offsets[rng.random(count) < 0.5, 1] = 0.0
    return offsets


# --- the regressors -----------------------------------------------------------------
class _ForestRegressor(Regressor):
    """Shared fitting options, saving and loading of the two forest regressors."""

    kind = ""

    def __init__(
        self,
        *,
        trees: int = 3,
        depth: int = 15,
        min_leaf: int = 5,
        features: int = 400,
        bootstrap: bool = True,
        augment: int = 0,
        seed: int = 0,
    ) -> None:
        if type(augment) is bool or not isinstance(augment, (int, np.integer)) or augment < 0:
            raise ValueError(
                f"forest option augment must be a whole number >= 0 (augmented copies of "
                f"each training crop), got {augment!r}"
            )
        self.trees, self.depth, self.min_leaf = trees, depth, min_leaf
        self.features, self.bootstrap, self.seed = features, bootstrap, seed
        self.augment = int(augment)
        self.forests_: dict[str, Forest] = {}

    def get_params(self) -> dict:
        return {"trees": self.trees, "depth": self.depth, "min_leaf": self.min_leaf,
                "features": self.features, "bootstrap": self.bootstrap,
                "augment": self.augment, "seed": self.seed}  # fmt: skip

    def _training_arrays(
        self, batch: CropBatch, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """The images and joints the forests train on: the crops and ``augment`` copies.

        The copies' generator is spawned from ``rng`` (the fit's seed), which leaves
        ``rng``'s own draws, and so ``augment=0``, exactly as without augmentation.
        """
        if batch.joints is None:
            raise ValueError("fitting needs labelled crops (joints)")
        if not self.augment:
            return batch.images, batch.joints
        child = rng.spawn(1)[0]
        seed = int(child.integers(2**63))
        return augmented_copies(batch.images, batch.joints, self.augment, seed)

    def _tree_options(self, seed: int) -> dict:
        return {"trees": self.trees, "depth": self.depth, "min_leaf": self.min_leaf,
                "seed": seed, "bootstrap": self.bootstrap}  # fmt: skip

    def _check_fitted(self) -> None:
        if not self.forests_:
            raise ValueError(f"{type(self).__name__} is not fitted; call fit() or load a model")

    def save(self, path: str | Path) -> None:
        """Write the forests and options to an ``.npz`` of plain arrays, atomically."""
        self._check_fitted()
        import io

        meta = {"format": FORMAT, "version": VERSION, "kind": self.kind,
                "options": self.get_params()}  # fmt: skip
        arrays = {"meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}
        for key, forest in self.forests_.items():
            arrays.update(forest.arrays(key))
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> _ForestRegressor:
        """Load a forest file written by :meth:`save` (no unpickling)."""
        path = Path(path)
        arrays = load_npz(path, "forest file")  # headers checked against the archive first
        if "meta" not in arrays:
            raise ValueError(f"{path}: not a handsearch forest file (no 'meta')")
        try:
            meta = json.loads(arrays.pop("meta").tobytes().decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: corrupt forest metadata ({exc})") from exc
        check_model_header(meta, str(path), FORMAT, VERSION, cls.kind)
        options = cls._checked_options(meta.get("options"), str(path))
        try:
            model = cls(**options)
        except ValueError as exc:  # an option the constructor refuses (augment < 0)
            raise ValueError(f"{path}: {exc}") from None
        prefixes = sorted({k.split("/")[0] for k in arrays})
        model.forests_ = {p: Forest.from_arrays(arrays, p, str(path)) for p in prefixes}
        model._validate_loaded(str(path))
        return model

    @classmethod
    def _checked_options(cls, options: object, where: str) -> dict:
        """The options of a file's metadata, each a known option of this regressor."""
        if not isinstance(options, dict):
            raise ValueError(f"{where}: forest metadata 'options' must be an object")
        known = cls().get_params()
        unknown = [k for k in options if k not in known]
        if unknown:
            raise ValueError(
                f"{where}: unknown {cls.kind} option {unknown[0]!r} in the metadata; "
                f"known options: {', '.join(known)}"
            )
        for key, value in options.items():
            default = known[key]
            kind = bool if isinstance(default, bool) else (int, float)
            if (type(value) is bool and kind is not bool) or not isinstance(value, kind):
                what = "true or false" if kind is bool else "a number"
                raise ValueError(f"{where}: forest option {key!r} is {value!r}, not {what}")
        return options

    def _validate_loaded(self, where: str) -> None:
        """Check that every forest the regressor needs is there."""

    def _check_targets(self, where: str, sizes: dict[str, int]) -> None:
        """Each forest's targets have the number of columns its proposals read."""
        for key, size in sizes.items():
            got = self.forests_[key].targets.shape[1]
            if got != size:
                raise ValueError(f"{where}: array {key}/targets has {got} columns, expected {size}")


class HolisticForest(_ForestRegressor):
    """One forest from the whole crop to all 21 joints; proposals ignore earlier layers."""

    name = "forest-holistic"
    kind = "forest-holistic"
    hierarchical = False

    def fit(self, batch: CropBatch, rng: np.random.Generator | int | None = None) -> HolisticForest:
        rng = np.random.default_rng(self.seed if rng is None else rng)
        images, joints = self._training_arrays(batch, rng)
        n = len(images)
        offsets = _random_offsets(rng, self.features, 0.8)
        refs, rots = np.zeros((n, 2)), np.broadcast_to(np.eye(2), (n, 2, 2))
        x = _training_features(images, refs, rots, offsets)
        y = joints.reshape(n, NUM_JOINTS * 3)
        self.forests_ = {"all": Forest.fit(x, y, offsets, **self._tree_options(self.seed))}
        return self

    def _validate_loaded(self, where: str) -> None:
        if set(self.forests_) != {"all"}:
            raise ValueError(f"{where}: a holistic forest file must hold exactly the forest 'all'")
        self._check_targets(where, {"all": NUM_JOINTS * 3})

    def propose(self, batch: CropBatch, context: Context) -> Proposal:
        self._check_fitted()
        n, chains = len(batch), context.chains(len(batch))
        forest = self.forests_["all"]
        leaves = forest.apply(batch.images, np.arange(n), np.zeros((n, 2)),
                              np.broadcast_to(np.eye(2), (n, 2, 2)))  # fmt: skip
        samples, weights = forest.leaf_samples(leaves)
        cols = np.array([[3 * j, 3 * j + 1, 3 * j + 2] for j in LAYERS[context.layer]]).ravel()
        samples = np.broadcast_to(samples[:, None, :, cols], (n, chains, *samples.shape[1:2],
                                                               len(cols)))  # fmt: skip
        return Empirical(samples, np.broadcast_to(weights[:, None], (n, chains, weights.shape[1])))


class HierForest(_ForestRegressor):
    """The palm from the whole crop, then one forest per finger joint around its parent.

    Finger forests see the crop rotated upright by the palm's in-plane angle θ and
    regress the child's offset from its parent (u, v rotated, d not). During fitting,
    parents and θ are the ground truth plus noise (``parent_noise`` in normalised
    units, ``angle_noise`` rad), so the forests tolerate imperfect earlier layers.
    """

    name = "forest"
    kind = "forest"
    hierarchical = True

    def __init__(self, *, parent_noise: float = 0.03, angle_noise: float = 0.1, **options) -> None:
        super().__init__(**options)
        self.parent_noise, self.angle_noise = parent_noise, angle_noise

    def get_params(self) -> dict:
        return {**super().get_params(), "parent_noise": self.parent_noise,
                "angle_noise": self.angle_noise}  # fmt: skip

    def _validate_loaded(self, where: str) -> None:
        expected = {"palm"} | {f"L{layer}F{f}" for layer in (1, 2, 3) for f in range(5)}
        if set(self.forests_) != expected:
            raise ValueError(f"{where}: a hierarchical forest file must hold {sorted(expected)}")
        self._check_targets(where, {k: 3 * len(LAYERS[0]) if k == "palm" else 3 for k in expected})

    def fit(self, batch: CropBatch, rng: np.random.Generator | int | None = None) -> HierForest:
        rng = np.random.default_rng(self.seed if rng is None else rng)
        images, joints = self._training_arrays(batch, rng)
        n = len(images)
        joints = joints.astype(np.float64)
        forests = {}
        offsets = _random_offsets(rng, self.features, 0.8)
        x = _training_features(images, np.zeros((n, 2)), np.broadcast_to(np.eye(2), (n, 2, 2)),
                               offsets)  # fmt: skip
        y = joints[:, list(LAYERS[0])].reshape(n, -1)
        forests["palm"] = Forest.fit(x, y, offsets, **self._tree_options(self.seed))
        theta = in_plane_angle(joints) + rng.normal(0, self.angle_noise, n)
        rots = rotation_2d(theta)
        for layer in (1, 2, 3):
            for f, chain in enumerate(FINGERS):
                parent = joints[:, chain[layer - 1]] + rng.normal(0, self.parent_noise, (n, 3))
                offsets = _random_offsets(rng, self.features, 0.4)
                x = _training_features(images, parent[:, :2], rots, offsets)
                y = self._to_local(joints[:, chain[layer]], parent, rots)
                seed = self.seed + 10 * layer + f
                forests[f"L{layer}F{f}"] = Forest.fit(x, y, offsets, **self._tree_options(seed))
        self.forests_ = forests
        return self

    @staticmethod
    def _to_local(child: np.ndarray, parent: np.ndarray, rots: np.ndarray) -> np.ndarray:
        uv = np.einsum("nji,nj->ni", rots, child[:, :2] - parent[:, :2])  # R^T (child - parent)
        return np.concatenate([uv, child[:, 2:3] - parent[:, 2:3]], axis=1)

    def propose(self, batch: CropBatch, context: Context) -> Proposal:
        self._check_fitted()
        n = len(batch)
        if context.layer == 0:
            chains = context.chains(n)
            forest = self.forests_["palm"]
            leaves = forest.apply(batch.images, np.arange(n), np.zeros((n, 2)),
                                  np.broadcast_to(np.eye(2), (n, 2, 2)))  # fmt: skip
            samples, weights = forest.leaf_samples(leaves)
            return Empirical(
                np.broadcast_to(samples[:, None], (n, chains, *samples.shape[1:])),
                np.broadcast_to(weights[:, None], (n, chains, weights.shape[1])),
            )
        fixed = context.require_fixed(n)
        chains = fixed.shape[1]
        flat = fixed.reshape(n * chains, NUM_JOINTS, 3)
        rots = rotation_2d(in_plane_angle(flat))
        img_idx = np.repeat(np.arange(n), chains)
        parts = []
        for f, chain in enumerate(FINGERS):
            forest = self.forests_[f"L{context.layer}F{f}"]
            parent = flat[:, chain[context.layer - 1]]
            leaves = forest.apply(batch.images, img_idx, parent[:, :2], rots)
            local, weights = forest.leaf_samples(leaves)  # (n*chains, L, 3)
            world = np.empty_like(local)
            lu, lv = local[..., 0], local[..., 1]
            world[..., 0] = parent[:, None, 0] + rots[:, 0, 0, None] * lu + rots[:, 0, 1, None] * lv
            world[..., 1] = parent[:, None, 1] + rots[:, 1, 0, None] * lu + rots[:, 1, 1, None] * lv
            world[..., 2] = parent[:, None, 2] + local[..., 2]
            parts.append(Empirical(world.reshape(n, chains, *world.shape[1:]),
                                   weights.reshape(n, chains, -1)))  # fmt: skip
        return Independent(parts)
