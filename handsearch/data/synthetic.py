"""The synthetic data set: articulation, hand shape, viewpoint and distance sampled per frame.

Each frame renders the sphere model of a random hand in a
sensor image, passes it through a sensor model (depth noise, missing pixels,
quantisation) and stores joints, per-joint visibility, part labels and the
parameters it came from. Frame ``i`` of seed ``s`` is drawn from its own generator
``default_rng([s, i])``, so the same seed gives identical arrays and any frame can be
regenerated on its own (which makes writing resumable).

Views: ``third`` — palm towards the camera, third-person range of rotations;
``ego`` — egocentric, the hand seen from behind and above (fingers pointing away,
back of the hand to the camera), many self-occlusions; ``full`` — all rotations.

Articulations come from the built-in sampler, or from a bank of real articulations
fitted to data set labels (``SyntheticConfig(poses=bank)``, see
:mod:`handsearch.data.pose_bank`), rendered under the same viewpoint, shape and
sensor model.

With ``SyntheticConfig(alternatives=K)`` a frame with occluded fingers also gets up
to ``K`` alternative labels per occluded finger (``Frame.alt_joints``): poses whose
re-rendered image is unchanged (:mod:`handsearch.data.alternatives`). They are drawn
after the frame from the same generator, so the frame's own arrays are those of
``alternatives=0``, which does no extra work.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from handsearch.camera import Camera
from handsearch.data.alternatives import (
    ATTEMPTS_PER_ALTERNATIVE,
    LABEL_TOLERANCE,
    sample_alternatives,
)
from handsearch.data.frame import Frame
from handsearch.data.pose_bank import PoseBank, load_bank
from handsearch.data.shards import SYNTH_RECIPE, ShardDataset, write_resumable
from handsearch.hand.kinematics import forward_kinematics, sample_articulations
from handsearch.hand.shape import HandShape
from handsearch.hand.spheres import build_spheres
from handsearch.names import VIEWS
from handsearch.render.poses import hand_inside
from handsearch.render.rasterize import render_spheres
from handsearch.render.visibility import visibility_from_parts

__all__ = [
    "VIEWS",
    "SensorModel",
    "SyntheticConfig",
    "generate_frame",
    "generate_frames",
    "synthesize",
    "view_rotation",
]

_CUBE_MM = 250.0
_RECIPE_FILE = SYNTH_RECIPE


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

    def apply(
        self, depth: np.ndarray, parts: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Noisy depth (float32 mm) and the part labels of the pixels still measured."""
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


@dataclass(frozen=True)
class SyntheticConfig:
    """How synthetic frames are drawn.

    ``fill`` is the range of the fraction of the image height that the hand's
    250 mm crop cube covers (it sets the distance for any camera); ``forearm``
    adds a short forearm to the rendering. It is off by default: the built-in set is
    a segmented hand, as in MSRA or BigHand, and a forearm pulls the depth-only hand
    centre (and so the crop) towards the arm by about 20 mm. ``poses`` is a
    :class:`~handsearch.data.pose_bank.PoseBank` of real articulations (or the path of
    one, or ``"bundled"``) to draw from, uniformly, instead of the sampler; with
    ``poses_fraction`` below 1, only that fraction of the frames (drawn at random) takes
    a bank articulation and the others the sampler's. ``alternatives`` is the number
    of alternative labels wanted per occluded finger (0: none; each finger tries at
    most 20 candidates per wanted alternative), drawn from the same articulations.
    """

    view: str = "third"
    camera: Camera = field(default_factory=lambda: Camera.preset("icvl"))
    sensor: SensorModel = field(default_factory=SensorModel)
    scale_range: tuple[float, float] = (0.85, 1.15)
    fill: tuple[float, float] = (0.5, 0.85)
    forearm: bool = False
    poses: PoseBank | None = None
    poses_fraction: float = 1.0
    alternatives: int = 0

    def __post_init__(self) -> None:
        if self.view not in VIEWS:
            raise ValueError(f"unknown view {self.view!r}; known views: {', '.join(VIEWS)}")
        lo, hi = self.fill
        if not 0 < lo <= hi:
            raise ValueError(f"fill range must satisfy 0 < low <= high, got {self.fill}")
        if not 0.0 <= self.poses_fraction <= 1.0:
            raise ValueError(f"poses_fraction must be in [0, 1], got {self.poses_fraction}")
        if not isinstance(self.alternatives, (int, np.integer)) or self.alternatives < 0:
            raise ValueError(f"alternatives must be an integer >= 0, got {self.alternatives!r}")
        if self.poses is not None:
            bank = load_bank(self.poses)  # a PoseBank, a path, or "bundled"
            if not isinstance(bank, PoseBank) or len(bank) == 0:
                raise ValueError(f"poses must be a non-empty pose bank, got {self.poses!r}")
            object.__setattr__(self, "poses", bank)


def _ego_base() -> np.ndarray:
    tilt = np.deg2rad(35.0)
    forward = np.array([0.0, -np.sin(tilt), np.cos(tilt)])  # where the fingers point
    up = np.array([0.0, -np.cos(tilt), -np.sin(tilt)])  # where the back of the hand faces
    y_axis, z_axis = -forward, up
    return np.stack([np.cross(y_axis, z_axis), y_axis, z_axis], axis=1)


_EGO_BASE = _ego_base()


def view_rotation(view: str, rng: np.random.Generator) -> np.ndarray:
    """A random global rotation ``(3, 3)`` (hand frame -> camera frame) for a view."""
    if view == "third":
        roll, yaw, pitch = np.deg2rad(rng.uniform([-70, -50, -40], [70, 50, 40]))
        return Rotation.from_euler("zyx", [roll, yaw, pitch]).as_matrix()
    if view == "ego":
        twist, turn, pitch = np.deg2rad(rng.uniform([-50, -40, -30], [50, 40, 30]))
        local = Rotation.from_euler("yzx", [twist, turn, pitch]).as_matrix()
        return _EGO_BASE @ local
    if view == "full":
        return Rotation.random(rng=rng).as_matrix()
    raise ValueError(f"unknown view {view!r}; known views: {', '.join(VIEWS)}")


def generate_frame(config: SyntheticConfig, rng: np.random.Generator) -> Frame:
    """One synthetic frame drawn with ``rng``; the hand lies fully inside the image."""
    camera = config.camera
    shape = HandShape.random(rng, scale_range=config.scale_range)
    params = np.zeros(26)
    if config.poses is None:
        params[6:] = sample_articulations(1, rng)[0]
    elif config.poses_fraction >= 1.0 or rng.random() < config.poses_fraction:
        params[6:] = config.poses.sample(1, rng)[0]
    else:
        params[6:] = sample_articulations(1, rng)[0]
    rotation = view_rotation(config.view, rng)
    params[:3] = Rotation.from_matrix(rotation).as_rotvec()
    local_centroid = forward_kinematics(params, shape).mean(axis=0)  # translation still zero
    for attempt in range(100):
        shrink = 1.0 - attempt / 100  # later attempts drift towards the image centre
        fill = rng.uniform(*config.fill)
        z = camera.fy * _CUBE_MM / (fill * camera.height) / max(shrink, 0.6) ** 0.5
        u = camera.width / 2 + shrink * rng.uniform(-0.3, 0.3) * camera.width
        v = camera.height / 2 + shrink * rng.uniform(-0.3, 0.3) * camera.height
        target = camera.uvd_to_xyz(np.array([u, v, z]))
        params[3:6] = target - local_centroid
        joints = forward_kinematics(params, shape)
        spheres = build_spheres(joints, shape, forearm=config.forearm)
        if hand_inside(spheres.centers[0], spheres.radii[0], camera):
            break
    else:
        raise RuntimeError(
            f"could not place the hand inside the {camera.width}x{camera.height} image; "
            f"lower the fill range {config.fill}"
        )
    clean, parts = render_spheres(spheres.centers, spheres.radii, spheres.labels, camera)
    depth, parts = config.sensor.apply(clean[0], parts[0], rng)
    visible = visibility_from_parts(parts, depth, camera, shape)
    frame = Frame(
        depth=depth,
        camera=camera,
        joints=joints,
        visible=visible,
        parts=parts,
        shape=shape,
        params=params,
        meta={"view": config.view},
    )
    if config.alternatives > 0:
        frame.alt_joints = sample_alternatives(
            frame,
            config.alternatives,
            rng,
            forearm=config.forearm,
            articulations=_articulation_source(config),
            depth_tolerance_mm=config.sensor.quantize_mm,
        ).joints
    return frame


def _articulation_source(
    config: SyntheticConfig,
) -> Callable[[int, np.random.Generator], np.ndarray]:
    """``draw(n, rng) -> (n, 20)`` finger angles from the frames' articulation source."""
    bank, fraction = config.poses, config.poses_fraction
    if bank is None:
        return sample_articulations
    if fraction >= 1.0:
        return bank.sample

    def draw(n: int, rng: np.random.Generator) -> np.ndarray:
        from_bank = rng.random(n) < fraction
        return np.where(from_bank[:, None], bank.sample(n, rng), sample_articulations(n, rng))

    return draw


def generate_frames(n: int, config: SyntheticConfig, seed: int, start: int = 0) -> Iterator[Frame]:
    """Frames ``start .. start + n - 1`` of the synthetic set with this seed."""
    if n < 0:
        raise ValueError(f"number of frames must be >= 0, got {n}")
    for i in range(start, start + n):
        frame = generate_frame(config, np.random.default_rng([seed, i]))
        frame.meta.update(seed=seed, index=i)
        yield frame


def synthesize(
    out_dir: str | os.PathLike[str],
    frames: int,
    config: SyntheticConfig,
    seed: int = 0,
    *,
    shard_size: int = 250,
    progress: Callable[[int], None] | None = None,
) -> ShardDataset:
    """Write a synthetic data set of ``frames`` frames as shards in ``out_dir``.

    Resumable: shards already present with the right frame count are kept (the
    settings are recorded in ``synth.json`` and must match). The index
    ``dataset.json`` is written last. ``progress(k)`` is called after each
    ``k`` frames made or found.
    """
    if frames < 1:
        raise ValueError(f"--frames must be >= 1, got {frames}")
    info = {
        "generator": "handsearch synthetic",
        "view": config.view,
        "seed": int(seed),
        "camera": [
            *map(float, config.camera.to_array()),
            config.camera.width,
            config.camera.height,
        ],
        "sensor": vars(config.sensor),
        "scale_range": list(config.scale_range),
        "fill": list(config.fill),
        "forearm": config.forearm,
        "shard_size": shard_size,
    }
    if config.poses is not None:
        info["poses"] = config.poses.describe()
        info["poses_fraction"] = config.poses_fraction
    if config.alternatives > 0:  # absent at 0, so older data set directories still resume
        info["alternatives"] = {
            "per_occluded_finger": int(config.alternatives),
            "attempts_per_finger": ATTEMPTS_PER_ALTERNATIVE * int(config.alternatives),
            "label_tolerance": LABEL_TOLERANCE,
            "depth_tolerance_mm": config.sensor.quantize_mm,
        }
    return write_resumable(
        out_dir, frames, lambda start, count: generate_frames(count, config, seed, start),
        recipe=info, recipe_file=_RECIPE_FILE, camera=config.camera, info=info,
        shard_size=shard_size, progress=progress,
    )  # fmt: skip
