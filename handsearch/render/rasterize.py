"""Render sets of spheres to depth and part-label images, batched over pose hypotheses.

The hand model is a union of spheres; this module turns ``P`` hypotheses of ``S``
spheres each into ``P`` depth images (float32 mm, 0 where no sphere is seen) and
``P`` part-label images (int8, -1 background), in the OpenCV camera frame of
docs/design.md (x right, y down, z forward, millimetres).

Geometry: the pixel at column ``u``, row ``v`` (integer pixel centres) casts the ray
``r = ((u - cx)/fx, (v - cy)/fy, 1)``; a point on it is ``t·r`` so its depth is
``z = t``. The depth of a pixel is the ``z`` of the first (front) intersection of its
ray with any sphere of centre ``c`` and radius ``ρ``, computed exactly (float64) from
the ray-sphere quadratic

    t = (r·c - sqrt((r·c)² - |r|²(|c|² - ρ²))) / |r|²

(the ray hits the sphere where the discriminant is >= 0). The part label of a
pixel is that of the sphere with the nearest ``z``; exact ties go to the lowest
sphere index. A sphere whose centre has ``z <= radius`` (it touches or crosses the
plane of the camera, including a camera inside it) is **skipped**: it contributes
no pixel at all, in both methods.

Two implementations, which agree (see ``tests/test_rasterize.py``):

- ``method="fast"``: a Numba kernel, parallel over hypotheses; for each sphere it
  visits only the pixels of the exact projected bounding box of the sphere
  (tangent planes through the camera axes, clamped to the image), with a float64
  z-buffer per worker; this is the hot path of the golden energy. Its working set
  per hypothesis (z-buffer, labels) stays in the L1 cache: ``|r|²`` is recomputed
  per pixel rather than read from a table, which measured ~1.7x faster. Each row of
  a box is visited in whole blocks of :data:`LANES` pixels, so that the vectorised
  loop covers it: a sphere spans about five pixels of a 64×64 crop, less than one
  vector, and the scalar remainder the compiler otherwise runs them through was
  half of the golden energy's time. Pixels of a block past the box lie outside the
  sphere (the box is exact) and keep their value.
- ``method="reference"``: plain vectorised NumPy over all pixels × all spheres,
  chunked over hypotheses (and spheres) to bound memory. It is the readable ground
  truth.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from handsearch.camera import Camera

__all__ = [
    "LANES",
    "MAX_PART_LABEL",
    "METHODS",
    "render_spheres",
    "render_spheres_into",
]

#: Largest part label a sphere may carry (labels are 0..20, one per joint).
MAX_PART_LABEL = 20

#: The rendering methods :func:`render_spheres` knows.
METHODS = ("fast", "reference")

#: Pixels per block of a z-buffer row (one AVX-512 vector of float64). Scratch
#: z-buffers, label images and the ray table ``a`` of :func:`pixel_rays` given to
#: :func:`zbuffer_spheres` extend ``LANES`` columns past the image.
LANES = 8

# Pixels whose centre lies within this many pixels outside a sphere's exact projected
# bounding box are still visited (the per-pixel quadratic decides), so that rounding
# in the box computation can never drop a pixel the reference renders.
_BOX_MARGIN_PX = 1e-6

# Memory budget of one block of the reference renderer (bytes of float64 per temporary).
_REFERENCE_BLOCK_BYTES = 32 * 1024 * 1024


# --- input validation -------------------------------------------------------------


def _validate(
    centers: np.ndarray, radii: np.ndarray, labels: np.ndarray, camera: Camera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check shapes, dtypes and values; return float64 centres (P,S,3), radii (P,S), int8 labels."""
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a handsearch.camera.Camera, got {type(camera).__name__}")
    centers = np.asarray(centers)
    if centers.ndim != 3 or centers.shape[2] != 3:
        raise ValueError(f"centers must have shape (P, S, 3) in mm, got {centers.shape}")
    if not (np.issubdtype(centers.dtype, np.floating) or np.issubdtype(centers.dtype, np.integer)):
        raise TypeError(f"centers must be a real-valued array, got dtype {centers.dtype}")
    n_hyp, n_sph = centers.shape[:2]

    radii = np.asarray(radii)
    if radii.ndim == 1:
        if radii.shape[0] != n_sph:
            raise ValueError(
                f"radii of shape (S,) must have S = {n_sph} (the S of centers {centers.shape}),"
                f" got {radii.shape}"
            )
    elif radii.ndim == 2:
        if radii.shape != (n_hyp, n_sph):
            raise ValueError(
                f"radii must have shape (P, S) = {(n_hyp, n_sph)} or (S,) = ({n_sph},)"
                f" to match centers {centers.shape}, got {radii.shape}"
            )
    else:
        raise ValueError(
            f"radii must have shape (P, S) or (S,) in mm, got {radii.ndim}-d shape {radii.shape}"
        )
    if not (np.issubdtype(radii.dtype, np.floating) or np.issubdtype(radii.dtype, np.integer)):
        raise TypeError(f"radii must be a real-valued array, got dtype {radii.dtype}")

    labels = np.asarray(labels)
    if labels.shape != (n_sph,):
        raise ValueError(
            f"labels must have shape (S,) = ({n_sph},) to match centers {centers.shape},"
            f" got {labels.shape}"
        )
    if not np.issubdtype(labels.dtype, np.integer):
        raise TypeError(f"labels must be an integer array (part labels), got dtype {labels.dtype}")

    centers = kernel_array(centers, np.float64)
    if not np.all(np.isfinite(centers)):
        raise ValueError("centers must be finite (found NaN or inf)")
    radii = np.asarray(radii, dtype=np.float64)
    if not np.all(np.isfinite(radii)):
        raise ValueError("radii must be finite (found NaN or inf)")
    if np.any(radii < 0):
        raise ValueError(f"radii must be >= 0 mm, found minimum {radii.min():g}")
    if labels.size and (labels.min() < 0 or labels.max() > MAX_PART_LABEL):
        raise ValueError(
            f"labels must be part labels in 0..{MAX_PART_LABEL},"
            f" found values in {labels.min()}..{labels.max()}"
        )
    radii = kernel_array(np.broadcast_to(radii, (n_hyp, n_sph)), np.float64)
    return centers, radii, kernel_array(labels, np.int8)


def kernel_array(arr: np.ndarray, dtype: type) -> np.ndarray:
    """C-contiguous, aligned, writeable ``dtype`` array (a copy only where needed).

    Read-only inputs (broadcasts, memory-mapped shards) would otherwise make Numba
    compile a second specialisation of the kernel.
    """
    return np.require(arr, dtype=dtype, requirements=("C", "A", "W"))


def pixel_rays(camera: Camera, *, pad: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre rays: pixel (u, v) casts ``(a[u], b[v], 1)``, ``a (W + pad,)``, ``b (H,)``.

    Shared by both methods, which then evaluate the same floating-point expressions
    (``|r|² = (a² + b²) + 1``, ``r·c = a x + (b y + z)``) and so agree to the last bit.
    ``pad`` columns past the image continue the table (:data:`LANES` for the fast kernel).
    """
    a = (np.arange(camera.width + pad, dtype=np.float64) - camera.cx) / camera.fx
    b = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy
    return a, b


# --- fast kernel ------------------------------------------------------------------


@numba.njit(cache=True, fastmath=False, inline="always")
def sphere_boxes(c, rad, fx, fy, cx, cy, width, height, box):
    """Exact projected pixel bounding box ``(u_lo, u_hi, v_lo, v_hi)`` of each sphere into ``box``.

    The planes x = k z (resp. y = k z) tangent to the sphere have
    k = (x z ± ρ sqrt(x² + z² - ρ²)) / (z² - ρ²). A sphere with z <= ρ gets an
    empty box (skipped). Boxes are clamped to the image.
    """
    margin = _BOX_MARGIN_PX
    u_last = width - 1.0
    v_last = height - 1.0
    for s in range(c.shape[0]):
        x = c[s, 0]
        y = c[s, 1]
        z = c[s, 2]
        rho = rad[s]
        ok = z > rho
        den = z * z - rho * rho
        den = den if ok else 1.0
        inv_den = 1.0 / den
        sx = rho * math.sqrt(max(x * x + den, 0.0))
        sy = rho * math.sqrt(max(y * y + den, 0.0))
        xz = x * z
        yz = y * z
        u_lo = max(np.ceil(fx * ((xz - sx) * inv_den) + cx - margin), 0.0)
        u_hi = min(np.floor(fx * ((xz + sx) * inv_den) + cx + margin), u_last)
        box[s, 0] = u_lo if ok else 1.0
        box[s, 1] = u_hi if ok else 0.0
        box[s, 2] = max(np.ceil(fy * ((yz - sy) * inv_den) + cy - margin), 0.0)
        box[s, 3] = min(np.floor(fy * ((yz + sy) * inv_den) + cy + margin), v_last)


@numba.njit(cache=True, inline="always")
def blocks_end(u_lo, u_hi):
    """One past the last pixel when ``u_lo..u_hi`` is visited in whole blocks of ``LANES``
    (unsigned, as the pixel loops' indices)."""
    lo = numba.uint64(u_lo)
    blocks = (numba.uint64(u_hi) - lo) // numba.uint64(LANES) + numba.uint64(1)
    return lo + blocks * numba.uint64(LANES)


@numba.njit(cache=True)
def union_box(box, width, height):
    """The pixel box ``(u_lo, u_hi, v_lo, v_hi)`` holding every non-empty box of ``box``
    (empty, ``u_lo > u_hi``, when all are)."""
    u_lo, u_hi, v_lo, v_hi = width, -1, height, -1
    for s in range(box.shape[0]):
        if box[s, 0] <= box[s, 1] and box[s, 2] <= box[s, 3]:
            u_lo = min(u_lo, int(box[s, 0]))
            u_hi = max(u_hi, int(box[s, 1]))
            v_lo = min(v_lo, int(box[s, 2]))
            v_hi = max(v_hi, int(box[s, 3]))
    return u_lo, u_hi, v_lo, v_hi


@numba.njit(cache=True, fastmath=False, inline="always")
def zbuffer_spheres(c, rad, labels, a, b, box, zb, lab_img):
    """Keep the nearest front intersection per pixel in ``zb`` and its label in ``lab_img``.

    ``lab_img`` may be None (depth only, for the golden energy). The caller
    initialises ``zb`` to inf and ``lab_img`` to -1, at least inside the boxes.
    Spheres in index order with a strict "<", so ties go to the lowest index.
    Indices are unsigned so that Numba emits no negative-index wraparound and the
    pixel loop stays branch-free. A box row is visited in whole blocks of
    :data:`LANES` pixels: ``zb``, ``lab_img`` and ``a`` must reach ``LANES - 1``
    columns past the last box (they are read there; only hits are written).
    """
    for s in range(c.shape[0]):
        u_lo = box[s, 0]
        u_hi = box[s, 1]
        v_lo = box[s, 2]
        v_hi = box[s, 3]
        if u_lo > u_hi or v_lo > v_hi:
            continue
        x = c[s, 0]
        y = c[s, 1]
        z = c[s, 2]
        rho = rad[s]
        q = (x * x + y * y + z * z) - rho * rho
        lab = labels[s]
        u0 = numba.uint64(u_lo)
        u1 = blocks_end(u_lo, u_hi)
        for vi in range(int(v_lo), int(v_hi) + 1):
            v = numba.uint64(vi)
            bv = b[v]
            row = bv * y + z
            bb = bv * bv
            zb_row = zb[v]
            if lab_img is None:  # depth only: Numba prunes this branch at compile time
                for u in range(u0, u1):
                    au = a[u]
                    rc = au * x + row
                    r2 = (au * au + bb) + 1.0
                    disc = rc * rc - r2 * q
                    t = (rc - math.sqrt(max(disc, 0.0))) / r2
                    old = zb_row[u]
                    zb_row[u] = t if (disc >= 0.0) & (t < old) else old
            else:
                lab_row = lab_img[v]
                for u in range(u0, u1):
                    au = a[u]
                    rc = au * x + row
                    r2 = (au * au + bb) + 1.0
                    disc = rc * rc - r2 * q
                    t = (rc - math.sqrt(max(disc, 0.0))) / r2
                    old = zb_row[u]
                    take = (disc >= 0.0) & (t < old)
                    zb_row[u] = t if take else old
                    lab_row[u] = lab if take else lab_row[u]


@numba.njit(parallel=True, cache=True, fastmath=False)
def _render_kernel(centers, radii, labels, a, b, fx, fy, cx, cy, zbuf, labbuf, boxes, depth,
                   parts):  # fmt: skip
    """Z-buffer rasteriser over blocks of hypotheses, one ``prange`` iteration per block.

    ``zbuf`` (float64 ``(n_workers, H, W + LANES)``), ``labbuf`` (int8, the same shape)
    and ``boxes`` (float64 ``(n_workers, S, 4)``) are per-block scratch, so nothing is
    allocated inside the loop. Per hypothesis: pass 1 computes every sphere's pixel
    bounding box, pass 2 keeps the nearest front intersection per pixel, pass 3 writes
    the float32 depth (0 where nothing was hit) and the labels.
    """
    n_hyp = centers.shape[0]
    height = depth.shape[1]
    width = depth.shape[2]
    n_workers = zbuf.shape[0]
    inf = np.inf
    for w in numba.prange(n_workers):
        start = (n_hyp * w) // n_workers
        stop = (n_hyp * (w + 1)) // n_workers
        zb = zbuf[w]
        lab = labbuf[w]
        box = boxes[w]
        for p in range(start, stop):
            sphere_boxes(centers[p], radii[p], fx, fy, cx, cy, width, height, box)
            zb[:, :] = inf
            lab[:, :] = -1
            zbuffer_spheres(centers[p], radii[p], labels, a, b, box, zb, lab)
            out = depth[p]
            out_parts = parts[p]
            for v in range(height):
                for u in range(width):
                    t = zb[v, u]
                    out[v, u] = 0.0 if t == inf else t
                    out_parts[v, u] = lab[v, u]


# --- public API -------------------------------------------------------------------


def render_spheres_into(
    centers: np.ndarray,
    radii: np.ndarray,
    labels: np.ndarray,
    camera: Camera,
    depth_out: np.ndarray,
    parts_out: np.ndarray,
) -> None:
    """Render with the fast kernel into preallocated outputs (for callers that reuse buffers).

    ``depth_out`` must be a C-contiguous float32 array ``(P, H, W)`` and ``parts_out``
    a C-contiguous int8 array ``(P, H, W)``; both are overwritten entirely. Arguments
    otherwise as in :func:`render_spheres`.
    """
    centers, radii, labels = _validate(centers, radii, labels, camera)
    expected = (centers.shape[0], camera.height, camera.width)
    for name, arr, dtype in (
        ("depth_out", depth_out, np.float32),
        ("parts_out", parts_out, np.int8),
    ):
        if not isinstance(arr, np.ndarray) or arr.shape != expected or arr.dtype != dtype:
            got = (arr.shape, arr.dtype) if isinstance(arr, np.ndarray) else type(arr).__name__
            raise ValueError(
                f"{name} must be an array of dtype {np.dtype(dtype).name} and shape"
                f" (P, H, W) = {expected}, got {got}"
            )
        if not arr.flags.c_contiguous or not arr.flags.writeable:
            raise ValueError(f"{name} must be C-contiguous and writeable")
    _render_fast(centers, radii, labels, camera, depth_out, parts_out)


def _render_fast(centers, radii, labels, camera, depth, parts) -> None:
    n_hyp = centers.shape[0]
    if n_hyp == 0:
        return
    a, b = pixel_rays(camera, pad=LANES)
    n_workers = max(1, min(n_hyp, numba.get_num_threads()))
    zbuf = np.empty((n_workers, camera.height, camera.width + LANES), dtype=np.float64)
    labbuf = np.empty(zbuf.shape, dtype=np.int8)
    boxes = np.empty((n_workers, centers.shape[1], 4), dtype=np.float64)
    _render_kernel(
        centers, radii, labels, a, b, camera.fx, camera.fy, camera.cx, camera.cy,
        zbuf, labbuf, boxes, depth, parts,
    )  # fmt: skip


def _render_reference(centers, radii, labels, camera) -> tuple[np.ndarray, np.ndarray]:
    """All pixels × all spheres in NumPy; running (min, argmin) over blocks of spheres."""
    n_hyp, n_sph = centers.shape[:2]
    a, b = pixel_rays(camera)
    shape = (camera.height, camera.width)
    depth = np.zeros((n_hyp, *shape), dtype=np.float32)
    parts = np.full((n_hyp, *shape), -1, dtype=np.int8)
    if n_hyp == 0 or n_sph == 0:
        return depth, parts
    # One float64 temporary of a block is (p, s, H, W); about 6 are alive at once.
    per_sphere = camera.height * camera.width * 8
    s_block = int(max(1, min(n_sph, _REFERENCE_BLOCK_BYTES // per_sphere)))
    p_block = int(max(1, _REFERENCE_BLOCK_BYTES // (per_sphere * s_block)))
    a4 = a[None, None, None, :]
    b4 = b[None, None, :, None]
    r2 = (a4 * a4 + b4 * b4) + 1.0  # |r|² of every pixel, (1, 1, H, W)
    for p0 in range(0, n_hyp, p_block):
        c = centers[p0 : p0 + p_block]
        rho = radii[p0 : p0 + p_block]
        best = np.full((c.shape[0], *shape), np.inf)
        best_idx = np.full((c.shape[0], *shape), -1, dtype=np.int64)
        for s0 in range(0, n_sph, s_block):
            x = c[:, s0 : s0 + s_block, 0, None, None]
            y = c[:, s0 : s0 + s_block, 1, None, None]
            z = c[:, s0 : s0 + s_block, 2, None, None]
            rr = rho[:, s0 : s0 + s_block, None, None]
            rho2 = rr * rr
            q = (x * x + y * y + z * z) - rho2
            rc = a4 * x + (b4 * y + z)
            disc = rc * rc - r2 * q
            hit = (disc >= 0.0) & (z > rr)  # spheres with z <= radius are skipped
            t = (rc - np.sqrt(np.where(hit, disc, 0.0))) / r2
            t = np.where(hit, t, np.inf)
            block_min = t.min(axis=1)
            block_arg = t.argmin(axis=1) + s0  # argmin: lowest index among exact ties
            closer = block_min < best  # strict: earlier blocks win ties
            best = np.where(closer, block_min, best)
            best_idx = np.where(closer, block_arg, best_idx)
        seen = np.isfinite(best)
        depth[p0 : p0 + p_block] = np.where(seen, best, 0.0)
        parts[p0 : p0 + p_block] = np.where(seen, labels[np.maximum(best_idx, 0)], -1)
    return depth, parts


def render_spheres(
    centers: np.ndarray,
    radii: np.ndarray,
    labels: np.ndarray,
    camera: Camera,
    *,
    method: str = "fast",
) -> tuple[np.ndarray, np.ndarray]:
    """Render ``P`` hypotheses of ``S`` spheres to depth and part-label images.

    Parameters
    ----------
    centers:
        ``(P, S, 3)`` sphere centres in mm, camera frame.
    radii:
        ``(P, S)`` or ``(S,)`` sphere radii in mm (>= 0).
    labels:
        ``(S,)`` integer part label of each sphere, 0..20.
    camera:
        the :class:`handsearch.camera.Camera` to render with (for a crop, use
        ``Crop(...).crop_camera``).
    method:
        ``"fast"`` (Numba kernel) or ``"reference"`` (vectorised NumPy).

    Returns
    -------
    depth, parts:
        ``(P, H, W)`` float32 depth in mm (0 where no sphere) and ``(P, H, W)`` int8
        part labels (-1 background). Spheres whose centre has ``z <= radius`` are
        skipped.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known methods: {', '.join(METHODS)}")
    centers, radii, labels = _validate(centers, radii, labels, camera)
    if method == "reference":
        return _render_reference(centers, radii, labels, camera)
    shape = (centers.shape[0], camera.height, camera.width)
    depth = np.empty(shape, dtype=np.float32)
    parts = np.empty(shape, dtype=np.int8)
    _render_fast(centers, radii, labels, camera, depth, parts)
    return depth, parts
