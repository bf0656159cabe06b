"""The golden energy E_Au (Sharp et al. 2015, Chapter 5): render the full pose, compare.

For each full-pose hypothesis the sphere model is rendered and compared with the
observed depth, pixel by pixel: where both are hand, the absolute depth difference
truncated at ``tau_mm``; observed hand the hypothesis leaves unexplained costs
``tau_mm``, hypothesis hand on observed background ``background_mm`` (``tau_mm``
unless given); where neither is hand, 0. Sensor holes inside the observed silhouette
carry no information and cost nothing either way. The energy is the mean over the
image's pixels (mm).

Rendering and comparison are fused in one Numba kernel: each worker renders one
hypothesis into a scratch z-buffer, scores it and moves on, so P hypotheses never
materialise P images. :meth:`GoldenEnergy.reference` computes the same number from
the renderer's images, for tests.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numba
import numpy as np

from handsearch.camera import Crop
from handsearch.data.frame import Frame
from handsearch.energy.golden_swap import pixel_cost, swap_energies, swapped_poses
from handsearch.energy.observation import Observation
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.hand.spheres import build_spheres, sparse_layout, sphere_layout
from handsearch.render.rasterize import (
    LANES,
    blocks_end,
    kernel_array,
    pixel_rays,
    render_spheres,
    sphere_boxes,
    union_box,
    zbuffer_spheres,
)

__all__ = ["ARM_MODES", "GoldenEnergy"]

_HOLE = -1.0  # observed value of a pixel that is not compared


@numba.njit(cache=True)
def _blend_and_box(jp, idx, wts, radii, fx, fy, cx, cy, width, height, c, box):
    """Blend one pose's sphere centres into ``c``, each sphere's pixel box into ``box``;
    return the union box ``(u_lo, u_hi, v_lo, v_hi)`` (empty: ``u_lo > u_hi``)."""
    n_sph = idx.shape[0]
    for s in range(n_sph):
        for k in range(3):
            c[s, k] = (wts[s, 0] * jp[idx[s, 0], k] + wts[s, 1] * jp[idx[s, 1], k]
                       + wts[s, 2] * jp[idx[s, 2], k])  # fmt: skip
    sphere_boxes(c, radii, fx, fy, cx, cy, width, height, box)
    return union_box(box, width, height)


@numba.njit(cache=True)
def _score_row(zrow, orow, u0, u1, tau, background, acc):
    """Add each pixel's golden cost, less ``tau`` where observed is hand (the kernel's
    ``base`` has it), to ``acc``."""
    for u in range(u0, u1):
        o = orow[u]
        acc[u] += pixel_cost(zrow[u], o, tau, background) - (tau if o > 0.0 else 0.0)


@numba.njit(parallel=True, cache=True, fastmath=False)
def _golden_kernel(joints, idx, wts, radii, labels, a, b, fx, fy, cx, cy, observed, base, tau,
                   background, cbuf, zbuf, boxes, accbuf, out):  # fmt: skip
    """Build, render and score each hypothesis in a worker's scratch buffers.

    Sphere centres are blended from the pose's joints on the fly (``idx``, ``wts``),
    so no ``(P, S, 3)`` array is made. Only the bounding box of the rendered hand is
    visited: ``base`` is the cost of rendering nothing (``tau`` per observed hand
    pixel), and each rendered pixel corrects it — to the truncated difference on
    observed hand, to ``background`` on observed background, to 0 on a hole.
    ``observed`` and the buffers extend ``LANES`` columns past the image (holes there),
    so the box's rows are cleared and scored in whole vectors: per column into
    ``accbuf``, summed at the end, which keeps the loops free of a serial sum.
    """
    n_hyp = joints.shape[0]
    height = observed.shape[0]
    width = observed.shape[1] - LANES
    n_workers = zbuf.shape[0]
    inf = np.inf
    for w in numba.prange(n_workers):
        start = (n_hyp * w) // n_workers
        stop = (n_hyp * (w + 1)) // n_workers
        zb = zbuf[w]
        box = boxes[w]
        c = cbuf[w]
        acc = accbuf[w]
        for p in range(start, stop):
            jp = joints[p]
            u_lo, u_hi, v_lo, v_hi = _blend_and_box(jp, idx, wts, radii, fx, fy, cx, cy, width,
                                                    height, c, box)  # fmt: skip
            total = base
            if u_lo <= u_hi:
                u0 = numba.uint64(u_lo)
                u1 = blocks_end(u_lo, u_hi)
                for v in range(v_lo, v_hi + 1):
                    zrow = zb[numba.uint64(v)]
                    for u in range(u0, u1):
                        zrow[u] = inf
                zbuffer_spheres(c, radii, labels, a, b, box, zb, None)
                for u in range(u0, u1):
                    acc[u] = 0.0
                for v in range(v_lo, v_hi + 1):
                    _score_row(zb[numba.uint64(v)], observed[numba.uint64(v)], u0, u1, tau,
                               background, acc)  # fmt: skip
                for u in range(u0, u1):
                    total += acc[u]
            out[p] = total / (height * width)


@numba.njit(cache=True)
def _arm_line(jp, offset, fx, fy, cx, cy):
    """The image line beyond which a hypothesis' forearm lies: a point and a direction.

    The point is the wrist moved ``offset`` mm away from the fingers, the direction the
    projected wrist-to-MCP-centroid axis; a pixel ``x`` is on the arm's side when
    ``(x - point) . direction < 0``.
    """
    mx, my, mz = 0.0, 0.0, 0.0
    for j in range(1, 6):
        mx += jp[j, 0] / 5.0
        my += jp[j, 1] / 5.0
        mz += jp[j, 2] / 5.0
    ax, ay, az = mx - jp[0, 0], my - jp[0, 1], mz - jp[0, 2]
    norm = max(np.sqrt(ax * ax + ay * ay + az * az), 1e-9)
    px = jp[0, 0] - offset * ax / norm
    py = jp[0, 1] - offset * ay / norm
    pz = max(jp[0, 2] - offset * az / norm, 1e-6)
    qu, qv = fx * px / pz + cx, fy * py / pz + cy
    wz, mz = max(jp[0, 2], 1e-6), max(mz, 1e-6)
    du = fx * mx / mz - fx * jp[0, 0] / wz
    dv = fy * my / mz - fy * jp[0, 1] / wz
    return qu, qv, du, dv


@numba.njit(parallel=True, cache=True, fastmath=False)
def _golden_arm_kernel(joints, idx, wts, radii, labels, a, b, fx, fy, cx, cy, observed, ou, ov,
                       tau, background, offset, cbuf, zbuf, boxes, out):  # fmt: skip
    """:func:`_golden_kernel` where observed depth on the arm's side of the wrist line
    costs nothing unless the hypothesis renders there (``arm="ignore"``).

    A kernel of its own, not a flag of the other: one kernel with the side test in its
    inner loop measured 142,000 against 203,000 hypotheses/s for the default energy.

    ``ou``, ``ov`` are the observed hand pixels: each hypothesis' base cost is ``tau``
    per such pixel on the fingers' side of its own wrist line.
    """
    n_hyp = joints.shape[0]
    height = observed.shape[0]
    width = observed.shape[1] - LANES
    n_workers = zbuf.shape[0]
    inf = np.inf
    for w in numba.prange(n_workers):
        start = (n_hyp * w) // n_workers
        stop = (n_hyp * (w + 1)) // n_workers
        zb = zbuf[w]
        box = boxes[w]
        c = cbuf[w]
        for p in range(start, stop):
            jp = joints[p]
            qu, qv, du, dv = _arm_line(jp, offset, fx, fy, cx, cy)
            total = 0.0
            for k in range(ou.shape[0]):
                if (ou[k] - qu) * du + (ov[k] - qv) * dv >= 0.0:
                    total += tau
            u_lo, u_hi, v_lo, v_hi = _blend_and_box(jp, idx, wts, radii, fx, fy, cx, cy, width,
                                                    height, c, box)  # fmt: skip
            if u_lo <= u_hi:
                for v in range(v_lo, v_hi + 1):
                    for u in range(u_lo, u_hi + 1):
                        zb[v, u] = inf
                zbuffer_spheres(c, radii, labels, a, b, box, zb, None)
                for v in range(v_lo, v_hi + 1):
                    for u in range(u_lo, u_hi + 1):
                        r = zb[v, u]
                        if r != inf:
                            o = observed[v, u]
                            if o > 0.0:
                                total += min(abs(r - o), tau)
                                if (u - qu) * du + (v - qv) * dv >= 0.0:
                                    total -= tau
                            elif o == 0.0:
                                total += background
            out[p] = total / (height * width)


#: How the golden energy treats observed depth beyond the hypothesis' wrist (``arm=``).
ARM_MODES = ("count", "ignore")


class GoldenEnergy:
    """Golden energy of full poses against one frame: ``energy(poses (P, 21, 3)) -> (P,)``.

    ``space`` is ``"crop"`` (default: render directly in the 64×64 cube crop) or
    ``"sensor"`` (the full image, slower); ``shape`` is the hand shape of the sphere
    model (the default hand unless given; only its thickness matters, the spheres'
    centres come from the pose); ``tau_mm`` the truncation and the cost of observed
    hand left unexplained; ``background_mm`` the cost of hypothesis hand on observed
    background (``tau_mm`` unless given). The defaults, τ = 50 mm for both, are the
    energy as wave 1 built it, which the environments' rewards use; HSO selects with
    its own calibration (:data:`handsearch.search.hso.SELECTION_GOLDEN`).
    ``arm="ignore"`` drops the cost of observed depth that the hypothesis does not
    explain on the arm's side of its wrist (beyond a line through the wrist,
    ``arm_offset_mm`` towards the elbow, across the wrist-to-MCP axis): the sphere
    model has no forearm, and with ``"count"`` (the thesis' energy, the
    default) every hypothesis pays for the forearm alike, except those that stretch
    a finger over it. ``near`` (:data:`~handsearch.energy.observation.NEAR_MODES`) is
    what depth measured nearer than the crop cube is: ``"occluder"`` (the default)
    charges nothing there either way, as for a sensor hole — a hand rendered behind the
    forearm of an egocentric view is hidden, not contradicted; ``"background"`` charges
    a hand rendered there as on empty space.
    """

    def __init__(
        self,
        frame: Frame,
        *,
        space: str = "crop",
        crop: Crop | None = None,
        shape: HandShape | None = None,
        tau_mm: float = 50.0,
        forearm: bool = False,
        arm: str = "count",
        arm_offset_mm: float = 15.0,
        near: str = "occluder",
        background_mm: float | None = None,
    ) -> None:
        if not (np.isfinite(tau_mm) and tau_mm > 0):
            raise ValueError(f"tau_mm must be positive, got {tau_mm}")
        background_mm = tau_mm if background_mm is None else background_mm
        if not (isinstance(background_mm, (int, float)) and np.isfinite(background_mm)
                and background_mm >= 0):  # fmt: skip
            raise ValueError(f"background_mm must be a number >= 0, got {background_mm!r}")
        self.background_mm = float(background_mm)
        if arm not in ARM_MODES:
            raise ValueError(f"unknown golden arm mode {arm!r}; known: {', '.join(ARM_MODES)}")
        if not (isinstance(arm_offset_mm, (int, float)) and 0 <= arm_offset_mm <= 100):
            raise ValueError(f"arm_offset_mm must be in [0, 100] mm, got {arm_offset_mm!r}")
        self.arm, self.arm_offset_mm = arm, float(arm_offset_mm)
        self.observation = Observation.from_frame(frame, space=space, crop=crop, near=near)
        self.shape = shape or HandShape.default()
        self.tau_mm = float(tau_mm)
        self.forearm = forearm
        obs = self.observation
        observed = np.where(obs.holes | obs.occluder, _HOLE, obs.depth).astype(np.float64)
        # LANES columns of holes past the image: the kernels clear and score whole vectors
        self._observed = kernel_array(np.pad(observed, ((0, 0), (0, LANES)),
                                             constant_values=_HOLE), np.float64)  # fmt: skip
        self._base = self.tau_mm * float(np.count_nonzero(observed > 0))
        if arm == "ignore":  # the observed hand pixels, for each hypothesis' own base cost
            ov, ou = np.nonzero(observed > 0)
            self._obs_u = kernel_array(ou.astype(np.float64), np.float64)
            self._obs_v = kernel_array(ov.astype(np.float64), np.float64)
        self._rays = pixel_rays(obs.camera, pad=LANES)
        self._layout = sparse_layout(forearm=forearm)
        self._swap_sets: dict = {}  # golden_swap's moved/kept spheres per set of joints
        _, radius_weights, labels = sphere_layout(forearm=forearm)
        self._labels = kernel_array(labels, np.int8)  # unused by the depth-only z-buffer
        self._radius_weights = radius_weights
        self._radii = kernel_array(radius_weights @ (self.shape.thickness / 2), np.float64)

    def with_shape(self, shape: HandShape) -> GoldenEnergy:
        """The same energy for a sphere model of another hand shape (the observation shared)."""
        other = copy.copy(self)
        other.shape = shape
        other._radii = kernel_array(self._radius_weights @ (shape.thickness / 2), np.float64)
        return other

    @property
    def crop(self) -> Crop:
        """The crop of the frame this energy uses."""
        return self.observation.crop

    def _poses(self, poses: np.ndarray) -> np.ndarray:
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim == 2:
            poses = poses[None]
        if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
            raise ValueError(f"poses must have shape (P, {NUM_JOINTS}, 3), got {poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise ValueError("golden energy: poses contain NaN or inf")
        return kernel_array(poses, np.float64)

    def __call__(self, poses: np.ndarray) -> np.ndarray:
        """Golden energy ``(P,)`` in mm (mean truncated per-pixel difference) of poses."""
        poses = self._poses(poses)
        n = poses.shape[0]
        out = np.empty(n, dtype=np.float64)
        if n == 0:
            return out
        cam = self.observation.camera
        idx, wts = self._layout
        workers = max(1, min(n, numba.get_num_threads()))
        h, w = self._observed.shape  # w: the image's width and LANES
        cbuf = np.empty((workers, idx.shape[0], 3), dtype=np.float64)
        zbuf = np.empty((workers, h, w), dtype=np.float64)
        boxes = np.empty((workers, idx.shape[0], 4), dtype=np.float64)
        if self.arm == "ignore":
            _golden_arm_kernel(
                poses, idx, wts, self._radii, self._labels, *self._rays, cam.fx, cam.fy, cam.cx,
                cam.cy, self._observed, self._obs_u, self._obs_v, self.tau_mm, self.background_mm,
                self.arm_offset_mm, cbuf, zbuf, boxes, out,
            )  # fmt: skip
            return out
        _golden_kernel(
            poses, idx, wts, self._radii, self._labels, *self._rays, cam.fx, cam.fy, cam.cx, cam.cy,
            self._observed, self._base, self.tau_mm, self.background_mm, cbuf, zbuf, boxes,
            np.empty((workers, w), dtype=np.float64), out,
        )  # fmt: skip
        return out

    def swapped(self, pose: np.ndarray, joints: Sequence[int], values: np.ndarray) -> np.ndarray:
        """Energies ``(P,)`` of ``pose`` ``(21, 3)`` with ``pose[joints]`` set to ``values[p]``.

        The same numbers as calling the energy on the P swapped poses, for a fraction
        of the time when few spheres hang on ``joints`` (a finger's: the recombination's
        candidates): the unchanged spheres are rendered once
        (:mod:`handsearch.energy.golden_swap`). With ``arm="ignore"`` every swapped
        pose is scored whole, as the wrist line moves with the MCPs.
        """
        if self.arm == "count":
            return swap_energies(self, pose, joints, values)
        return self(swapped_poses(pose, joints, values))

    def finger_side(self, poses: np.ndarray) -> np.ndarray:
        """Masks ``(P, H, W)``: the pixels on the fingers' side of each pose's wrist line."""
        poses = self._poses(poses)
        cam = self.observation.camera
        h, w = self.observation.depth.shape
        v, u = np.mgrid[:h, :w].astype(np.float64)
        masks = np.empty((poses.shape[0], h, w), dtype=bool)
        for p, pose in enumerate(poses):
            qu, qv, du, dv = _arm_line(pose, self.arm_offset_mm, cam.fx, cam.fy, cam.cx, cam.cy)
            masks[p] = (u - qu) * du + (v - qv) * dv >= 0.0
        return masks

    def reference(self, poses: np.ndarray, *, method: str = "reference") -> np.ndarray:
        """The same energy from rendered images (unfused; for tests and benchmarks)."""
        spheres = build_spheres(self._poses(poses), self.shape, forearm=self.forearm)
        depth, _ = render_spheres(
            spheres.centers, spheres.radii, spheres.labels, self.observation.camera, method=method
        )
        rendered = depth.astype(np.float64)
        obs = self._observed[None, :, :-LANES]
        hand_r, hand_o = rendered > 0, obs > 0
        cost = np.where(hand_r & hand_o, np.minimum(np.abs(rendered - obs), self.tau_mm), 0.0)
        cost = np.where(hand_o & ~hand_r, self.tau_mm, cost)
        cost = np.where(hand_r & ~hand_o, self.background_mm, cost)
        cost = np.where(obs == _HOLE, 0.0, cost)
        if self.arm == "ignore":  # unexplained depth beyond the wrist line costs nothing
            cost = np.where(hand_o & ~hand_r & ~self.finger_side(poses), 0.0, cost)
        return cost.mean(axis=(1, 2))
