"""How good a predicted distribution is: the sample-based errors of Chapter 6.6 (Table 6.1).

A density regressor (SGN, MDN, HMDN) gives, per frame, a distribution over every
joint. We draw ``K`` samples per joint, map them to camera-frame millimetres, and
measure, for visible and occluded joints separately (the frame's ``visible`` flags):

**Expected error** (Table 6.1): the mean over the samples of the 3D distance of a
sample to the true joint, then the mean over joints — "the average of the error of
one hypothesis to the ground truth weighted by its probability".

**Minimum of K** (Fig. 6.9b): the smallest distance to the truth among the first K
samples of a joint, averaged over joints. The first K of one draw of ``max(ks)``
samples, so it never increases with K.

**Set distance** (last row of Table 6.1): the thesis "draw[s] multiple samples from
the predicted distribution and measure[s] the minimum distance between the set of
drawn samples and the set of pose labels". The sentence fixes neither direction
nor averaging; read literally (the minimum over all sample–label pairs) one lucky
sample near any one label would score 0 however the rest lie. We read it as how
well the samples *cover* the labels, which is what the thesis says it measures
("how well the predicted distribution aligns with the target distribution"): for a
joint with samples S (the first K) and labels Y (the truth and the joint's
alternative labels, ``Frame.alt_joints``),

    d(S, Y) = (1 / |Y|) · Σ_{y ∈ Y} min_{s ∈ S} ‖s − y‖,

every label reached by its nearest sample, averaged over the labels (a one-sided
Chamfer distance, labels to samples). With one label it is the minimum of K.
The literal reading, ``min_{s, y} ‖s − y‖``, is reported next to it
(``set_min_pair_mm``). Only occluded joints that have at least one alternative
label count (an alternative differs from the truth only at occluded joints, so a
visible joint's label set is just the truth); on data without alternative labels
(no frame has ``alt_joints``) every occluded joint counts with the truth as its
only label, and the result says ``alternatives: false``.

Success curves (Fig. 6.9a): per threshold D, the proportion of joints whose
minimum-of-K error is within D, and (``sample``) the proportion of samples within D
of their truth — the curve that matches the expected error.

The thesis averages 100 repetitions of the sampling; here the K = ``max(ks)``
samples of every joint of every frame are one such average already (the expected
error), and min-of-K and the set distance are averaged over all frames' joints.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from handsearch.data.frame import Frame
from handsearch.hand.skeleton import LAYERS, NUM_JOINTS
from handsearch.metrics.joints import DEFAULT_THRESHOLDS_MM
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.inputs import CropBatch
from handsearch.scale import Backend, LocalBackend, Shared

__all__ = [
    "DistributionErrors",
    "check_sample_counts",
    "draw_joint_samples",
    "evaluate_distributions",
    "joint_errors_of_samples",
    "label_sets",
    "sample_frames",
]

#: Frames per regressor call and per distance computation (bounds the memory).
CHUNK = 32
#: An alternative label closer than this to the truth (mm) is the truth itself.
SAME_LABEL_MM = 1e-3


def check_sample_counts(ks: Sequence[int]) -> list[int]:
    """The sample counts K, sorted and without repeats; each must be an integer >= 1."""
    values = list(ks)
    if not values:
        raise ValueError("give at least one sample count K")
    for k in values:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"sample counts K must be integers >= 1, got {k!r}")
    return sorted({int(k) for k in values})


def draw_joint_samples(
    regressor: Regressor, batch: CropBatch, count: int, rng: np.random.Generator
) -> np.ndarray:
    """``count`` samples of every joint ``(B, count, 21, 3)``, camera-frame mm.

    Each layer's proposal is sampled on its own, with no joints fixed: the
    distributions of a holistic regressor (SGN, MDN, HMDN) do not depend on them.
    """
    if regressor.hierarchical:
        raise ValueError(
            f"{regressor.name or type(regressor).__name__} is hierarchical: its proposals "
            "depend on joints fixed by earlier layers; the distribution evaluation takes "
            "holistic density regressors (sgn, mdn, hmdn)"
        )
    n = len(batch)
    uvd = np.empty((n, count, NUM_JOINTS, 3))
    for layer, ids in enumerate(LAYERS):
        proposal = regressor.propose(batch, Context(layer))
        drawn = np.asarray(proposal.sample(count, rng), dtype=np.float64)
        if drawn.shape != (n, 1, count, 3 * len(ids)):
            raise ValueError(
                f"layer {layer} proposal sampled {drawn.shape}, expected "
                f"{(n, 1, count, 3 * len(ids))}"
            )
        uvd[:, :, list(ids)] = drawn[:, 0].reshape(n, count, len(ids), 3)
    return batch.to_xyz(uvd)


def label_sets(frames: Sequence[Frame]) -> tuple[np.ndarray, np.ndarray]:
    """Every joint's labels ``(N, L, 21, 3)`` mm and which are real ``(N, L, 21)``.

    Label 0 is the truth; labels 1.. are the frame's alternatives (``alt_joints``)
    where they differ from the truth (an alternative copies the truth exactly at the
    joints it does not re-draw). ``L = 1 + `` the most alternatives of any frame.
    """
    most = max((0 if f.alt_joints is None else len(f.alt_joints)) for f in frames)
    labels = np.zeros((len(frames), 1 + most, NUM_JOINTS, 3))
    real = np.zeros((len(frames), 1 + most, NUM_JOINTS), dtype=bool)
    for i, frame in enumerate(frames):
        truth = np.asarray(frame.joints, dtype=np.float64)
        labels[i, :] = truth
        real[i, 0] = True
        if frame.alt_joints is not None and len(frame.alt_joints):
            alt = np.asarray(frame.alt_joints, dtype=np.float64)
            labels[i, 1 : 1 + len(alt)] = alt
            real[i, 1 : 1 + len(alt)] = np.linalg.norm(alt - truth, axis=-1) > SAME_LABEL_MM
    return labels, real


@dataclass(frozen=True)
class DistributionErrors:
    """Per-joint results on N frames for the sample counts ``ks``.

    ``expected`` ``(N, 21)`` mean sample-to-truth distance (mm) over ``max(ks)``
    samples; ``min_of_k`` and ``set_distance`` / ``set_min_pair`` ``(len(ks), N, 21)``
    (NaN where a joint does not count for the set distance); ``within`` ``(N, 21, T)``
    the fraction of a joint's samples within each threshold of ``thresholds``;
    ``visible`` and ``in_set`` ``(N, 21)``; ``alternatives`` whether any frame has
    alternative labels.
    """

    ks: tuple[int, ...]
    expected: np.ndarray
    min_of_k: np.ndarray
    set_distance: np.ndarray
    set_min_pair: np.ndarray
    within: np.ndarray
    thresholds: np.ndarray
    visible: np.ndarray
    in_set: np.ndarray
    alternatives: bool

    def success(self) -> dict[str, Any]:
        """Success curves (Fig. 6.9a): per group, ``sample`` and ``min_of_<K>`` over thresholds."""
        out: dict[str, Any] = {"thresholds_mm": [float(t) for t in self.thresholds]}
        for group, mask in (("visible", self.visible), ("occluded", ~self.visible)):
            curves: dict[str, list[float] | None] = {}
            curves["sample"] = (
                [float(v) for v in self.within[mask].mean(axis=0)] if mask.any() else None
            )
            for k, errors in zip(self.ks, self.min_of_k):
                curves[f"min_of_{k}"] = (
                    [float(v) for v in (errors[mask][:, None] <= self.thresholds).mean(axis=0)]
                    if mask.any()
                    else None
                )
            out[group] = curves
        return out

    def summary(self) -> dict[str, Any]:
        """The JSON-ready numbers: the ``metrics.json`` contract keys and joint counts."""

        def mean(values: np.ndarray, mask: np.ndarray) -> float | None:
            return float(values[mask].mean()) if mask.any() else None

        occluded = ~self.visible
        return {
            "visible_mm": mean(self.expected, self.visible),
            "occluded_mm": mean(self.expected, occluded),
            "min_of_k_mm": {
                str(k): {"visible": mean(e, self.visible), "occluded": mean(e, occluded)}
                for k, e in zip(self.ks, self.min_of_k)
            },
            "set_distance_mm": {
                str(k): mean(d, self.in_set) for k, d in zip(self.ks, self.set_distance)
            },
            "set_min_pair_mm": {
                str(k): mean(d, self.in_set) for k, d in zip(self.ks, self.set_min_pair)
            },
            "alternatives": self.alternatives,
            "joints": {
                "visible": int(self.visible.sum()),
                "occluded": int(occluded.sum()),
                "set_distance": int(self.in_set.sum()),
            },
            "samples": max(self.ks),
        }


def joint_errors_of_samples(
    samples: np.ndarray,
    labels: np.ndarray,
    real: np.ndarray,
    visible: np.ndarray,
    ks: Sequence[int],
    *,
    alternatives: bool | None = None,
    thresholds: np.ndarray | None = None,
) -> DistributionErrors:
    """The per-joint errors of samples ``(N, K, 21, 3)`` against labels (see :func:`label_sets`).

    ``samples`` must hold at least ``max(ks)`` samples per joint; ``labels[:, 0]`` is
    the truth. ``alternatives`` says whether alternative labels were computed (default:
    whether any is real): then the set distance takes the occluded joints that have
    one; otherwise every occluded joint, with the truth alone.
    """
    ks = tuple(check_sample_counts(ks))
    samples = np.asarray(samples, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.float64)
    real = np.asarray(real, dtype=bool)
    visible = np.asarray(visible, dtype=bool)
    n = samples.shape[0]
    if samples.ndim != 4 or samples.shape[2:] != (NUM_JOINTS, 3):
        raise ValueError(f"samples must have shape (N, K, 21, 3), got {samples.shape}")
    if samples.shape[1] < ks[-1]:
        raise ValueError(f"{samples.shape[1]} samples per joint, but K up to {ks[-1]} asked")
    if labels.ndim != 4 or labels.shape[0] != n or labels.shape[2:] != (NUM_JOINTS, 3):
        raise ValueError(f"labels must have shape ({n}, L, 21, 3), got {labels.shape}")
    if real.shape != labels.shape[:3] or visible.shape != (n, NUM_JOINTS):
        raise ValueError(
            f"label mask {real.shape} / visibility {visible.shape} do not fit labels {labels.shape}"
        )
    if not (np.all(np.isfinite(samples)) and np.all(np.isfinite(labels))):
        raise ValueError("samples or labels contain NaN or inf")
    t = DEFAULT_THRESHOLDS_MM if thresholds is None else np.asarray(thresholds, dtype=np.float64)
    samples = samples[:, : ks[-1]]
    has_alt = real[:, 1:].any(axis=1)  # (N, 21)
    if alternatives is None:
        alternatives = bool(has_alt.any())
    in_set = ~visible & (has_alt if alternatives else True)

    expected = np.empty((n, NUM_JOINTS))
    within = np.empty((n, NUM_JOINTS, len(t)))
    min_of_k = np.empty((len(ks), n, NUM_JOINTS))
    set_distance = np.full((len(ks), n, NUM_JOINTS), np.nan)
    set_min_pair = np.full((len(ks), n, NUM_JOINTS), np.nan)
    for lo in range(0, n, CHUNK):
        s = slice(lo, min(n, lo + CHUNK))
        err = np.linalg.norm(samples[s] - labels[s, None, 0], axis=-1)  # (b, K, 21)
        expected[s] = err.mean(axis=1)
        within[s] = (err[..., None] <= t).mean(axis=1)
        running = np.minimum.accumulate(err, axis=1)  # min over the first k samples
        min_of_k[:, s] = running[:, [k - 1 for k in ks]].transpose(1, 0, 2)
        # label-to-sample distances (b, L, K, 21), the minimum over the first k samples
        dist = np.linalg.norm(labels[s, :, None] - samples[s, None], axis=-1)
        nearest = np.minimum.accumulate(dist, axis=2)[:, :, [k - 1 for k in ks]]  # (b, L, k, 21)
        mask = real[s, :, None]
        count = mask.sum(axis=1)  # (b, 1, 21)
        mean_over_labels = np.where(mask, nearest, 0.0).sum(axis=1) / count
        min_over_labels = np.where(mask, nearest, np.inf).min(axis=1)
        chunk_set = in_set[s][None]
        set_distance[:, s] = np.where(chunk_set, mean_over_labels.transpose(1, 0, 2), np.nan)
        set_min_pair[:, s] = np.where(chunk_set, min_over_labels.transpose(1, 0, 2), np.nan)
    return DistributionErrors(ks, expected, min_of_k, set_distance, set_min_pair, within, t,
                              visible, in_set, bool(alternatives))  # fmt: skip


def _check_frames(frames: Sequence[Frame]) -> None:
    for i, frame in enumerate(frames):
        where = frame.meta.get("source", f"frame {i}")
        if frame.joints is None:
            raise ValueError(f"{where}: frame {i} has no joint labels; nothing to measure")
        if frame.visible is None:
            raise ValueError(
                f"{where}: frame {i} has no visibility labels (visible); the evaluation "
                "splits joints into visible and occluded by them"
            )


def sample_frames(
    regressor: Regressor | Shared,
    frames: Sequence[Frame] | Shared,
    lo: int,
    hi: int,
    count: int,
    seed: int,
    centers: np.ndarray | None = None,
) -> np.ndarray:
    """``count`` samples of every joint of frames ``lo .. hi - 1`` ``(hi - lo, count, 21, 3)``.

    One task of a backend (``regressor`` and ``frames`` may be its shared handles).
    The frames draw from a generator seeded with ``[seed, lo]``, so their samples do
    not depend on where they were drawn. ``centers`` are those frames' crop centres.
    """
    if isinstance(regressor, Shared):
        regressor = regressor.get()
    if isinstance(frames, Shared):
        frames = frames.get()
    batch = CropBatch.from_frames([frames[i] for i in range(lo, hi)], centers=centers)
    return draw_joint_samples(regressor, batch, count, np.random.default_rng([seed, lo]))


def evaluate_distributions(
    regressor: Regressor,
    frames: Sequence[Frame],
    ks: Sequence[int],
    seed: int = 0,
    *,
    keep: Sequence[int] = (),
    centers: np.ndarray | None = None,
    backend: Backend | None = None,
    load_regressor: Callable[[], Regressor] | None = None,
    load_frames: Callable[[], Sequence[Frame]] | None = None,
) -> tuple[DistributionErrors, np.ndarray]:
    """Sample ``max(ks)`` points per joint of every frame and measure them.

    Returns the :class:`DistributionErrors` and the samples ``(len(keep), K, 21, 3)``
    mm of the frames indexed by ``keep`` (for figures). ``centers`` ``(frames, 3)`` mm
    are the crops' centres (None: the depth-only estimate, see
    :meth:`~handsearch.regressors.inputs.CropBatch.from_frames`). Every chunk of
    :data:`CHUNK` frames is seeded from ``seed`` and its first frame's index
    (:func:`sample_frames`), so the samples are the same on any ``backend``; with one,
    the chunks are its tasks, which get the regressor and the frames once per worker
    (``load_regressor`` and ``load_frames`` make them again in a local worker process).
    """
    ks = check_sample_counts(ks)
    frames = list(frames)
    if not frames:
        raise ValueError("no frames to evaluate")
    _check_frames(frames)
    if backend is not None and (load_regressor is None or load_frames is None):
        raise ValueError("evaluate_distributions: a backend needs load_regressor and "
                         "load_frames for its workers")  # fmt: skip
    keep = [int(i) for i in keep]
    n = len(frames)
    where = np.asarray(centers) if centers is not None else None
    starts = list(range(0, n, CHUNK))
    if backend is None:
        backend, model, data = LocalBackend(1), regressor, frames
    else:
        name = regressor.name or type(regressor).__name__
        model = backend.share(regressor, f"eval-dist-model:{name}:{id(regressor)}",
                              load_regressor)  # fmt: skip
        data = backend.share(frames, f"eval-dist-frames:{id(frames)}:{n}", load_frames)
    tasks = [(model, data, lo, min(n, lo + CHUNK), ks[-1], seed,
              None if where is None else where[lo : lo + CHUNK]) for lo in starts]  # fmt: skip
    samples = np.empty((n, ks[-1], NUM_JOINTS, 3))
    for k, drawn in backend.map(sample_frames, tasks):
        samples[starts[k] : starts[k] + len(drawn)] = drawn
    labels, real = label_sets(frames)
    visible = np.stack([np.asarray(f.visible, dtype=bool) for f in frames])
    alternatives = any(f.alt_joints is not None for f in frames)  # computed, even if none exist
    errors = joint_errors_of_samples(samples, labels, real, visible, ks,
                                     alternatives=alternatives)  # fmt: skip
    return errors, samples[keep]
