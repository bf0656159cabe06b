"""Inverse kinematics: fit the 26-DoF hand to labelled joints, and calibrate a skeleton.

The fit is a bounded least-squares problem per frame (``scipy.optimize.least_squares``,
trust-region reflective, the joint limits of :func:`handsearch.hand.joint_limits` as
bounds): find the global rotation and translation, the 20 finger angles and a
uniform scale whose joints are nearest to the labelled joints that have a
counterpart in our skeleton (a :class:`~handsearch.hand.joint_map.JointMap`). The
hand shape is the data set's own skeleton, calibrated once from its labels
(:func:`calibrate_skeleton`): benchmarks place their joints differently (ICVL's
fingers are about 30 % shorter relative to its palm than ours), and fitting the wrong
bone lengths would bend the fingers to make up the difference. The global rotation
starts from Kabsch alignments of the labelled joints with 64 template articulations;
in a sequence the previous frame's fit is tried too. Skeletons whose labelled hands
are mirror images of our right hand (ICVL) are fitted mirrored; angles do not depend
on the side. ``refine`` lets any optimizer polish each solution (the CLI's
``data fit-poses --optimizer`` passes one from :mod:`handsearch.optimizers`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from handsearch.hand.alignment import kabsch
from handsearch.hand.joint_map import JointMap
from handsearch.hand.kinematics import forward_kinematics, joint_limits, sample_articulations
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import FINGERS, NUM_JOINTS, PALM

__all__ = ["PARAM_SCALE", "SCALE_BOUNDS", "PoseFit", "calibrate_skeleton", "fit_labels"]

#: Bounds of the uniform scale fitted on top of the data set's skeleton.
SCALE_BOUNDS = (0.6, 1.6)
#: Typical scale of each of the 27 fitted numbers (26 parameters and the scale).
PARAM_SCALE = np.r_[np.ones(3), np.full(3, 10.0), np.ones(20), 0.1]
_MIRROR = np.array([-1.0, 1.0, 1.0])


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
            x_scale=PARAM_SCALE,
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
