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

Realism options (off by default; all on in :meth:`SyntheticConfig.realistic`): a
forearm and a background plane (:mod:`handsearch.data.scene`), a hand-shape model
with separate palm, finger and thickness proportions
(:class:`~handsearch.hand.shape.ShapeModel`) and sensor presets imitating real depth
cameras (:mod:`handsearch.data.sensor`), each drawn per frame from the frame's own
generator. With every option off, frames and ``synth.json`` are exactly those of the
generator before the options existed.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.spatial.transform import Rotation

from handsearch.camera import Camera
from handsearch.data.alternatives import (
    ATTEMPTS_PER_ALTERNATIVE,
    LABEL_TOLERANCE,
    sample_alternatives,
)
from handsearch.data.frame import Frame
from handsearch.data.pose_bank import PoseBank, load_bank
from handsearch.data.scene import ARM_REDRAWS, ArmDraw, ArmModel, BackgroundModel
from handsearch.data.sensor import (
    REAL_SENSORS,
    RealisticSensor,
    SensorModel,
    sensor_name,
    sensor_preset,
)
from handsearch.data.shards import SYNTH_RECIPE, ShardDataset, shard_bytes, write_resumable
from handsearch.hand.kinematics import forward_kinematics, sample_articulations
from handsearch.hand.shape import HandShape, ShapeModel
from handsearch.hand.spheres import FOREARM_LABEL, build_spheres
from handsearch.names import VIEWS
from handsearch.render.poses import hand_inside
from handsearch.render.rasterize import render_spheres
from handsearch.render.visibility import visibility_from_parts
from handsearch.scale import Backend

__all__ = [
    "VIEWS",
    "ArmModel",
    "BackgroundModel",
    "RealisticSensor",
    "SensorModel",
    "ShapeModel",
    "SyntheticConfig",
    "generate_frame",
    "generate_frames",
    "synthesis_recipe",
    "synthesize",
    "synthetic_shard",
    "view_rotation",
]

_CUBE_MM = 250.0
_RECIPE_FILE = SYNTH_RECIPE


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

    Realism options (step 1 of issue 13; each off by default, so the default frames are
    those the shipped models were trained on; :meth:`realistic` turns all of them on):

    - ``arm``: an :class:`~handsearch.data.scene.ArmModel` — a forearm of 0-300 mm
      drawn per frame, labelled ``FOREARM_LABEL`` (21); only the hand must lie inside
      the image, the arm may be cut by the border. Not together with ``forearm``
      (the legacy 3-sphere forearm, label 0, which keeps its meaning).
    - ``shape``: a :class:`~handsearch.hand.shape.ShapeModel` — palm length, palm
      width, finger lengths and thickness drawn separately, instead of one global scale
      from ``scale_range`` (which then must keep its default).
    - ``sensor``: a :class:`~handsearch.data.sensor.SensorModel` (or
      :class:`~handsearch.data.sensor.RealisticSensor`), a preset name (``legacy``,
      ``clean``, ``structured-light``, ``time-of-flight``, ``coded-light``), a tuple of
      models or names of which one is drawn per frame, or ``"random"``: one of the three
      real-sensor presets per frame.
    - ``background``: a :class:`~handsearch.data.scene.BackgroundModel` — a plane (a
      body or table) behind the hand in a fraction of the frames, part label -1.

    ``alternatives`` needs the plain scene (no ``arm``, no ``background``): the
    alternative-label check renders the hand alone.
    """

    view: str = "third"
    camera: Camera = field(default_factory=lambda: Camera.preset("icvl"))
    sensor: SensorModel | tuple[SensorModel, ...] | str = field(default_factory=SensorModel)
    scale_range: tuple[float, float] = (0.85, 1.15)
    fill: tuple[float, float] = (0.5, 0.85)
    forearm: bool = False
    poses: PoseBank | None = None
    poses_fraction: float = 1.0
    alternatives: int = 0
    arm: ArmModel | None = None
    shape: ShapeModel | None = None
    background: BackgroundModel | None = None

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
        object.__setattr__(self, "sensor", _sensors(self.sensor))
        for name, kind in (
            ("arm", ArmModel),
            ("shape", ShapeModel),
            ("background", BackgroundModel),
        ):
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise TypeError(
                    f"SyntheticConfig.{name} must be a {kind.__name__} or None, "
                    f"got {type(value).__name__}"
                )
        if self.arm is not None and self.forearm:
            raise ValueError(
                "SyntheticConfig: forearm=True (the legacy 3-sphere forearm) and arm=ArmModel "
                "are two forearm models; choose one"
            )
        if self.shape is not None and tuple(self.scale_range) != (0.85, 1.15):
            raise ValueError(
                "SyntheticConfig: scale_range is the legacy shape draw's; with shape=ShapeModel "
                "set the size range in ShapeModel(size=...)"
            )
        if self.alternatives > 0 and (self.arm is not None or self.background is not None):
            raise ValueError(
                "SyntheticConfig: alternatives need the plain scene (no arm, no background): "
                "the alternative-label check renders the hand alone"
            )

    @classmethod
    def realistic(cls, view: str = "third", **overrides: object) -> SyntheticConfig:
        """Every realism option on: what the default will become with retrained models.

        A forearm of 0-300 mm (:class:`~handsearch.data.scene.ArmModel` defaults), the
        per-bone shape model, a real-sensor preset drawn per frame (``"random"``) and a
        background plane in 30 % of the frames; ``overrides`` replace any field.
        """
        settings: dict[str, object] = {
            "view": view,
            "arm": ArmModel(),
            "shape": ShapeModel(),
            "sensor": "random",
            "background": BackgroundModel(probability=0.3),
        }
        settings.update(overrides)
        return cls(**settings)  # type: ignore[arg-type]

    @property
    def sensors(self) -> tuple[SensorModel, ...]:
        """The sensor models a frame draws from (one: every frame uses it)."""
        return self.sensor if isinstance(self.sensor, tuple) else (self.sensor,)


def _sensors(sensor: object) -> SensorModel | tuple[SensorModel, ...]:
    """A sensor setting as a model, or a tuple of models to draw from per frame."""
    if isinstance(sensor, SensorModel):
        return sensor
    if isinstance(sensor, str):
        if sensor == "random":
            return tuple(sensor_preset(n) for n in REAL_SENSORS)
        return sensor_preset(sensor)
    if isinstance(sensor, (tuple, list)) and sensor:
        models = tuple(
            s if isinstance(s, SensorModel) else sensor_preset(s) if isinstance(s, str) else None
            for s in sensor
        )
        if all(m is not None for m in models):
            return models if len(models) > 1 else models[0]  # type: ignore[return-value]
    raise TypeError(
        "SyntheticConfig.sensor must be a SensorModel, a preset name, 'random' or a non-empty "
        f"tuple of models or names, got {sensor!r}"
    )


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
    """One synthetic frame drawn with ``rng``; the hand lies fully inside the image.

    Draw order: hand shape, articulation, viewpoint, forearm (with ``arm``), distance
    and position, the forearm's turns (only when it hides too much of the hand),
    background plane (with ``background``), sensor (when there are several), sensor
    noise; the options that are off draw nothing, so the default frames do not depend
    on them. ``meta["arm"]["turns"]`` says how often the arm was turned.
    """
    camera = config.camera
    if config.shape is None:
        shape = HandShape.random(rng, scale_range=config.scale_range)
    else:
        shape = config.shape.sample(rng)
    params = np.zeros(26)
    if config.poses is None:
        params[6:] = sample_articulations(1, rng)[0]
    elif config.poses_fraction >= 1.0 or rng.random() < config.poses_fraction:
        params[6:] = config.poses.sample(1, rng)[0]
    else:
        params[6:] = sample_articulations(1, rng)[0]
    rotation = view_rotation(config.view, rng)
    params[:3] = Rotation.from_matrix(rotation).as_rotvec()
    arm = config.arm.sample(rng) if config.arm is not None else None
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
    clean, parts = clean[0], parts[0]
    meta: dict[str, object] = {"view": config.view}
    if arm is not None:
        arm, centers, radii, arm_depth, turns = _place_arm(
            config.arm, arm, joints, rotation, shape, clean, camera, rng
        )
        direction = arm.geometry(joints, rotation)[0]
        reach = (centers - joints[0]) @ direction if radii.size else np.zeros(1)
        meta["arm"] = {
            **arm.describe(),
            "visible_length_mm": float(reach.max()),
            "far_end": [float(c) for c in joints[0] + reach.max() * direction],
            "turns": turns,
        }
        if arm_depth is not None:
            clean, parts = _composite(clean, parts, arm_depth, FOREARM_LABEL)
    if config.background is not None:
        plane = config.background.sample(rng, joints[0], spheres.centers[0], spheres.radii[0])
        if plane is not None:
            plane_depth = plane.render(camera, config.background.max_depth_mm)
            clean, parts = _composite(clean, parts, plane_depth, -1)
            meta["background"] = plane.describe()
    sensors = config.sensors
    sensor = sensors[0] if len(sensors) == 1 else sensors[int(rng.integers(len(sensors)))]
    if config.sensor != SensorModel():
        meta["sensor"] = sensor_name(sensor)
    depth, parts = sensor.apply(clean, parts, rng, camera=camera)
    visible = visibility_from_parts(parts, depth, camera, shape)
    frame = Frame(
        depth=depth,
        camera=camera,
        joints=joints,
        visible=visible,
        parts=parts,
        shape=shape,
        params=params,
        meta=meta,
    )
    if config.alternatives > 0:
        frame.alt_joints = sample_alternatives(
            frame,
            config.alternatives,
            rng,
            forearm=config.forearm,
            articulations=_articulation_source(config),
            depth_tolerance_mm=sensor.quantize_mm,
        ).joints
    return frame


def _place_arm(
    model: ArmModel, arm: ArmDraw, joints: np.ndarray, rotation: np.ndarray,
    shape: HandShape, hand_depth: np.ndarray, camera: Camera, rng: np.random.Generator,
) -> tuple[ArmDraw, np.ndarray, np.ndarray, np.ndarray | None, int]:  # fmt: skip
    """The frame's arm, turned until it hides at most ``model.max_hidden`` of the hand's
    pixels (:mod:`handsearch.data.scene`): the draw, its spheres, its depth (None: no
    sphere) and how many times it was turned. A draw within the limit draws nothing more;
    after :data:`ARM_REDRAWS` turns the least hiding draw is kept."""
    hand = hand_depth > 0
    area = max(int(hand.sum()), 1)
    tried = []
    for turns in range(ARM_REDRAWS + 1):
        centers, radii = arm.spheres(joints, rotation, shape)
        if not radii.size:
            return arm, centers, radii, None, turns
        depth = render_spheres(centers[None], radii[None], np.zeros(radii.size, np.int8),
                               camera)[0][0]  # fmt: skip
        hidden = float((hand & (depth > 0) & (depth < hand_depth)).sum()) / area
        if hidden <= model.max_hidden:
            return arm, centers, radii, depth, turns
        tried.append((hidden, turns, arm, centers, radii, depth))
        if turns < ARM_REDRAWS:
            arm = model.turned(arm, rng)
    _, _, arm, centers, radii, depth = min(tried, key=lambda t: (t[0], t[1]))
    return arm, centers, radii, depth, ARM_REDRAWS


def _composite(
    depth: np.ndarray, parts: np.ndarray, other: np.ndarray, label: int
) -> tuple[np.ndarray, np.ndarray]:
    """``other`` depth (0 = nothing) where it is nearer than ``depth``, with part ``label``."""
    take = (other > 0) & ((depth == 0) | (other < depth))
    return np.where(take, other, depth), np.where(take, label, parts).astype(np.int8)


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


def synthesis_recipe(config: SyntheticConfig, seed: int, shard_size: int = 250) -> dict:
    """What ``synth.json`` records of a synthesis: every setting that changes its frames.

    A setting that is off is absent, so directories written before it existed resume.
    """
    info: dict = {
        "generator": "handsearch synthetic",
        "view": config.view,
        "seed": int(seed),
        "camera": [
            *map(float, config.camera.to_array()),
            config.camera.width,
            config.camera.height,
        ],
        "sensor": _sensor_recipe(config.sensor),
        "scale_range": list(config.scale_range),
        "fill": list(config.fill),
        "forearm": config.forearm,
        "shard_size": shard_size,
    }
    if config.poses is not None:
        info["poses"] = config.poses.describe()
        info["poses_fraction"] = config.poses_fraction
    if config.alternatives > 0:  # absent at 0, so older data set directories still resume
        tolerance = [s.quantize_mm for s in config.sensors]
        info["alternatives"] = {
            "per_occluded_finger": int(config.alternatives),
            "attempts_per_finger": ATTEMPTS_PER_ALTERNATIVE * int(config.alternatives),
            "label_tolerance": LABEL_TOLERANCE,
            "depth_tolerance_mm": tolerance[0] if len(tolerance) == 1 else tolerance,
        }
    # The realism options, each absent when off, so older directories still resume.
    if config.arm is not None:
        info["arm"] = config.arm.describe()
    if config.shape is not None:
        info["shape_model"] = config.shape.describe()
    if config.background is not None:
        info["background"] = config.background.describe()
    return info


def synthetic_shard(config: SyntheticConfig, seed: int, start: int, count: int) -> bytes:
    """The shard bytes of frames ``start .. start + count - 1`` (one task of a backend)."""
    return shard_bytes(list(generate_frames(count, config, seed, start)), f"frames {start}+")


def synthesize(
    out_dir: str | os.PathLike[str],
    frames: int,
    config: SyntheticConfig,
    seed: int = 0,
    *,
    shard_size: int = 250,
    progress: Callable[[int], None] | None = None,
    backend: Backend | None = None,
) -> ShardDataset:
    """Write a synthetic data set of ``frames`` frames as shards in ``out_dir``.

    Resumable: shards already present with the right frame count are kept (the
    settings are recorded in ``synth.json`` and must match). The index
    ``dataset.json`` is written last. ``progress(k)`` is called after each
    ``k`` frames made or found. With a ``backend`` (:mod:`handsearch.scale`) each
    missing shard is one task on its workers and this process writes it: frame *i*
    is drawn from ``default_rng([seed, i])`` wherever it is made, so the shards have
    the same bytes as without one.
    """
    if frames < 1:
        raise ValueError(f"--frames must be >= 1, got {frames}")
    info = synthesis_recipe(config, seed, shard_size)
    return write_resumable(
        out_dir, frames, lambda start, count: generate_frames(count, config, seed, start),
        recipe=info, recipe_file=_RECIPE_FILE, camera=config.camera, info=info,
        shard_size=shard_size, progress=progress, backend=backend,
        make_shard=partial(synthetic_shard, config, seed),
    )  # fmt: skip


def _sensor_recipe(sensor: SensorModel | tuple[SensorModel, ...]) -> object:
    """What the recipe records of the sensor: today's four numbers for a plain SensorModel."""
    if isinstance(sensor, tuple):
        return {"drawn_per_frame": [_sensor_recipe(s) for s in sensor]}
    if type(sensor) is SensorModel:
        return sensor.describe()
    return {"model": type(sensor).__name__, "preset": sensor_name(sensor), **sensor.describe()}
