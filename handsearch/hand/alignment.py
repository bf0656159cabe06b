"""Kabsch alignment: the rigid motion that best maps a template onto observed points."""

from __future__ import annotations

import numpy as np

__all__ = ["kabsch"]


def kabsch(template: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation with ``R @ template_k + t ≈ observed_k``.

    ``template`` is ``(K, 3)``; ``observed`` is ``(K, 3)`` or a batch ``(P, K, 3)``.
    Returns ``R`` ``(P, 3, 3)`` proper rotations (det +1) and ``t`` ``(P, 3)``
    (without the batch axis for a single observation).
    """
    template = np.asarray(template, dtype=np.float64)
    observed = np.asarray(observed, dtype=np.float64)
    single = observed.ndim == 2
    obs = observed[None] if single else observed
    if (
        template.ndim != 2
        or template.shape[1] != 3
        or obs.ndim != 3
        or obs.shape[1:] != template.shape
    ):
        raise ValueError(
            f"kabsch expects template (K, 3) and observed (P, K, 3) with the same K, "
            f"got {template.shape} and {observed.shape}"
        )
    if not np.all(np.isfinite(obs)):
        raise ValueError("kabsch: observed points contain NaN or inf")
    t_mean = template.mean(axis=0)
    o_mean = obs.mean(axis=1)
    cov = np.einsum("ki,pkj->pij", template - t_mean, obs - o_mean[:, None])
    u, _, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(np.einsum("pji,pkj->pik", vt, u)))
    sign[sign == 0] = 1.0
    fix = np.ones((obs.shape[0], 3))
    fix[:, 2] = sign
    rot = np.einsum("pji,pj,pkj->pik", vt, fix, u)
    trans = o_mean - np.einsum("pij,j->pi", rot, t_mean)
    return (rot[0], trans[0]) if single else (rot, trans)
