"""Kabsch alignment: the rigid motion that best maps a template onto observed points."""

from __future__ import annotations

import numpy as np

__all__ = ["kabsch"]


def kabsch(template: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation with ``R @ template_k + t ≈ observed_k``.

    ``template`` is ``(K, 3)``, or ``(P, K, 3)`` for one template per observation;
    ``observed`` is ``(K, 3)`` or a batch ``(P, K, 3)``. Returns ``R`` ``(P, 3, 3)``
    proper rotations (det +1) and ``t`` ``(P, 3)`` (without the batch axis for a single
    observation).
    """
    template = np.asarray(template, dtype=np.float64)
    observed = np.asarray(observed, dtype=np.float64)
    single = observed.ndim == 2
    obs = observed[None] if single else observed
    per_row = template.ndim == 3
    if (
        template.ndim not in (2, 3)
        or template.shape[-1] != 3
        or obs.ndim != 3
        or obs.shape[1:] != template.shape[-2:]
        or (per_row and template.shape[0] != obs.shape[0])
    ):
        raise ValueError(
            f"kabsch expects template (K, 3) or (P, K, 3) and observed (P, K, 3) with the same "
            f"P and K, "
            f"got {template.shape} and {observed.shape}"
        )
    if not np.all(np.isfinite(obs)):
        raise ValueError("kabsch: observed points contain NaN or inf")
    tmpl = template if per_row else template[None]
    t_mean = tmpl.mean(axis=1)
    o_mean = obs.mean(axis=1)
    cov = (tmpl - t_mean[:, None]).swapaxes(1, 2) @ (obs - o_mean[:, None])  # (P, 3, 3)
    u, _, vt = np.linalg.svd(cov)
    v, ut = vt.swapaxes(1, 2), u.swapaxes(1, 2)
    sign = np.sign(np.linalg.det(v @ ut))
    sign[sign == 0] = 1.0
    v[:, :, 2] *= sign[:, None]  # reflection fix: flip the last singular direction
    rot = v @ ut
    trans = o_mean - np.einsum("pij,pj->pi", rot, np.broadcast_to(t_mean, o_mean.shape))
    return (rot[0], trans[0]) if single else (rot, trans)
