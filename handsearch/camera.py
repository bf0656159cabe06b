"""Pinhole camera, uvd <-> xyz, hand-centre estimate and the cube crop.

This is the one implementation of the camera and crop conventions of docs/design.md:
OpenCV frame (x right, y down, z forward), millimetres, depth 0 = no measurement,
a cube of side ``cube_mm`` around the hand centre projected to a square crop of
``size`` pixels, crop depth normalised to [-1, 1] with background = 1, and joints
in crop space as normalised uvd in [-1, 1]. Everything that works in crop space
(regressors, energies, environments) goes through :class:`Crop`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CAMERA_PRESETS",
    "Camera",
    "Crop",
    "estimate_hand_center",
]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of a depth sensor (pixels) and its image size.

    ``u = fx·x/z + cx`` and ``v = fy·y/z + cy``; focal lengths must be positive
    (datasets whose published labels flip an axis are converted by their loaders).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(
                    f"Camera {name} must be a positive focal length in pixels, got {value}"
                )
        for name in ("cx", "cy"):
            if not np.isfinite(float(getattr(self, name))):
                raise ValueError(f"Camera {name} must be finite, got {getattr(self, name)}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or int(value) <= 0:
                raise ValueError(f"Camera {name} must be a positive integer, got {value}")
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @classmethod
    def preset(cls, name: str) -> Camera:
        """The camera of a public data set: ``icvl``, ``nyu``, ``msra`` or ``bighand``."""
        key = name.lower()
        if key not in CAMERA_PRESETS:
            known = ", ".join(sorted(CAMERA_PRESETS))
            raise ValueError(f"unknown camera preset {name!r}; known presets: {known}")
        return CAMERA_PRESETS[key]

    @classmethod
    def from_array(cls, intrinsics: np.ndarray, width: int, height: int) -> Camera:
        """A camera from the ``(4,)`` array ``fx, fy, cx, cy`` stored in shards."""
        arr = np.asarray(intrinsics, dtype=np.float64).reshape(-1)
        if arr.shape != (4,):
            raise ValueError(
                f"camera intrinsics must have 4 values fx, fy, cx, cy, got {arr.shape}"
            )
        return cls(arr[0], arr[1], arr[2], arr[3], width, height)

    def to_array(self) -> np.ndarray:
        """``(4,)`` float64 array ``fx, fy, cx, cy`` (the shard format)."""
        return np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)``."""
        return (self.height, self.width)

    def xyz_to_uvd(self, xyz: np.ndarray) -> np.ndarray:
        """Project points ``(..., 3)`` in mm to ``(..., 3)`` pixel column, row, depth in mm."""
        xyz = np.asarray(xyz, dtype=np.float64)
        _check_last_axis(xyz, "xyz")
        z = xyz[..., 2]
        if np.any(z <= 0):
            raise ValueError("cannot project a point with z <= 0 (behind the camera)")
        u = self.fx * xyz[..., 0] / z + self.cx
        v = self.fy * xyz[..., 1] / z + self.cy
        return np.stack([u, v, z], axis=-1)

    def uvd_to_xyz(self, uvd: np.ndarray) -> np.ndarray:
        """Back-project pixel column, row and depth ``(..., 3)`` to camera-frame mm."""
        uvd = np.asarray(uvd, dtype=np.float64)
        _check_last_axis(uvd, "uvd")
        d = uvd[..., 2]
        x = (uvd[..., 0] - self.cx) * d / self.fx
        y = (uvd[..., 1] - self.cy) * d / self.fy
        return np.stack([x, y, d], axis=-1)

    def depth_to_points(self, depth: np.ndarray) -> np.ndarray:
        """The ``(n, 3)`` xyz points of the valid (non-zero, finite) pixels of a depth image."""
        depth = np.asarray(depth)
        if depth.shape != self.shape:
            raise ValueError(f"depth image has shape {depth.shape}, camera expects {self.shape}")
        v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
        return self.uvd_to_xyz(np.stack([u, v, depth[v, u]], axis=-1).astype(np.float64))


CAMERA_PRESETS: dict[str, Camera] = {
    "icvl": Camera(240.99, 240.96, 160.0, 120.0, 320, 240),
    "nyu": Camera(588.03, 587.07, 320.0, 240.0, 640, 480),
    "msra": Camera(241.42, 241.42, 160.0, 120.0, 320, 240),
    "bighand": Camera(475.07, 475.07, 315.94, 245.29, 640, 480),
}


def _check_last_axis(arr: np.ndarray, name: str) -> None:
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {arr.shape}")


def estimate_hand_center(
    depth: np.ndarray, camera: Camera, *, band_mm: float = 150.0, cube_mm: float = 250.0
) -> np.ndarray:
    """Hand centre ``(3,)`` in mm from depth alone: the centre of mass of the near foreground.

    The hand is taken to be the nearest surface: pixels within ``band_mm`` of the
    nearest valid depth are averaged in 3D, then the estimate is refined once with
    the points inside a cube of side ``cube_mm`` around it.
    """
    depth = np.asarray(depth)
    if depth.shape != camera.shape:
        raise ValueError(f"depth image has shape {depth.shape}, camera expects {camera.shape}")
    if depth.dtype not in (np.float32, np.float64):  # what the kernel is compiled for
        depth = depth.astype(np.float64)
    center = np.empty(3)
    found = _near_center_kernel()(np.ascontiguousarray(depth), camera.fx, camera.fy, camera.cx,
                         camera.cy, float(band_mm), float(cube_mm) / 2, center)  # fmt: skip
    if not found:
        raise ValueError("depth image has no valid pixel (all zero or NaN): no hand to find")
    return center


@functools.cache
def _near_center_kernel() -> Callable[..., bool]:
    """:func:`_near_center` compiled by Numba (or loaded from its cache) on first use.

    Numba is imported here, not at the top: the command line's ``--help`` imports this
    module and must not load the numerical stack.
    """
    import numba

    return numba.njit(cache=True)(_near_center)


def _near_center(depth, fx, fy, cx, cy, band, half, out):
    """:func:`estimate_hand_center` in three passes, no point array (compiled by Numba).

    Pass 1 finds the nearest valid depth, pass 2 averages the points within ``band``
    of it, pass 3 the points inside the cube of half-side ``half`` around that mean
    (kept when the cube holds none). Returns False when no pixel is valid.
    """
    h, w = depth.shape
    zmin = np.inf
    for v in range(h):
        for u in range(w):
            d = np.float64(depth[v, u])
            if d > 0 and np.isfinite(d) and d < zmin:
                zmin = d
    if not np.isfinite(zmin):
        return False
    for stage in range(2):
        sx = sy = sz = 0.0
        n = 0
        cx0, cy0, cz0 = out[0], out[1], out[2]
        for v in range(h):
            for u in range(w):
                d = np.float64(depth[v, u])
                if not (d > 0 and np.isfinite(d)):
                    continue
                x = (u - cx) * d / fx
                y = (v - cy) * d / fy
                if stage == 0:
                    keep = d <= zmin + band
                else:
                    keep = abs(x - cx0) <= half and abs(y - cy0) <= half and abs(d - cz0) <= half
                if keep:
                    sx += x
                    sy += y
                    sz += d
                    n += 1
        if n > 0:
            out[0], out[1], out[2] = sx / n, sy / n, sz / n
    return True


@dataclass(frozen=True)
class Crop:
    """The cube crop around a hand centre: image resampling and joint normalisation.

    The cube of side ``cube_mm`` centred on ``center`` (mm) is projected at the
    centre's depth to a square pixel box of the sensor image, resampled to
    ``size``×``size``. Normalised crop coordinates map the box to [-1, 1] in u and
    v (pixel edges, not centres) and the cube's depth range to [-1, 1] in d.
    """

    camera: Camera
    center: np.ndarray
    cube_mm: float = 250.0
    size: int = 64

    def __post_init__(self) -> None:
        center = np.asarray(self.center, dtype=np.float64).reshape(-1)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise ValueError(f"crop centre must be 3 finite numbers in mm, got {self.center!r}")
        if center[2] <= 0:
            raise ValueError(f"crop centre is behind the camera (z = {center[2]:.1f} mm <= 0)")
        if not (np.isfinite(self.cube_mm) and self.cube_mm > 0):
            raise ValueError(f"crop cube_mm must be positive, got {self.cube_mm}")
        if int(self.size) != self.size or self.size < 2:
            raise ValueError(f"crop size must be an integer >= 2, got {self.size}")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "cube_mm", float(self.cube_mm))
        object.__setattr__(self, "size", int(self.size))

    @classmethod
    def from_depth(
        cls, depth: np.ndarray, camera: Camera, *, cube_mm: float = 250.0, size: int = 64
    ) -> Crop:
        """The crop around the hand centre estimated from the depth image alone."""
        center = estimate_hand_center(depth, camera, cube_mm=cube_mm)
        return cls(camera, center, cube_mm, size)

    @property
    def center_uv(self) -> np.ndarray:
        """Pixel column and row of the crop centre in the sensor image."""
        return self.camera.xyz_to_uvd(self.center)[:2]

    @property
    def half_extent_px(self) -> np.ndarray:
        """Half width and half height of the crop box in sensor pixels."""
        z = self.center[2]
        half = self.cube_mm / 2
        return np.array([self.camera.fx * half / z, self.camera.fy * half / z])

    @property
    def crop_camera(self) -> Camera:
        """The pinhole camera whose image *is* the crop (for rendering directly in crop space).

        Crop pixel ``j`` has its centre at normalised ``u_n = 2(j + 0.5)/size - 1``.
        """
        scale = self.size / (2 * self.half_extent_px)
        uc, vc = self.center_uv
        cx = (self.camera.cx - uc) * scale[0] + self.size / 2 - 0.5
        cy = (self.camera.cy - vc) * scale[1] + self.size / 2 - 0.5
        return Camera(
            self.camera.fx * scale[0], self.camera.fy * scale[1], cx, cy, self.size, self.size
        )

    # --- joints -----------------------------------------------------------------
    def xyz_to_crop(self, xyz: np.ndarray) -> np.ndarray:
        """Camera-frame joints ``(..., 3)`` mm -> normalised crop uvd ``(..., 3)``."""
        uvd = self.camera.xyz_to_uvd(xyz)
        out = np.empty_like(uvd)
        out[..., :2] = (uvd[..., :2] - self.center_uv) / self.half_extent_px
        out[..., 2] = (uvd[..., 2] - self.center[2]) / (self.cube_mm / 2)
        return out

    def crop_to_xyz(self, uvd_n: np.ndarray) -> np.ndarray:
        """Normalised crop uvd ``(..., 3)`` -> camera-frame joints in mm (exact inverse)."""
        uvd_n = np.asarray(uvd_n, dtype=np.float64)
        _check_last_axis(uvd_n, "crop uvd")
        uvd = np.empty_like(uvd_n)
        uvd[..., :2] = uvd_n[..., :2] * self.half_extent_px + self.center_uv
        uvd[..., 2] = uvd_n[..., 2] * (self.cube_mm / 2) + self.center[2]
        return self.camera.uvd_to_xyz(uvd)

    # --- images -----------------------------------------------------------------
    def normalize_depth(self, depth_mm: np.ndarray) -> np.ndarray:
        """Depth in mm (any shape) -> [-1, 1] relative to the cube; holes and outside = 1."""
        depth_mm = np.asarray(depth_mm, dtype=np.float64)
        half = self.cube_mm / 2
        rel = (depth_mm - self.center[2]) / half
        valid = np.isfinite(depth_mm) & (depth_mm > 0) & (np.abs(rel) <= 1)
        return np.where(valid, rel, 1.0).astype(np.float32)

    def sample_pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """Sensor pixel column and row (integers, ``(size, size)``) that each crop pixel reads."""
        n = (np.arange(self.size) + 0.5) * 2 / self.size - 1
        uc, vc = self.center_uv
        hu, hv = self.half_extent_px
        cols = np.floor(uc + n * hu + 0.5).astype(np.int64)
        rows = np.floor(vc + n * hv + 0.5).astype(np.int64)
        return np.broadcast_to(cols[None, :], (self.size, self.size)), np.broadcast_to(
            rows[:, None], (self.size, self.size)
        )

    def _sensor_depth(self, depth: np.ndarray) -> np.ndarray:
        """``depth`` as an array, refused unless it has the camera's image shape."""
        depth = np.asarray(depth)
        if depth.shape != self.camera.shape:
            raise ValueError(
                f"depth image has shape {depth.shape}, camera expects {self.camera.shape}"
            )
        return depth

    def crop_depth_mm(self, depth: np.ndarray) -> np.ndarray:
        """The crop of a sensor depth image in mm (nearest-neighbour; 0 outside the image)."""
        depth = self._sensor_depth(depth)
        cols, rows = self.sample_pixels()
        inside = (
            (cols >= 0) & (cols < self.camera.width) & (rows >= 0) & (rows < self.camera.height)
        )
        out = np.zeros((self.size, self.size), dtype=np.float32)
        out[inside] = depth[rows[inside], cols[inside]]
        return out

    def image(self, depth: np.ndarray) -> np.ndarray:
        """The normalised crop ``(size, size)`` float32 of a sensor depth image (background 1).

        ``normalize_depth(crop_depth_mm(depth))`` in one compiled pass: every regressor
        and the centre refiner read their crops through here, several per frame.
        """
        depth = self._sensor_depth(depth)
        if depth.dtype not in (np.float32, np.float64):  # what the kernel is compiled for
            depth = depth.astype(np.float64)
        uc, vc = self.center_uv
        hu, hv = self.half_extent_px
        out = np.empty((self.size, self.size), dtype=np.float32)
        _crop_image_kernel()(np.ascontiguousarray(depth), float(uc), float(vc), float(hu),
                             float(hv), float(self.center[2]), self.cube_mm / 2, out)  # fmt: skip
        return out


@functools.cache
def _crop_image_kernel() -> Callable[..., None]:
    """:func:`_crop_image` compiled by Numba (or loaded from its cache) on first use."""
    import numba

    return numba.njit(cache=True)(_crop_image)


def _crop_image(depth, uc, vc, hu, hv, cz, half, out):
    """:meth:`Crop.image` into ``out`` ``(S, S)``: the same pixels, the same float64 arithmetic.

    Crop pixel ``(i, j)`` reads sensor pixel ``(floor(vc + n_i hv + 0.5), floor(uc + n_j
    hu + 0.5))`` with ``n_k = (k + 0.5) 2 / S - 1``; outside the image, a hole or a depth
    outside the cube reads as background (1).
    """
    h, w = depth.shape
    size = out.shape[0]
    cols = np.empty(size, dtype=np.int64)
    for j in range(size):
        cols[j] = np.int64(np.floor(uc + ((j + 0.5) * 2 / size - 1) * hu + 0.5))
    for i in range(size):
        row = np.int64(np.floor(vc + ((i + 0.5) * 2 / size - 1) * hv + 0.5))
        for j in range(size):
            col = cols[j]
            value = 1.0
            if 0 <= row < h and 0 <= col < w:
                d = np.float64(np.float32(depth[row, col]))
                rel = (d - cz) / half
                if np.isfinite(d) and d > 0 and abs(rel) <= 1:
                    value = rel
            out[i, j] = value
