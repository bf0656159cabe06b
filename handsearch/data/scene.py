"""What a synthetic frame shows besides the hand: a forearm and a background surface.

Both are options of :class:`~handsearch.data.synthetic.SyntheticConfig` (off by
default) and are drawn per frame from the frame's own generator.

**Forearm** (:class:`ArmModel`). Real depth images of a hand always show a wrist and
part of the forearm. The arm is a chain of spheres (:func:`handsearch.hand.spheres.
forearm_chain`) leaving the wrist joint, labelled
:data:`~handsearch.hand.spheres.FOREARM_LABEL` (not a joint: visibility ignores it).
Per frame it draws

- the visible length, 0-300 mm from the wrist (uniform): from no forearm, as in the
  segmented hands of MSRA and BigHand, to the whole forearm up to the elbow (about
  250-300 mm) as in NYU or egocentric recordings; the arm may leave the image;
- its thickness at the wrist, 0.85-1.0 of the hand's wrist thickness, and its width,
  1.3-1.6 times its thickness (a flattened cross-section: two rows of spheres);
- how it widens towards the elbow: 1.3-1.8 times the wrist's thickness and 1.0-1.25
  times its own thickness in width (rounder) at 250 mm from the wrist, linearly;
- its direction relative to the hand: the natural direction (from the middle MCP
  through the wrist, onwards) turned by a wrist flexion of ±70° (positive: towards
  the palm side) and a radial/ulnar deviation of -20° to +35° (positive: ulnar, the
  little finger's side) — about the range of motion of a wrist. Twist (pronation)
  turns the arm about its own axis and changes nothing but the cross-section's
  orientation, which follows the wrist's.

The chain ends where it comes within 50 mm of the camera's plane (out of any sensor's
range). In the egocentric view the natural direction points down and towards the
camera, so the arm comes in from the image border, as in egocentric recordings.

The arm may hide at most ``max_hidden`` (half) of the hand's pixels: a draw whose arm
passes in front of more of the hand is turned again (flexion and deviation drawn
anew, up to :data:`ARM_REDRAWS` times; failing that, the least hiding of the draws is
kept). Without the limit 11 % of egocentric frames had more than half of the hand
behind the arm, 2 % more than three quarters, down to hands with no joint visible: an
arm crossing the line of sight in front of the hand, its near end a median 105-160 mm
from a head-worn camera, which needs the elbow at the eye, and a frame no data set could label
(third-person: 0.3 %). The ranges and the limit are chosen, not fitted to any data set.

**Background surface** (:class:`BackgroundModel`). A plane behind the hand — a body
or a table — drawn with a probability: 50-400 mm behind the wrist along the viewing
ray, its normal tilted up to ±40° about each image axis from facing the camera, and
covering a fraction 0.3-1.0 of the image on one side of a straight edge in a random
direction. The plane is pushed back, if needed, so that every sphere of the hand lies
at least 10 mm in front of it: the hand's pixels and part labels stay those of the
hand alone (the forearm may pass behind the plane). Its pixels have part label -1
and go through the same sensor model as the hand.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from numbers import Real

import numpy as np
from scipy.spatial.transform import Rotation

from handsearch.camera import Camera
from handsearch.hand.shape import HandShape
from handsearch.hand.spheres import forearm_chain

__all__ = ["ARM_REDRAWS", "ArmDraw", "ArmModel", "BackgroundDraw", "BackgroundModel"]

#: The arm's chain ends where its spheres come nearer than this to the camera plane (mm).
ARM_NEAR_LIMIT_MM = 50.0
#: How often a frame's arm is turned again when it hides more of the hand than allowed.
ARM_REDRAWS = 20


def _check_range(owner: str, name: str, value: object, low: float, high: float) -> tuple:
    try:
        lo, hi = (float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a range (low, high), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and low <= lo <= hi <= high):
        raise ValueError(
            f"{owner}.{name} must be a range with {low:g} <= low <= high <= {high:g}, got {value!r}"
        )
    return (lo, hi)


@dataclass(frozen=True)
class ArmDraw:
    """One frame's forearm: length (mm), thickness and width factors, angles (degrees)."""

    length_mm: float
    wrist_radius: float
    far_radius: float
    wrist_aspect: float
    far_aspect: float
    flexion_deg: float
    deviation_deg: float

    def geometry(
        self, joints: np.ndarray, rotation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit direction, width axis and dorsal axis ``(3,)`` of the arm in the camera frame.

        ``joints`` ``(21, 3)`` mm, ``rotation`` the hand's global rotation ``(3, 3)``
        (hand frame -> camera frame; the hand frame's +z is the back of the hand).
        """
        natural = joints[0] - joints[3]
        natural = natural / np.linalg.norm(natural)
        dorsal = rotation[:, 2] - (rotation[:, 2] @ natural) * natural
        dorsal /= np.linalg.norm(dorsal)
        radial = np.cross(natural, dorsal)  # towards the thumb
        turn = Rotation.from_rotvec(np.deg2rad(self.deviation_deg) * dorsal) * Rotation.from_rotvec(
            -np.deg2rad(self.flexion_deg) * radial
        )
        return turn.apply(natural), turn.apply(radial), turn.apply(dorsal)

    def spheres(
        self, joints: np.ndarray, rotation: np.ndarray, shape: HandShape
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sphere centres ``(S, 3)`` and radii ``(S,)`` of the arm (camera frame, mm)."""
        direction, width, _ = self.geometry(joints, rotation)
        r0 = self.wrist_radius * float(shape.thickness[0]) / 2
        return forearm_chain(
            joints[0],
            direction,
            width,
            self.length_mm,
            radius=(r0, r0 * self.far_radius),
            aspect=(self.wrist_aspect, self.far_aspect),
            min_z_mm=ARM_NEAR_LIMIT_MM,
        )

    def describe(self) -> dict[str, float]:
        """The draw as JSON values (frame metadata)."""
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class ArmModel:
    """Ranges a frame's forearm is drawn from (module docstring; all draws uniform).

    ``length_mm``: visible length from the wrist; ``wrist_radius``: its half-thickness
    at the wrist relative to the hand's wrist sphere; ``far_radius``: the half-thickness
    at ``taper_mm`` relative to the wrist's; ``wrist_aspect``, ``far_aspect``: width /
    thickness there; ``flexion_deg``: wrist flexion (+ towards the palm);
    ``deviation_deg``: radial (-) / ulnar (+) deviation; ``max_hidden``: the largest
    fraction of the hand's pixels the arm may hide (1: no limit; module docstring).
    """

    length_mm: tuple[float, float] = (0.0, 300.0)
    wrist_radius: tuple[float, float] = (0.85, 1.0)
    far_radius: tuple[float, float] = (1.3, 1.8)
    wrist_aspect: tuple[float, float] = (1.3, 1.6)
    far_aspect: tuple[float, float] = (1.0, 1.25)
    flexion_deg: tuple[float, float] = (-70.0, 70.0)
    deviation_deg: tuple[float, float] = (-20.0, 35.0)
    max_hidden: float = 0.5

    def __post_init__(self) -> None:
        hidden = self.max_hidden
        if isinstance(hidden, bool) or not (isinstance(hidden, Real) and 0.0 <= hidden <= 1.0):
            raise ValueError(f"ArmModel.max_hidden must be a fraction in [0, 1], got {hidden!r}")
        object.__setattr__(self, "max_hidden", float(hidden))
        limits = {
            "length_mm": (0.0, 1000.0),
            "wrist_radius": (0.1, 5.0),
            "far_radius": (0.1, 5.0),
            "wrist_aspect": (1.0, 5.0),
            "far_aspect": (1.0, 5.0),
            "flexion_deg": (-90.0, 90.0),
            "deviation_deg": (-90.0, 90.0),
        }
        for name, (low, high) in limits.items():
            value = _check_range("ArmModel", name, getattr(self, name), low, high)
            object.__setattr__(self, name, value)

    def sample(self, rng: np.random.Generator) -> ArmDraw:
        """One frame's forearm drawn with ``rng``."""
        return ArmDraw(
            length_mm=float(rng.uniform(*self.length_mm)),
            wrist_radius=float(rng.uniform(*self.wrist_radius)),
            far_radius=float(rng.uniform(*self.far_radius)),
            wrist_aspect=float(rng.uniform(*self.wrist_aspect)),
            far_aspect=float(rng.uniform(*self.far_aspect)),
            flexion_deg=float(rng.uniform(*self.flexion_deg)),
            deviation_deg=float(rng.uniform(*self.deviation_deg)),
        )

    def turned(self, draw: ArmDraw, rng: np.random.Generator) -> ArmDraw:
        """``draw`` with its flexion and deviation drawn again (length and shape kept)."""
        return replace(draw, flexion_deg=float(rng.uniform(*self.flexion_deg)),
                       deviation_deg=float(rng.uniform(*self.deviation_deg)))  # fmt: skip

    def describe(self) -> dict[str, list[float] | float]:
        """The ranges as JSON values (what a data set's recipe records); ``max_hidden``
        only when it limits (at 1 the recipe is the one written before the limit existed,
        so those directories still resume)."""
        ranges = {k: v if isinstance(v, float) else list(v) for k, v in asdict(self).items()}
        if self.max_hidden >= 1.0:
            del ranges["max_hidden"]
        return ranges


@dataclass(frozen=True)
class BackgroundDraw:
    """One frame's background plane: a point on it, its unit normal (towards the camera),
    the direction of its image edge (radians) and the fraction of the image it covers."""

    point: np.ndarray
    normal: np.ndarray
    edge_angle: float
    coverage: float
    distance_mm: float

    def render(self, camera: Camera, max_depth_mm: float) -> np.ndarray:
        """Depth ``(H, W)`` float32 mm of the plane (0 where it is not, or beyond range)."""
        a = (np.arange(camera.width) - camera.cx) / camera.fx
        b = (np.arange(camera.height) - camera.cy) / camera.fy
        nx, ny, nz = self.normal
        facing = nx * a[None, :] + ny * b[:, None] + nz  # n·r of every pixel's ray
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(facing < 0, (self.normal @ self.point) / facing, 0.0)
        u = np.arange(camera.width) - camera.cx
        v = np.arange(camera.height) - camera.cy
        along = math.cos(self.edge_angle) * u[None, :] + math.sin(self.edge_angle) * v[:, None]
        covered = along >= np.quantile(along, 1.0 - self.coverage)
        ok = covered & (z > 0) & (z <= max_depth_mm)
        return np.where(ok, z, 0.0).astype(np.float32)

    def describe(self) -> dict[str, float | list[float]]:
        """The draw as JSON values (frame metadata)."""
        return {
            "distance_mm": float(self.distance_mm),
            "normal": [float(v) for v in self.normal],
            "coverage": float(self.coverage),
        }


@dataclass(frozen=True)
class BackgroundModel:
    """Ranges a frame's background plane is drawn from (module docstring).

    ``probability``: the fraction of frames with a plane; ``distance_mm``: how far
    behind the wrist along its viewing ray; ``tilt_deg``: the largest tilt of the
    normal about each image axis; ``coverage``: the fraction of the image covered;
    ``margin_mm``: the least gap between the hand's spheres and the plane;
    ``max_depth_mm``: the plane is not measured beyond this depth.
    """

    probability: float = 1.0
    distance_mm: tuple[float, float] = (50.0, 400.0)
    tilt_deg: float = 40.0
    coverage: tuple[float, float] = (0.3, 1.0)
    margin_mm: float = 10.0
    max_depth_mm: float = 2000.0

    def __post_init__(self) -> None:
        if not (isinstance(self.probability, (int, float)) and 0 <= self.probability <= 1):
            raise ValueError(
                f"BackgroundModel.probability must be in [0, 1], got {self.probability!r}"
            )
        for name, low, high in (("distance_mm", 0.0, 5000.0), ("coverage", 0.0, 1.0)):
            value = _check_range("BackgroundModel", name, getattr(self, name), low, high)
            object.__setattr__(self, name, value)
        for name, high in (("tilt_deg", 80.0), ("margin_mm", 1000.0), ("max_depth_mm", 1e5)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= high):
                raise ValueError(f"BackgroundModel.{name} must be in [0, {high:g}], got {value!r}")
        object.__setattr__(self, "probability", float(self.probability))

    def sample(
        self,
        rng: np.random.Generator,
        wrist: np.ndarray,
        centers: np.ndarray,
        radii: np.ndarray,
    ) -> BackgroundDraw | None:
        """This frame's plane (or None, with probability ``1 - probability``).

        ``wrist`` ``(3,)`` and the hand's spheres ``centers`` ``(S, 3)``, ``radii``
        ``(S,)`` in the camera frame (mm); the plane lies behind all of them.
        """
        if rng.random() >= self.probability:
            return None
        distance = rng.uniform(*self.distance_mm)
        tilt = np.deg2rad(rng.uniform(-self.tilt_deg, self.tilt_deg, size=2))
        coverage = float(rng.uniform(*self.coverage))
        edge_angle = float(rng.uniform(0.0, 2 * np.pi))
        normal = Rotation.from_euler("xy", tilt).apply([0.0, 0.0, -1.0])
        ray = wrist / np.linalg.norm(wrist)
        point = wrist + distance * ray
        gap = (centers - point) @ normal - radii  # > 0: in front of the plane
        shortfall = self.margin_mm - float(gap.min())
        if shortfall > 0:
            point = point - shortfall * normal
        behind = float(normal @ (point - wrist) / (normal @ ray))
        return BackgroundDraw(point, normal, edge_angle, coverage, behind)

    def describe(self) -> dict[str, float | list[float]]:
        """The settings as JSON values (what a data set's recipe records)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
