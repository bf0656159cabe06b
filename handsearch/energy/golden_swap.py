"""The golden energy of one pose with a few joints swapped, without rendering the rest again.

The finger-wise recombination (:mod:`handsearch.search.recombine`) scores, for each
finger in turn, the current pose with that finger taken from each of N chains: N
poses that differ from one another only in the spheres that hang on the finger's
joints (a sixth of the sphere model or less). A z-buffer is a per-pixel minimum, so
the render of a whole pose is the minimum of the render of the unchanged spheres,
made once, and that of the changed ones: each candidate renders only its changed
spheres over their own bounding box, and its energy is the energy of the unchanged
render plus the change over that box. The result is the full energy's to rounding
(the sums run in another order; tested to 1e-8 mm).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from handsearch.render.rasterize import (
    LANES,
    blocks_end,
    kernel_array,
    sphere_boxes,
    union_box,
    zbuffer_spheres,
)

__all__ = ["changed_spheres", "pixel_cost", "swap_energies", "swapped_poses"]


@numba.njit(cache=True, inline="always")
def pixel_cost(r, o, tau, background):
    """One pixel's golden cost: rendered depth ``r`` (inf: no hand) against observed ``o``
    (written as selects, which the compiler vectorises)."""
    d = abs(r - o)  # inf where nothing is rendered: then tau
    hit = d if d < tau else tau
    return hit if o > 0.0 else (background if (o == 0.0) & (r != np.inf) else 0.0)


@numba.njit(cache=True)
def _blend(jp, idx, wts, spheres, c):
    """Centres of the listed spheres of pose ``jp`` into ``c`` (the golden kernel's arithmetic)."""
    for i in range(spheres.shape[0]):
        s = spheres[i]
        for k in range(3):
            c[i, k] = (wts[s, 0] * jp[idx[s, 0], k] + wts[s, 1] * jp[idx[s, 1], k]
                       + wts[s, 2] * jp[idx[s, 2], k])  # fmt: skip


@numba.njit(cache=True)
def _render_base(jp, idx, wts, radii, labels, spheres, a, b, fx, fy, cx, cy, observed, tau,
                 background, zb):  # fmt: skip
    """Render the listed spheres of ``jp`` into ``zb`` (inf elsewhere); return their summed cost.

    ``observed``, ``zb`` and ``a`` extend ``LANES`` columns past the image, as the golden
    kernel's do."""
    height = observed.shape[0]
    width = observed.shape[1] - LANES
    c = np.empty((spheres.shape[0], 3))
    box = np.empty((spheres.shape[0], 4))
    _blend(jp, idx, wts, spheres, c)
    sphere_boxes(c, radii, fx, fy, cx, cy, width, height, box)
    zb[:, :] = np.inf
    zbuffer_spheres(c, radii, labels, a, b, box, zb, None)
    total = 0.0
    for v in range(height):
        for u in range(width):
            total += pixel_cost(zb[v, u], observed[v, u], tau, background)
    return total


@numba.njit(cache=True)
def _score_row(zrow, brow, orow, u0, u1, tau, background, acc):
    """Add each pixel's change of cost from the unchanged render ``brow`` to ``zrow`` to ``acc``."""
    for u in range(u0, u1):
        o = orow[u]
        acc[u] += pixel_cost(zrow[u], o, tau, background) - pixel_cost(brow[u], o, tau, background)


@numba.njit(parallel=True, cache=True)
def _swap_kernel(joints, idx, wts, radii, labels, spheres, a, b, fx, fy, cx, cy, observed,
                 base, base_total, tau, background, cbuf, zbuf, boxes, accbuf, out):  # fmt: skip
    """Each candidate's changed spheres over the unchanged render ``base``: its energy.

    The box's rows are copied and scored in whole blocks of ``LANES`` pixels, per
    column into ``accbuf``, as in the golden kernel."""
    n_hyp = joints.shape[0]
    height = observed.shape[0]
    width = observed.shape[1] - LANES
    n_workers = zbuf.shape[0]
    for w in numba.prange(n_workers):
        start = (n_hyp * w) // n_workers
        stop = (n_hyp * (w + 1)) // n_workers
        zb, box, c, acc = zbuf[w], boxes[w], cbuf[w], accbuf[w]
        for p in range(start, stop):
            _blend(joints[p], idx, wts, spheres, c)
            sphere_boxes(c, radii, fx, fy, cx, cy, width, height, box)
            u_lo, u_hi, v_lo, v_hi = union_box(box, width, height)
            total = base_total
            if u_lo <= u_hi:
                u0 = numba.uint64(u_lo)
                u1 = blocks_end(u_lo, u_hi)
                for v in range(v_lo, v_hi + 1):
                    zrow, brow = zb[numba.uint64(v)], base[numba.uint64(v)]
                    for u in range(u0, u1):
                        zrow[u] = brow[u]
                zbuffer_spheres(c, radii, labels, a, b, box, zb, None)
                for u in range(u0, u1):
                    acc[u] = 0.0
                for v in range(v_lo, v_hi + 1):
                    _score_row(zb[numba.uint64(v)], base[numba.uint64(v)],
                               observed[numba.uint64(v)], u0, u1, tau, background, acc)  # fmt: skip
                for u in range(u0, u1):
                    total += acc[u]
            out[p] = total / (height * width)


def swapped_poses(pose: np.ndarray, joints: Sequence[int], values: np.ndarray) -> np.ndarray:
    """The P poses ``(P, 21, 3)``: ``pose`` with ``pose[joints]`` set to ``values[p]``."""
    values = np.asarray(values, dtype=np.float64)
    poses = np.repeat(np.asarray(pose, dtype=np.float64)[None], len(values), axis=0)
    poses[:, list(joints)] = values
    return poses


def changed_spheres(layout: tuple[np.ndarray, np.ndarray], joints: Sequence[int]) -> np.ndarray:
    """Which spheres' centres depend on any of ``joints``: a boolean mask over the spheres."""
    idx, wts = layout
    hangs = np.isin(idx, np.asarray(list(joints))) & (wts != 0)
    return hangs.any(axis=1)


def _sphere_sets(golden, joints: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The moved and the kept spheres' indices for ``joints``, worked out once per energy
    (the recombination asks for the same five fingers over and over)."""
    sets = golden._swap_sets  # shared by with_shape's copies: the same sphere layout
    key = tuple(joints)
    if key not in sets:
        mask = changed_spheres(golden._layout, joints)
        sets[key] = (kernel_array(np.flatnonzero(mask), np.int64),
                     kernel_array(np.flatnonzero(~mask), np.int64))  # fmt: skip
    return sets[key]


def swap_energies(
    golden, pose: np.ndarray, joints: Sequence[int], values: np.ndarray
) -> np.ndarray:
    """Golden energies ``(P,)`` of ``pose`` ``(21, 3)``, ``pose[joints]`` set to ``values[p]``.

    ``golden`` is a :class:`~handsearch.energy.GoldenEnergy` with ``arm="count"``;
    ``values`` ``(P, len(joints), 3)`` mm. Equal to ``golden`` of the P swapped poses.
    """
    pose = np.asarray(pose, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    joints = list(joints)
    if values.ndim != 3 or values.shape[1:] != (len(joints), 3):
        raise ValueError(f"values must have shape (P, {len(joints)}, 3), got {values.shape}")
    candidates = golden._poses(swapped_poses(pose, joints, values))
    out = np.empty(len(candidates), dtype=np.float64)
    if len(candidates) == 0:
        return out
    idx, wts = golden._layout
    moved, kept = _sphere_sets(golden, joints)
    cam = golden.observation.camera
    a, b = golden._rays
    observed = golden._observed
    h, w = observed.shape
    tau, background = golden.tau_mm, golden.background_mm
    base = np.empty((h, w), dtype=np.float64)
    base_total = _render_base(
        golden._poses(pose)[0], idx, wts, kernel_array(golden._radii[kept], np.float64),
        kernel_array(golden._labels[kept], np.int8), kept, a, b, cam.fx, cam.fy, cam.cx,
        cam.cy, observed, tau, background, base,
    )  # fmt: skip
    workers = max(1, min(len(candidates), numba.get_num_threads()))
    cbuf = np.empty((workers, len(moved), 3), dtype=np.float64)
    zbuf = np.empty((workers, h, w), dtype=np.float64)
    boxes = np.empty((workers, len(moved), 4), dtype=np.float64)
    _swap_kernel(
        candidates, idx, wts, kernel_array(golden._radii[moved], np.float64),
        kernel_array(golden._labels[moved], np.int8), moved, a, b, cam.fx, cam.fy, cam.cx,
        cam.cy, observed, base, base_total, tau, background, cbuf, zbuf, boxes,
        np.empty((workers, w), dtype=np.float64), out,
    )  # fmt: skip
    return out
