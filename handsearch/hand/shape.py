"""Hand shape: the rigid palm template, finger bone lengths and joint thickness, in mm.

The hand frame is the frame of the kinematic model before its global rotation:
origin at the wrist, fingers along -y (image-up when the hand is upright in front of
the camera), the palm facing -z (towards the camera), the thumb on the +x side
(a right hand seen palm-on).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from handsearch.hand.skeleton import FINGERS, NUM_JOINTS

__all__ = ["HandShape", "ShapeModel"]

# Default adult right hand (mm), palm template rows: wrist, thumb root, index..pinky MCP.
_PALM = np.array(
    [
        [0.0, 0.0, 0.0],
        [28.0, -22.0, -10.0],
        [22.0, -88.0, 0.0],
        [2.0, -92.0, 0.0],
        [-17.0, -86.0, 0.0],
        [-34.0, -76.0, 0.0],
    ]
)
# Finger segment lengths (root->PIP, PIP->DIP, DIP->TIP) for thumb, index, middle, ring, pinky.
_BONES = np.array(
    [
        [42.0, 32.0, 28.0],
        [42.0, 25.0, 22.0],
        [46.0, 28.0, 24.0],
        [43.0, 27.0, 23.0],
        [34.0, 21.0, 21.0],
    ]
)
# Joint thickness (diameter, mm) in joint order.
_THICKNESS = np.zeros(NUM_JOINTS)
_THICKNESS[0] = 40.0
_THICKNESS[1:6] = [26.0, 20.0, 20.0, 20.0, 18.0]
for _f, (_mcp, _pip, _dip, _tip) in enumerate(FINGERS):
    _THICKNESS[[_pip, _dip, _tip]] = [
        [20.0, 17.0, 15.0],
        [18.0, 16.0, 14.0],
        [18.0, 16.0, 14.0],
        [18.0, 16.0, 14.0],
        [16.0, 14.0, 12.0],
    ][_f]


@dataclass(frozen=True)
class HandShape:
    """A hand's size: palm template ``(6, 3)``, bone lengths ``(5, 3)``, thickness ``(21,)``.

    ``palm`` holds the wrist and the five MCPs in the hand frame; ``bone_lengths[f]``
    the three segments of finger ``f``; ``thickness[j]`` the diameter of joint ``j``
    (the sphere model uses half of it as radius). ``scale`` records the uniform
    scale this shape was made with (1 for the default hand).
    """

    palm: np.ndarray = field(default_factory=lambda: _PALM.copy())
    bone_lengths: np.ndarray = field(default_factory=lambda: _BONES.copy())
    thickness: np.ndarray = field(default_factory=lambda: _THICKNESS.copy())
    scale: float = 1.0

    def __post_init__(self) -> None:
        for name, shape in (("palm", (6, 3)), ("bone_lengths", (5, 3)), ("thickness", (21,))):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"HandShape.{name} must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"HandShape.{name} has non-finite values")
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if np.any(self.bone_lengths <= 0) or np.any(self.thickness <= 0):
            raise ValueError("HandShape bone lengths and thickness must be positive")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"HandShape.scale must be positive, got {self.scale}")
        object.__setattr__(self, "scale", float(self.scale))

    @classmethod
    def default(cls) -> HandShape:
        """The default adult hand."""
        return cls()

    def scaled(self, factor: float) -> HandShape:
        """This shape scaled uniformly by ``factor`` (lengths and thickness)."""
        if not (np.isfinite(factor) and factor > 0):
            raise ValueError(f"scale factor must be positive, got {factor}")
        return HandShape(
            self.palm * factor,
            self.bone_lengths * factor,
            self.thickness * factor,
            self.scale * factor,
        )

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        *,
        scale_range: tuple[float, float] = (0.85, 1.15),
        bone_variation: float = 0.05,
        thickness_variation: float = 0.08,
    ) -> HandShape:
        """A random hand: a global scale, then independent relative variation per bone and joint."""
        rng = np.random.default_rng(rng)
        s = rng.uniform(*scale_range)
        base = cls.default()
        palm = base.palm * s * (1 + bone_variation * rng.uniform(-1, 1, size=(6, 1)))
        bones = base.bone_lengths * s * (1 + bone_variation * rng.uniform(-1, 1, size=(5, 3)))
        thick = base.thickness * s * (1 + thickness_variation * rng.uniform(-1, 1, size=21))
        return cls(palm, bones, thick, s)

    # --- flat record for shard files --------------------------------------------
    def to_vector(self) -> np.ndarray:
        """A flat float32 record ``(55,)``: scale, palm (18), bone lengths (15), thickness (21)."""
        return np.concatenate(
            [[self.scale], self.palm.ravel(), self.bone_lengths.ravel(), self.thickness]
        ).astype(np.float32)

    @classmethod
    def from_vector(cls, vec: np.ndarray) -> HandShape:
        """Inverse of :meth:`to_vector`."""
        vec = np.asarray(vec, dtype=np.float64).reshape(-1)
        if vec.shape != (SHAPE_VECTOR_SIZE,):
            raise ValueError(f"a hand-shape record has {SHAPE_VECTOR_SIZE} values, got {vec.shape}")
        return cls(vec[1:19].reshape(6, 3), vec[19:34].reshape(5, 3), vec[34:55], vec[0])

    def bone_length_vector(self) -> np.ndarray:
        """Length of each of the 20 bones ``(20,)``, bone ``b`` ending at joint ``b + 1``."""
        lengths = np.zeros(NUM_JOINTS - 1)
        lengths[:5] = np.linalg.norm(self.palm[1:] - self.palm[0], axis=1)
        for f, chain in enumerate(FINGERS):
            lengths[np.array(chain[1:]) - 1] = self.bone_lengths[f]
        return lengths


SHAPE_VECTOR_SIZE = 55


@dataclass(frozen=True)
class ShapeModel:
    """A sampler of hand shapes with independent proportions, not one global scale.

    Per hand: a size ``s`` from ``size`` — the palm's length (wrist to MCPs, the hand
    frame's y) relative to the default hand; the palm's width (x) is ``s`` times a factor
    from ``palm_aspect``, so width and length vary separately; each finger's length is
    ``s·(1 ± finger)`` (its own factor) and each bone of it (metacarpal rows of the palm
    included) a further ``1 ± bone``; the thickness of every joint is ``s`` times an
    overall factor from ``thickness`` (slender to stocky hands, also the palm's
    thickness: the thumb root's depth offset) times ``1 ± joint_thickness`` per joint.
    All draws are uniform.

    The defaults are chosen (not measured) to reach from adolescent hands, smaller than
    the default adult hand, to large adult hands, with palm and finger proportions
    varying on their own around the default's. Marginally they give palm lengths
    0.85-1.2 and widths 0.75-1.34 (each metacarpal row a further ±6 %), finger bones
    0.72-1.40 and overall thicknesses 0.72-1.38 of the default hand, the extremes rare.
    ``HandShape.scale`` records ``s``.
    """

    size: tuple[float, float] = (0.85, 1.2)
    palm_aspect: tuple[float, float] = (0.88, 1.12)
    finger: float = 0.10
    bone: float = 0.06
    thickness: tuple[float, float] = (0.85, 1.15)
    joint_thickness: float = 0.06

    def __post_init__(self) -> None:
        for name in ("size", "palm_aspect", "thickness"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(
                    f"ShapeModel.{name} must be a range 0 < low <= high, got {getattr(self, name)}"
                )
            object.__setattr__(self, name, (lo, hi))
        for name in ("finger", "bone", "joint_thickness"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and 0 <= value < 1):
                raise ValueError(f"ShapeModel.{name} must be in [0, 1), got {getattr(self, name)}")
            object.__setattr__(self, name, value)

    def sample(self, rng: np.random.Generator) -> HandShape:
        """One hand shape drawn with ``rng``."""
        s = rng.uniform(*self.size)
        width = s * rng.uniform(*self.palm_aspect)
        thick = s * rng.uniform(*self.thickness)
        finger = s * (1 + self.finger * rng.uniform(-1, 1, size=(5, 1)))
        base = HandShape.default()
        palm = base.palm * np.array([width, s, thick])
        palm[1:] *= 1 + self.bone * rng.uniform(-1, 1, size=(5, 1))
        bones = base.bone_lengths * finger * (1 + self.bone * rng.uniform(-1, 1, size=(5, 3)))
        joints = 1 + self.joint_thickness * rng.uniform(-1, 1, size=NUM_JOINTS)
        return HandShape(palm, bones, base.thickness * thick * joints, s)

    def describe(self) -> dict[str, float | list[float]]:
        """The settings as JSON values (what a data set's recipe records)."""
        return {
            "size": list(self.size),
            "palm_aspect": list(self.palm_aspect),
            "finger": self.finger,
            "bone": self.bone,
            "thickness": list(self.thickness),
            "joint_thickness": self.joint_thickness,
        }
