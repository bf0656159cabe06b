"""Depth-sensor models: what a real camera does to a clean rendering of the scene.

:class:`SensorModel` is the generator's original model (the default of every synthetic
set): Gaussian depth noise growing with depth², isolated missing pixels, silhouette
pixels dropped, constant quantisation. :class:`RealisticSensor` adds the artefacts of
real depth cameras that a hand pose estimator meets on real data:

- **per-pixel noise level**: ``noise_mm`` at 400 mm, times ``(z / 400)^noise_power``,
  times ``1 + oblique_noise·(1/cos θ - 1)`` where θ is the angle between the surface
  normal and the viewing direction (from the clean depth's gradient; 1/cos θ capped at
  5) — surfaces seen at a grazing angle return less light and are noisier;
- **quantisation of disparity** (``quantize_power = 2``): triangulating sensors measure
  disparity in fixed steps, so the depth step is ``quantize_mm·(z / 400)²``;
  ``quantize_power = 0`` is the constant step of :class:`SensorModel`;
- **flying pixels** (``flying``): a pixel on a depth edge (both sides of the hand's
  silhouette, and where neighbouring depths jump by more than ``edge_jump_mm``) sees
  a mixture of the near and the far surface and reports a depth between them, drawn
  uniformly; where one side is empty (no surface behind the hand) the far value is
  ``flying_far_mm`` behind the near one. Flying pixels on what was the hand keep its
  part label; those landing on empty pixels are labelled -1 (not the hand);
- **hole blobs** (``hole_edge``, ``hole_oblique``): connected blobs of missing pixels,
  seeded on pixels near a depth edge (within 1.5 px) and on oblique surfaces (θ above
  ``oblique_deg``), with radii drawn from ``hole_radius_px`` and ragged outlines;
- **projector shadow** (``shadow_baseline_mm``): a structured- or coded-light sensor
  sees no pattern where its projector's light is blocked by a nearer surface. With the
  projector ``shadow_baseline_mm`` to the left of the camera the shadow falls to the
  right of every nearer surface in the image, ``fx·B·(1/z_near - 1/z_far)`` pixels wide.

Pixel sizes (hole radii, the 1.5-pixel edge zone) and the hole-seed rates are given
for a 320-pixel-wide image and scale with the image width, so that a 640-pixel image
of the same scene has as many blobs, twice as wide; flying pixels stay one pixel wide.
:func:`sensor_preset` (also :meth:`SensorModel.preset`) names the settings below;
their numbers are **chosen to look like** the images of the named sensors in the
public data sets, not measured on those sensors.

=================  ==========================================================================
preset             what it imitates and its numbers
=================  ==========================================================================
``legacy``         today's default :class:`SensorModel`: noise 1 mm at 400 mm (∝ z²), 2 %
                   missing pixels, 30 % of silhouette pixels dropped, 1 mm steps.
``clean``          no noise, no missing pixels, no quantisation (the renderer's depth).
``structured-      Kinect v1 / PrimeSense, the NYU data set: noise 1.2 mm at 400 mm (∝ z²,
light``            ×(1 + 0.5·(1/cos θ - 1))), disparity steps of 0.8 mm at 400 mm (1.8 mm at
                   600 mm), 0.3 % missing pixels, 40 % of edge pixels dropped, 5 % of the
                   pixels on either side of an edge flying, hole blobs (radius 1-3 px) seeded
                   on 1.2 % of the pixels near an edge and 1 % of surfaces steeper than 70°,
                   a projector shadow with a 75 mm baseline.
``time-of-         the Creative Interactive Gesture Camera (a time-of-flight camera) of ICVL
flight``           and MSRA: noise 2.5 mm at 400 mm (∝ z, ×(1 + 1.5·(1/cos θ - 1))), 1 mm
                   steps, 1 % missing, 10 % of edge pixels dropped, 60 % of the other pixels
                   on either side of an edge flying (up to 200 mm behind where nothing is
                   behind), small hole blobs (1-2 px) on 1 % of surfaces steeper than 75°,
                   no shadow.
``coded-light``    RealSense SR300, the BigHand2.2M data set: noise 0.8 mm at 400 mm (∝ z²,
                   ×(1 + 0.5·(1/cos θ - 1))), 1 mm steps, 0.5 % missing, 25 % of edge pixels
                   dropped, 20 % flying, hole blobs (1-2.5 px) on 0.8 % of the pixels near an
                   edge and 0.8 % of surfaces steeper than 70°, a shadow with a 25 mm baseline.
=================  ==========================================================================
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

import numpy as np
from scipy import ndimage

from handsearch.camera import Camera
from handsearch.names import SENSOR_PRESETS

__all__ = [
    "REAL_SENSORS",
    "SENSOR_PRESETS",
    "RealisticSensor",
    "SensorModel",
    "sensor_name",
    "sensor_preset",
]

_REFERENCE_MM = 400.0  # depth at which noise_mm and quantize_mm are given
_WIDTH_PX = 320  # image width for which pixel sizes are given
_MAX_INV_COS = 5.0  # cap on 1/cos θ of the per-pixel noise (θ ≈ 78°)
_EDGE_ZONE_PX = 1.5  # hole seeds "at an edge": within this many pixels of one


@dataclass(frozen=True)
class SensorModel:
    """Depth sensor imperfections applied to a clean rendering.

    Gaussian depth noise of ``noise_mm`` at 400 mm, growing with the square of the
    depth (as for structured light and time of flight); each pixel missing with
    probability ``missing``; silhouette pixels missing with probability
    ``edge_missing`` (flying pixels removed); depth quantised to ``quantize_mm``.
    """

    noise_mm: float = 1.0
    missing: float = 0.02
    edge_missing: float = 0.3
    quantize_mm: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple):
                if len(value) != 2 or not all(math.isfinite(v) and v >= 0 for v in value):
                    raise ValueError(
                        f"{type(self).__name__}.{f.name} must be a range (low, high) of two "
                        f"finite numbers >= 0, got {value!r}"
                    )
                if value[0] > value[1]:
                    raise ValueError(
                        f"{type(self).__name__}.{f.name} must satisfy low <= high, got {value}"
                    )
            elif not (
                isinstance(value, numbers.Real)
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value >= 0
            ):
                raise ValueError(
                    f"{type(self).__name__}.{f.name} must be a finite number >= 0, got {value!r}"
                )
        for name in ("missing", "edge_missing"):
            if getattr(self, name) > 1:
                raise ValueError(
                    f"{type(self).__name__}.{name} is a probability in [0, 1], "
                    f"got {getattr(self, name)}"
                )

    @classmethod
    def preset(cls, name: str) -> SensorModel:
        """The named sensor model (see :data:`SENSOR_PRESETS` and the module docstring)."""
        return sensor_preset(name)

    def apply(
        self,
        depth: np.ndarray,
        parts: np.ndarray,
        rng: np.random.Generator,
        *,
        camera: Camera | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Noisy depth (float32 mm) and the part labels of the pixels still measured.

        ``camera`` is not used by this model (it is by :class:`RealisticSensor`).
        """
        fg = depth > 0
        noisy = depth + rng.normal(0.0, 1.0, depth.shape) * self.noise_mm * (depth / 400.0) ** 2
        edge = fg & ~ndimage.binary_erosion(fg)
        drop = rng.random(depth.shape) < self.missing
        drop |= edge & (rng.random(depth.shape) < self.edge_missing)
        keep = fg & ~drop
        if self.quantize_mm > 0:
            noisy = np.round(noisy / self.quantize_mm) * self.quantize_mm
        out = np.where(keep & (noisy > 0), noisy, 0.0).astype(np.float32)
        return out, np.where(out > 0, parts, -1).astype(np.int8)

    def describe(self) -> dict[str, float | list[float]]:
        """The settings as JSON values (what a data set's recipe records)."""
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in fields(self)
        }


@dataclass(frozen=True)
class RealisticSensor(SensorModel):
    """:class:`SensorModel` plus the artefacts of real depth cameras (module docstring).

    The first four settings mean what they mean for :class:`SensorModel`, except that
    ``edge_missing`` applies to every depth-edge pixel (silhouette and jumps larger
    than ``edge_jump_mm``) and the noise and quantisation follow ``noise_power``,
    ``oblique_noise`` and ``quantize_power``. Needs the camera (its focal length sets
    surface angles and the shadow's width).
    """

    noise_power: float = 2.0
    oblique_noise: float = 0.0
    quantize_power: float = 0.0
    edge_jump_mm: float = 20.0
    flying: float = 0.0
    flying_far_mm: float = 200.0
    hole_edge: float = 0.0
    hole_oblique: float = 0.0
    oblique_deg: float = 70.0
    hole_radius_px: tuple[float, float] = (1.0, 3.0)
    shadow_baseline_mm: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("flying", "hole_edge", "hole_oblique"):
            if getattr(self, name) > 1:
                raise ValueError(
                    f"RealisticSensor.{name} is a probability in [0, 1], got {getattr(self, name)}"
                )
        if not 0 < self.oblique_deg < 90:
            raise ValueError(
                f"RealisticSensor.oblique_deg must be in (0, 90) degrees, got {self.oblique_deg}"
            )
        if self.quantize_power not in (0.0, 2.0):
            raise ValueError(
                "RealisticSensor.quantize_power must be 0 (constant depth step) or 2 "
                f"(disparity steps), got {self.quantize_power}"
            )

    def apply(
        self,
        depth: np.ndarray,
        parts: np.ndarray,
        rng: np.random.Generator,
        *,
        camera: Camera | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Noisy depth (float32 mm) and the part labels of the pixels still measured."""
        if not isinstance(camera, Camera):
            raise ValueError(
                "RealisticSensor.apply needs the camera (its focal length sets surface "
                "angles and the projector shadow): pass camera=..."
            )
        clean = np.asarray(depth, dtype=np.float64)
        if clean.shape != camera.shape:
            raise ValueError(f"depth image has shape {clean.shape}, camera expects {camera.shape}")
        parts = np.asarray(parts)
        if parts.shape != clean.shape:
            raise ValueError(f"parts has shape {parts.shape}, depth has {clean.shape}")
        px = clean.shape[1] / _WIDTH_PX
        out = np.zeros(clean.shape, dtype=np.float32)
        labels = np.full(clean.shape, -1, dtype=np.int8)
        rows, cols = np.nonzero(clean > 0)
        if rows.size == 0:
            return out, labels
        # Every effect stays within a few pixels of what was measured: work in that window.
        m = 4 + math.ceil(_EDGE_ZONE_PX * px)
        win = (
            slice(max(rows.min() - m, 0), rows.max() + m + 1),
            slice(max(cols.min() - m, 0), cols.max() + m + 1),
        )
        out[win], labels[win] = self._apply(clean[win], parts[win].copy(), rng, camera.fx, px)
        return out, labels

    def _apply(
        self, clean: np.ndarray, parts: np.ndarray, rng: np.random.Generator, fx: float, px: float
    ) -> tuple[np.ndarray, np.ndarray]:
        fg = clean > 0
        edge = _depth_edges(clean, fg, self.edge_jump_mm)
        inv_cos = _inverse_cos_incidence(clean, fg, fx)

        # Dropped edge pixels first; flying pixels among the rest, on both sides of an edge.
        drop = edge & (rng.random(clean.shape) < self.edge_missing)
        value = clean.copy()
        if self.flying > 0:
            band = (edge | (ndimage.binary_dilation(fg) & ~fg)) & ~drop
            fly = band & (rng.random(clean.shape) < self.flying)
            near, far = _near_far(clean, fg, self.flying_far_mm)
            value[fly] = near[fly] + rng.random(int(fly.sum())) * (far[fly] - near[fly])
            parts[fly & ~fg] = -1
        measured = value > 0

        sigma = self.noise_mm * (value / _REFERENCE_MM) ** self.noise_power
        if self.oblique_noise > 0:
            sigma = sigma * (1.0 + self.oblique_noise * (np.minimum(inv_cos, _MAX_INV_COS) - 1.0))
        noisy = value + rng.normal(0.0, 1.0, clean.shape) * sigma
        drop |= rng.random(clean.shape) < self.missing
        if self.hole_edge > 0 or self.hole_oblique > 0:
            drop |= self._holes(fg, edge, inv_cos, px, rng)
        if self.shadow_baseline_mm > 0:
            drop |= _projector_shadow(clean, fg, fx * self.shadow_baseline_mm)
        noisy = self._quantise(noisy)
        keep = measured & ~drop & (noisy > 0)
        out = np.where(keep, noisy, 0.0).astype(np.float32)
        return out, np.where(out > 0, parts, -1).astype(np.int8)

    def _quantise(self, z: np.ndarray) -> np.ndarray:
        q = self.quantize_mm
        if q <= 0:
            return z
        if self.quantize_power == 0:
            return np.round(z / q) * q
        units = _REFERENCE_MM**2 / q  # depth = units / disparity, disparity in whole steps
        with np.errstate(divide="ignore", invalid="ignore"):
            steps = np.maximum(np.round(units / np.where(z > 0, z, np.inf)), 1.0)
            return np.where(z > 0, units / steps, 0.0)

    def _holes(
        self,
        fg: np.ndarray,
        edge: np.ndarray,
        inv_cos: np.ndarray,
        px: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Connected blobs of missing pixels seeded near edges and on oblique surfaces."""
        zone = _disk(_EDGE_ZONE_PX * px)
        near_edge = fg & ndimage.binary_dilation(edge, structure=zone)
        oblique = fg & (inv_cos > 1.0 / math.cos(math.radians(self.oblique_deg)))
        # Per pixel of a 320-wide image: on a finer image, as many blobs per area.
        rate = (self.hole_edge * near_edge + self.hole_oblique * oblique) / px**2
        seeds = rng.random(fg.shape) < rate
        count = int(seeds.sum())
        holes = np.zeros(fg.shape, dtype=bool)
        if count == 0:
            return holes
        radius = np.zeros(fg.shape)
        radius[seeds] = rng.uniform(*self.hole_radius_px, size=count) * px
        # Only the window around the seeds can hold a hole: the transforms run there.
        reach = math.ceil(self.hole_radius_px[1] * px * 1.6) + 1
        rows, cols = np.nonzero(seeds)
        win = (
            slice(max(rows.min() - reach, 0), rows.max() + reach + 1),
            slice(max(cols.min() - reach, 0), cols.max() + reach + 1),
        )
        ragged = ndimage.gaussian_filter(rng.normal(0.0, 1.0, fg[win].shape), sigma=max(px, 1.0))
        ragged *= 0.35 / max(float(ragged.std()), 1e-9)
        dist, (iy, ix) = ndimage.distance_transform_edt(~seeds[win], return_indices=True)
        grow = dist <= radius[win][iy, ix] * (1.0 + np.clip(ragged, -0.6, 0.6))
        holes[win] = fg[win] & grow
        return holes


def _disk(radius: float) -> np.ndarray:
    """A boolean disk of ``radius`` pixels (at least the 3×3 cross) for morphology."""
    r = max(math.floor(radius), 1)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return x**2 + y**2 <= max(radius, 1.0) ** 2


def _depth_edges(depth: np.ndarray, fg: np.ndarray, jump_mm: float) -> np.ndarray:
    """Measured pixels on the silhouette or next to a depth jump larger than ``jump_mm``."""
    edge = fg & ~ndimage.binary_erosion(fg)
    if jump_mm > 0:
        big = np.where(fg, depth, -np.inf)
        small = np.where(fg, depth, np.inf)
        cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)
        hi = ndimage.grey_dilation(big, footprint=cross, mode="nearest")
        lo = ndimage.grey_erosion(small, footprint=cross, mode="nearest")
        edge |= fg & ((hi - depth > jump_mm) | (depth - lo > jump_mm))
    return edge


def _near_far(depth: np.ndarray, fg: np.ndarray, far_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest depth around each pixel (3×3); next to a hole: far >= near + far_mm."""
    near = ndimage.grey_erosion(np.where(fg, depth, np.inf), size=3, mode="nearest")
    far = ndimage.grey_dilation(np.where(fg, depth, -np.inf), size=3, mode="nearest")
    empty = ndimage.binary_dilation(~fg, structure=np.ones((3, 3), dtype=bool))
    near = np.where(np.isfinite(near), near, 0.0)
    far = np.where(empty, np.maximum(far, near + far_mm), far)
    return near, far


def _inverse_cos_incidence(depth: np.ndarray, fg: np.ndarray, fx: float) -> np.ndarray:
    """``1/cos θ`` of the surface at each measured pixel (θ: normal vs viewing direction).

    From the depth gradient (central differences), with the pixels just outside the
    silhouette filled by a neighbouring measured depth so that the silhouette does not
    read as a cliff; 1 where nothing is measured.
    """
    ring = ndimage.grey_dilation(np.where(fg, depth, 0.0), size=3, mode="nearest")
    filled = np.where(fg, depth, ring)
    gy, gx = np.gradient(filled)
    slope = np.hypot(gx, gy) * fx / np.maximum(filled, 1.0)  # mm of depth per mm sideways
    return np.where(fg, np.sqrt(1.0 + slope**2), 1.0)


def _projector_shadow(depth: np.ndarray, fg: np.ndarray, baseline_px_mm: float) -> np.ndarray:
    """Measured pixels the projector (``baseline`` to the left) cannot light.

    A pixel at column ``u`` with disparity ``D = fx·B/z`` is shadowed when a pixel
    ``q < u`` in its row has ``D(q) + q > D(u) + u``: the projector's ray to the pixel
    passes behind that nearer surface. One running maximum per row.
    """
    disparity = np.where(fg, baseline_px_mm / np.where(fg, depth, 1.0), 0.0)
    key = disparity + np.arange(depth.shape[1])[None, :]
    before = np.full(depth.shape, -np.inf)
    before[:, 1:] = np.maximum.accumulate(key, axis=1)[:, :-1]
    return fg & (before > key + 0.5)


#: Names of the sensor presets, in the order of the module docstring's table.
#: The presets that imitate real sensors (``--sensor random`` draws one per frame).
REAL_SENSORS: tuple[str, ...] = ("structured-light", "time-of-flight", "coded-light")

_PRESETS: dict[str, SensorModel] = {
    "legacy": SensorModel(),
    "clean": SensorModel(noise_mm=0.0, missing=0.0, edge_missing=0.0, quantize_mm=0.0),
    "structured-light": RealisticSensor(
        noise_mm=1.2,
        missing=0.003,
        edge_missing=0.4,
        quantize_mm=0.8,
        noise_power=2.0,
        oblique_noise=0.5,
        quantize_power=2.0,
        flying=0.05,
        hole_edge=0.012,
        hole_oblique=0.01,
        oblique_deg=70.0,
        hole_radius_px=(1.0, 3.0),
        shadow_baseline_mm=75.0,
    ),
    "time-of-flight": RealisticSensor(
        noise_mm=2.5,
        missing=0.01,
        edge_missing=0.1,
        quantize_mm=1.0,
        noise_power=1.0,
        oblique_noise=1.5,
        flying=0.6,
        flying_far_mm=200.0,
        hole_oblique=0.01,
        oblique_deg=75.0,
        hole_radius_px=(1.0, 2.0),
    ),
    "coded-light": RealisticSensor(
        noise_mm=0.8,
        missing=0.005,
        edge_missing=0.25,
        quantize_mm=1.0,
        noise_power=2.0,
        oblique_noise=0.5,
        flying=0.2,
        hole_edge=0.008,
        hole_oblique=0.008,
        oblique_deg=70.0,
        hole_radius_px=(1.0, 2.5),
        shadow_baseline_mm=25.0,
    ),
}


def sensor_preset(name: str) -> SensorModel:
    """The sensor model called ``name`` (one of :data:`SENSOR_PRESETS`)."""
    if name not in _PRESETS:
        raise ValueError(
            f"unknown sensor preset {name!r}; known presets: {', '.join(SENSOR_PRESETS)}"
        )
    return _PRESETS[name]


def sensor_name(sensor: SensorModel) -> str:
    """The preset name of a sensor model, or ``"custom"``."""
    for name, model in _PRESETS.items():
        if type(model) is type(sensor) and model == sensor:
            return name
    return "custom"
