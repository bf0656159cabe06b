"""Fit the sphere model's thickness to the observed hand before the golden energy selects.

The golden energy compares a rendered sphere model with the observed depth, and the
spheres' radii come from a hand shape, the default adult hand unless told otherwise.
Real hands — and the built-in data set's — range from slender to stocky: a model too
thin leaves observed hand unexplained along every finger, one too thick spills onto
the background, and either way the energy's minimum moves off the true pose (the
fingers slide to where the wrong radius fits the silhouette best). The bone lengths
need no fitting: the spheres' centres come from the hypothesis' own joints.

:func:`fit_thickness` picks one scale of the default thickness per frame, the one
under which the best chains explain the observation best (the mean golden energy of
the ``k`` lowest of the ``pool`` best chains at the default thickness). On 100
held-out third-person frames it recovered the true thickness ratio with a
correlation of 0.82 and lowered the recombined answer's error from 6.40 to 6.13 mm
(README, *Selection*).
"""

from __future__ import annotations

import numpy as np

from handsearch.energy.golden import GoldenEnergy

__all__ = ["THICKNESS_SCALES", "fit_thickness"]

#: The thickness scales :func:`fit_thickness` tries, relative to ``energy.shape``: the
#: built-in shape model's hands span about 0.72-1.38 of the default thickness.
THICKNESS_SCALES: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.2, 1.3)


def fit_thickness(
    energy: GoldenEnergy,
    poses: np.ndarray,
    *,
    energies: np.ndarray | None = None,
    scales: tuple[float, ...] = THICKNESS_SCALES,
    pool: int = 20,
    k: int = 10,
) -> tuple[GoldenEnergy, float]:
    """The energy at the thickness scale that best explains the frame, and that scale.

    ``poses`` ``(N, 21, 3)`` mm are the frame's hypotheses (HSO's chains); ``energies``
    their energies under ``energy`` if known. The ``pool`` lowest of them are scored
    under each scale of ``energy.shape``'s thickness in ``scales``; the scale whose
    ``k`` lowest energies have the lowest mean wins; the unscaled shape is always
    tried, first, and wins ties. Cost: ``N + len(scales) × pool`` evaluations at
    most (``N`` only when ``energies`` is not given).
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or len(poses) == 0:
        raise ValueError(f"poses must have shape (N, 21, 3) with N >= 1, got {poses.shape}")
    if not scales or not all(np.isfinite(s) and s > 0 for s in scales):
        raise ValueError(f"thickness scales must be positive numbers, got {scales!r}")
    if pool < 1 or k < 1:
        raise ValueError(f"pool and k must be >= 1, got pool={pool}, k={k}")
    energies = energy(poses) if energies is None else np.asarray(energies, dtype=np.float64)
    if energies.shape != (len(poses),):
        raise ValueError(f"{len(poses)} poses but energies of shape {energies.shape}")
    order = np.argsort(np.where(np.isnan(energies), np.inf, energies), kind="stable")
    best = poses[order[: min(pool, len(poses))]]
    k = min(k, len(best))
    candidates = [(1.0, energy)] + [
        (float(s), energy.with_shape(energy.shape.scaled(s))) for s in scales if s != 1.0
    ]
    scores = [float(np.mean(np.sort(e(best))[:k])) for _, e in candidates]
    scale, fitted = candidates[int(np.argmin(scores))]
    return fitted, scale
