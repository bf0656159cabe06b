"""The silver energy E_Ag (Chapter 4.6, eq. 4.6): cheap scoring of partial poses.

For each hypothesised joint ``y``, ``E_Ag = Σ_y [B(y) + D(y)]`` with

* ``B`` — the background term: the joint's distance (mm, at the joint's depth)
  outside the hand silhouette, from a distance transform computed once per frame;
* ``D`` — the depth term: how far (mm) the joint lies in front of the observed
  surface, plus how far it lies deeper behind the surface than the joint's
  thickness (capped at ``behind_cap_mm``, so a joint hidden behind a finger is
  not punished without bound — occlusion is possible).

``occlusion`` picks how the "behind" part treats a joint that may be hidden:
``"cap"`` (the default, as measured in Table 5.1) charges it up to ``behind_cap_mm``
everywhere; ``"aware"`` charges nothing for a joint behind the observed surface
where its pixel lies inside the hand silhouette (the hand is seen in front of it, so
it may be hidden there) and keeps the capped charge outside the silhouette. A joint
in front of the observed surface is charged the same in every mode.

The observed surface depth at a pixel is that of the nearest measured pixel, so a
sensor hole inside the hand neither rewards nor punishes a joint that projects into
it: it is scored like its neighbourhood. Depth measured nearer than the crop cube
(``near="occluder"``, the default: an egocentric view's forearm in front of the hand)
counts as inside the silhouette, its surface at the cube's front, so a joint behind it
is scored as a joint hidden behind the hand's own surface; ``near="background"``
scores such pixels as empty space. Joints projecting outside the image are
scored by their distance to it plus the background distance at the border.
Everything is precomputed per frame; a call is one pass of a small Numba kernel over
the ``P × K`` joints (:meth:`SilverEnergy.reference_terms` is the NumPy twin it is
tested against).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numba
import numpy as np
from scipy import ndimage

from handsearch.camera import Crop
from handsearch.data.frame import Frame
from handsearch.energy.observation import Observation, check_near
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import NUM_JOINTS

__all__ = ["OCCLUSION_MODES", "SILVER_OPTIONS", "SilverEnergy", "check_silver_options"]

#: How the depth term treats a joint behind the observed surface (see the module doc).
OCCLUSION_MODES = ("cap", "aware")
#: The keyword options of :class:`SilverEnergy` a pipeline may pass through.
SILVER_OPTIONS = ("behind_cap_mm", "occlusion", "near")


def check_silver_options(options: dict | None) -> dict:
    """A copy of silver-energy ``options``, refused (naming it) on an unknown key or value."""
    options = dict(options or {})
    unknown = sorted(set(options) - set(SILVER_OPTIONS))
    if unknown:
        raise ValueError(
            f"unknown silver option(s) {', '.join(map(repr, unknown))}; "
            f"known: {', '.join(SILVER_OPTIONS)}"
        )
    _check_occlusion(options.get("occlusion", "cap"))
    _check_cap(options.get("behind_cap_mm", 40.0))
    check_near(options.get("near", "occluder"))
    return options


def _check_occlusion(occlusion: object) -> str:
    if occlusion not in OCCLUSION_MODES:
        raise ValueError(
            f"unknown silver occlusion {occlusion!r}; known: {', '.join(OCCLUSION_MODES)}"
        )
    return str(occlusion)


def _check_cap(cap: object) -> float:
    try:
        value = float(cap)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"behind_cap_mm must be a number >= 0, got {cap!r}") from None
    if not value >= 0:  # NaN fails too; inf (no cap) is allowed
        raise ValueError(f"behind_cap_mm must be >= 0, got {cap!r}")
    return value


@numba.njit(cache=True, inline="always")
def _joint_terms(uu, vv, d, thick, bg_px, surface, fx, cap, aware):  # pragma: no cover
    """Background and depth term of one joint at pixel (uu, vv) and depth d (mm).

    ``aware``: no "behind" charge at a pixel inside the image and the silhouette.
    """
    height, width = bg_px.shape
    iu = min(max(np.rint(uu), 0.0), width - 1.0)
    iv = min(max(np.rint(vv), 0.0), height - 1.0)
    outside = uu < -0.5 or uu > width - 0.5 or vv < -0.5 or vv > height - 0.5
    off = np.hypot(uu - iu, vv - iv) if outside else 0.0
    x, y = int(iu), int(iv)
    background = (bg_px[y, x] + off) * max(d, 1.0) / fx
    s = surface[y, x]
    front = max(s - d, 0.0)
    behind = min(max(d - s - thick, 0.0), cap)
    if aware and not outside and bg_px[y, x] == 0.0:
        behind = 0.0
    return background, front + behind


@numba.njit(cache=True)
def _terms_kernel(u, v, depth, thickness, bg_px, surface, fx, cap, aware):  # pragma: no cover
    """Background and depth terms ``(P, K)`` of joints at pixels (u, v) and depth (serial)."""
    p, k = u.shape
    background = np.empty((p, k))
    depth_term = np.empty((p, k))
    for i in range(p):
        for j in range(k):
            background[i, j], depth_term[i, j] = _joint_terms(
                u[i, j], v[i, j], depth[i, j], thickness[j], bg_px, surface, fx, cap, aware
            )
    return background, depth_term


@numba.njit(cache=True, parallel=True)
def _terms_kernel_parallel(
    u, v, depth, thickness, bg_px, surface, fx, cap, aware
):  # pragma: no cover
    """:func:`_terms_kernel` with the hypotheses shared out over Numba's threads."""
    p, k = u.shape
    background = np.empty((p, k))
    depth_term = np.empty((p, k))
    for i in numba.prange(p):
        for j in range(k):
            background[i, j], depth_term[i, j] = _joint_terms(
                u[i, j], v[i, j], depth[i, j], thickness[j], bg_px, surface, fx, cap, aware
            )
    return background, depth_term


#: Joints per call from which the silver terms run on Numba's threads (HSO's calls:
#: 100 chains x 30 particles x 4-5 joints); below it thread start-up costs more than it saves.
PARALLEL_JOINTS = 4096


@numba.njit(cache=True, inline="always")
def _crop_energy(
    uvd, i, half, center_z, thickness, bg_px, surface, fx, cap, aware
):  # pragma: no cover
    """Silver energy of hypothesis ``i`` of crop-uvd joints ``uvd (P, K, 3)`` on one frame."""
    size = bg_px.shape[1]
    total = 0.0
    for j in range(uvd.shape[1]):
        uu = (uvd[i, j, 0] + 1.0) * (0.5 * size) - 0.5
        vv = (uvd[i, j, 1] + 1.0) * (0.5 * size) - 0.5
        d = uvd[i, j, 2] * half + center_z
        bg, dt = _joint_terms(uu, vv, d, thickness[j], bg_px, surface, fx, cap, aware)
        total += bg + dt
    return total


@numba.njit(cache=True)
def _crop_energy_kernel(
    uvd, half, center_z, thickness, bg_px, surface, fx, cap, aware
):  # pragma: no cover
    """Silver energies ``(P,)`` of crop-uvd joints ``(P, K, 3)`` on one frame (serial)."""
    out = np.empty(uvd.shape[0])
    for i in range(uvd.shape[0]):
        out[i] = _crop_energy(uvd, i, half, center_z, thickness, bg_px, surface, fx, cap, aware)
    return out


@numba.njit(cache=True, parallel=True)
def _crop_energy_kernel_parallel(
    uvd, half, center_z, thickness, bg_px, surface, fx, cap, aware
):  # pragma: no cover
    """:func:`_crop_energy_kernel` with the hypotheses shared out over Numba's threads."""
    out = np.empty(uvd.shape[0])
    for i in numba.prange(uvd.shape[0]):
        out[i] = _crop_energy(uvd, i, half, center_z, thickness, bg_px, surface, fx, cap, aware)
    return out


@numba.njit(cache=True)
def _frames_energy_kernel(
    uvd, half, center_z, thickness, bg_px, surface, fx, cap, aware
):  # pragma: no cover
    """Silver energies ``(B, P)`` of crop-uvd joints ``(B, P, K, 3)``, row b on frame b."""
    b_n, p = uvd.shape[0], uvd.shape[1]
    out = np.zeros((b_n, p))
    for b in range(b_n):
        for i in range(p):
            out[b, i] = _crop_energy(uvd[b], i, half[b], center_z[b], thickness[b], bg_px[b],
                                     surface[b], fx[b], cap[b], aware[b])  # fmt: skip
    return out


class SilverEnergy:
    """Silver energy of partial poses against one frame: ``energy(joints, joint_ids) -> (P,)``.

    ``joints`` is ``(P, K, 3)`` in mm (camera frame) and ``joint_ids`` the K joint ids
    (they pick each joint's thickness). ``space`` is ``"crop"`` (the default: the
    64×64 cube crop) or ``"sensor"`` (the full image); ``shape`` gives the joint
    thickness (default hand unless given); ``behind_cap_mm`` and ``occlusion``
    (``"cap"`` or ``"aware"``) shape the depth term's charge for joints behind the
    observed surface, ``near`` depth nearer than the crop cube (module doc).
    """

    def __init__(
        self,
        frame: Frame,
        *,
        space: str = "crop",
        crop: Crop | None = None,
        shape: HandShape | None = None,
        behind_cap_mm: float = 40.0,
        occlusion: str = "cap",
        near: str = "occluder",
    ) -> None:
        self.behind_cap_mm = _check_cap(behind_cap_mm)
        self.occlusion = _check_occlusion(occlusion)
        self.observation = Observation.from_frame(frame, space=space, crop=crop, near=near)
        self.shape = shape or HandShape.default()
        obs = self.observation
        # Background distance in pixels to the nearest silhouette pixel (0 inside); an
        # occluder in front of the cube may hide the hand, so it counts as inside.
        self._bg_px = ndimage.distance_transform_edt(~(obs.silhouette | obs.occluder))
        self._bg_px = self._bg_px.astype(np.float64)
        # Depth of the nearest measured pixel, for every pixel (an occluder: the cube's front).
        surface = np.where(obs.occluder, obs.crop.center[2] - obs.crop.cube_mm / 2, obs.depth)
        measured = obs.foreground | obs.occluder
        _, (iy, ix) = ndimage.distance_transform_edt(~measured, return_indices=True)
        self._surface = surface[iy, ix].astype(np.float64)
        cam = obs.camera
        self._cam = (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)

    @property
    def crop(self) -> Crop:
        """The crop of the frame this energy uses (also in sensor space, for crop coordinates)."""
        return self.observation.crop

    @staticmethod
    def _check(
        points: np.ndarray, joint_ids: Sequence[int], what: str
    ) -> tuple[np.ndarray, np.ndarray]:
        points = np.asarray(points, dtype=np.float64)
        ids = np.asarray(joint_ids, dtype=np.int64).reshape(-1)
        if points.ndim == 2:
            points = points[None]
        if points.ndim != 3 or points.shape[2] != 3 or points.shape[1] != ids.size:
            raise ValueError(
                f"{what} must have shape (P, K, 3) with K = {ids.size} joint ids, "
                f"got {points.shape}"
            )
        if ids.size and (ids.min() < 0 or ids.max() >= NUM_JOINTS):
            raise ValueError(f"joint ids must be in 0..{NUM_JOINTS - 1}, got {ids.tolist()}")
        if not np.all(np.isfinite(points)):
            raise ValueError(f"silver energy: {what} contain NaN or inf")
        return points, ids

    def terms(self, joints: np.ndarray, joint_ids: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Per-joint background and depth terms ``(P, K)`` each, in mm."""
        joints, ids = self._check(joints, joint_ids, "joints")
        fx, fy, cx, cy, _, _ = self._cam
        z = np.maximum(joints[..., 2], 1.0)  # a joint at or behind the camera plane: clamp
        u = fx * joints[..., 0] / z + cx
        v = fy * joints[..., 1] / z + cy
        return self._terms_at(u, v, joints[..., 2], ids)

    def crop_terms(
        self, uvd_n: np.ndarray, joint_ids: Sequence[int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """The terms of joints given in normalised crop uvd ``(P, K, 3)`` of :attr:`crop`.

        In crop space the crop image *is* the observation, so pixels and depth follow
        from the normalised coordinates directly (no round trip through mm xyz).
        """
        if self.observation.space != "crop":
            return self.terms(self.crop.crop_to_xyz(uvd_n), joint_ids)
        uvd_n, ids = self._check(uvd_n, joint_ids, "crop coordinates")
        size, crop = self.crop.size, self.crop
        u = (uvd_n[..., 0] + 1.0) * (0.5 * size) - 0.5
        v = (uvd_n[..., 1] + 1.0) * (0.5 * size) - 0.5
        depth = uvd_n[..., 2] * (crop.cube_mm / 2) + crop.center[2]
        return self._terms_at(u, v, depth, ids)

    def _terms_at(
        self, u: np.ndarray, v: np.ndarray, depth: np.ndarray, ids: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Terms of joints at image position ``(u, v)`` (pixels) and depth (mm)."""
        thickness = np.ascontiguousarray(self.shape.thickness[ids], dtype=np.float64)
        kernel = _terms_kernel_parallel if np.size(u) >= PARALLEL_JOINTS else _terms_kernel
        return kernel(
            np.ascontiguousarray(u, dtype=np.float64), np.ascontiguousarray(v, dtype=np.float64),
            np.ascontiguousarray(depth, dtype=np.float64), thickness, self._bg_px,
            self._surface, float(self._cam[0]), self.behind_cap_mm, self.occlusion == "aware",
        )  # fmt: skip

    def reference_terms(
        self, u: np.ndarray, v: np.ndarray, depth: np.ndarray, ids: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """NumPy twin of the kernel behind :meth:`terms` (for tests and reading)."""
        fx, _, _, _, width, height = self._cam
        iu = np.clip(np.rint(u), 0, width - 1)
        iv = np.clip(np.rint(v), 0, height - 1)
        outside = (u < -0.5) | (u > width - 0.5) | (v < -0.5) | (v > height - 0.5)
        off = np.hypot(u - iu, v - iv) * outside
        iu, iv = iu.astype(np.int64), iv.astype(np.int64)
        background = (self._bg_px[iv, iu] + off) * np.maximum(depth, 1.0) / fx
        surface = self._surface[iv, iu]
        thickness = self.shape.thickness[ids][None, :]
        front = np.maximum(surface - depth, 0.0)
        behind = np.minimum(np.maximum(depth - surface - thickness, 0.0), self.behind_cap_mm)
        if self.occlusion == "aware":
            hidden = ~outside & (self._bg_px[iv, iu] == 0)
            behind = np.where(hidden, 0.0, behind)
        return background, front + behind

    def from_crop(self, uvd_n: np.ndarray, joint_ids: Sequence[int]) -> np.ndarray:
        """Silver energy ``(P,)`` of partial poses in normalised crop uvd ``(P, K, 3)``.

        In crop space one kernel pass maps the coordinates to pixels and sums the terms
        (the numbers of :meth:`crop_terms` summed over the joints).
        """
        if self.observation.space != "crop":
            background, depth = self.crop_terms(uvd_n, joint_ids)
            return (background + depth).sum(axis=1)
        uvd_n, ids = self._check(uvd_n, joint_ids, "crop coordinates")
        crop = self.crop
        big = uvd_n.shape[0] * uvd_n.shape[1] >= PARALLEL_JOINTS
        kernel = _crop_energy_kernel_parallel if big else _crop_energy_kernel
        return kernel(
            np.ascontiguousarray(uvd_n), crop.cube_mm / 2, float(crop.center[2]),
            np.ascontiguousarray(self.shape.thickness[ids], dtype=np.float64), self._bg_px,
            self._surface, float(self._cam[0]), self.behind_cap_mm, self.occlusion == "aware",
        )  # fmt: skip

    def per_joint(self, joints: np.ndarray, joint_ids: Sequence[int]) -> np.ndarray:
        """``B + D`` per joint ``(P, K)`` in mm."""
        background, depth = self.terms(joints, joint_ids)
        return background + depth

    def __call__(self, joints: np.ndarray, joint_ids: Sequence[int]) -> np.ndarray:
        """Silver energy ``(P,)`` of partial poses ``(P, K, 3)``: the sum over their joints."""
        return self.per_joint(joints, joint_ids).sum(axis=1)

    @staticmethod
    def from_crop_frames(
        energies: Sequence[SilverEnergy], uvd_n: np.ndarray, joint_ids: Sequence[int]
    ) -> np.ndarray:
        """Silver energies ``(B, P)``: row ``b`` of ``uvd_n (B, P, K, 3)`` (normalised crop
        uvd) scored by ``energies[b]``, in one kernel call.

        What :meth:`from_crop` gives per energy, for many frames at once (a vector
        environment's copies each have their own frame). Every energy must be in crop
        space with crops of one size.
        """
        if not energies:
            raise ValueError("from_crop_frames needs at least one energy")
        uvd_n = np.asarray(uvd_n, dtype=np.float64)
        if uvd_n.ndim != 4 or uvd_n.shape[0] != len(energies):
            raise ValueError(f"crop coordinates must have shape ({len(energies)}, P, K, 3), "
                             f"got {uvd_n.shape}")  # fmt: skip
        SilverEnergy._check(uvd_n.reshape(-1, *uvd_n.shape[2:]), joint_ids, "crop coordinates")
        ids = np.asarray(joint_ids, dtype=np.int64).reshape(-1)
        crops = [e.crop for e in energies]
        if any(e.observation.space != "crop" for e in energies) or \
                len({c.size for c in crops}) != 1:  # fmt: skip
            raise ValueError("from_crop_frames needs crop-space energies with crops of one size")
        return _frames_energy_kernel(
            uvd_n,
            np.array([c.cube_mm / 2 for c in crops], dtype=np.float64),
            np.array([c.center[2] for c in crops], dtype=np.float64),
            np.stack([e.shape.thickness[ids] for e in energies]).astype(np.float64),
            np.stack([e._bg_px for e in energies]),
            np.stack([e._surface for e in energies]),
            np.array([e._cam[0] for e in energies], dtype=np.float64),
            np.array([e.behind_cap_mm for e in energies], dtype=np.float64),
            np.array([e.occlusion == "aware" for e in energies]),
        )

    def partial(self, joint_ids: Sequence[int]) -> Callable[[np.ndarray], np.ndarray]:
        """The energy of flat partial poses ``X (P, 3K)`` (joint-position search space)."""
        ids = list(joint_ids)

        def energy(x: np.ndarray) -> np.ndarray:
            x = np.asarray(x, dtype=np.float64)
            return self(x.reshape(x.shape[0], len(ids), 3), ids)

        return energy
