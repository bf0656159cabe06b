"""Alternative labels for occluded joints: other poses that render to the same image.

The EgoBigHand augmentation of the thesis (Chapter 3.3) gives an occluded finger
several location labels by borrowing partial poses from other frames and keeping
those whose hand part labels match the original's. On synthetic data the check can
be exact: we know the model, so we re-sample the occluded finger's articulation,
re-render the sphere model and keep the pose only if its image is unchanged.

Which joints. Following Chapter 3.3, for each finger we look, from the PIP towards
the tip, for the first joint that is occluded together with all the joints after it
(the frame's ``visible`` flags, Chapter 3.2). From the PIP: the whole finger is
hidden and its four angles (root flexion, abduction, PIP and DIP flexion; parameters
``6 + 4f .. 9 + 4f``) are drawn again; from the DIP: PIP and DIP flexion; the tip
alone: DIP flexion. The angles are drawn from the same articulation source as the
frame (the built-in sampler or a pose bank), one finger at a time, everything else
kept, so an alternative differs from ``joints`` only at that finger's occluded
joints; the other joints are copied exactly.

"Unchanged". Both poses are rendered without sensor noise. A pixel *changes* when
its part label differs (background included) or, where both poses have the hand,
its depth moves by more than ``depth_tolerance_mm`` (the sensor's quantisation step,
1 mm: a smaller move can vanish in the stored depth). An alternative is kept when at
most ``label_tolerance`` = 0.2 % of the original's hand pixels change, its spheres
lie inside the image (as every synthetic frame's do), and its per-joint visibility,
computed as for the frame (the frame's own missing pixels applied), equals the
frame's. Why 0.2 %: an occluded part may keep up to 1 % of its open-hand pixel count
(the visibility threshold), which is 1 to 4 pixels of the ICVL camera at the
synthetic set's distances, and a re-sampled finger can lose those and show as many
elsewhere; 0.2 % of a hand's 1500 to 6000 pixels is 3 to 12 pixels, the same order,
and far below what the sensor model changes in every frame (2 % of the pixels and
30 % of the silhouette dropped). Exact equality rejects every candidate of a finger
that keeps a few pixels (on 100 ego frames it leaves 87 % of the occluded finger
ends with 10 alternatives, against 98 % at 0.2 %); 72 % of the alternatives kept at
0.2 % change no pixel at all.

Attempts are bounded: at most ``attempts`` candidates per occluded finger (default
20 per wanted alternative), drawn and rendered in batches, and the first ``count``
that pass are kept. All draws come from the ``rng`` given, so the result is fixed by
the frame's seed. Only the image window the finger can reach is rendered, and only
the finger's own spheres per candidate, composited with the rest rendered once; a
test checks that this counts the same changed pixels as full renderings.

Measured on 200 egocentric frames (seed 100, ICVL camera) with 10 alternatives
wanted: 75.5 % of the frames have an occluded finger end (48.5 % a finger occluded
from the PIP on); an occluded finger end gets 9.94 alternatives on average (fingers
occluded from the PIP: 9.87) and 99.0 % of them get all 10 (97.9 %), after 37
candidates on average (at most 200). The tip of an alternative lies 21 mm from the
true tip (median over the first 100 frames; 90th percentile 69 mm). A frame takes
21 ms instead of 6 ms to generate (one renderer thread, on this project's shared
2-core machine).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from handsearch.camera import Camera
from handsearch.data.frame import Frame
from handsearch.hand.kinematics import forward_kinematics, sample_articulations
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import FINGERS, NUM_JOINTS
from handsearch.hand.spheres import build_spheres, sphere_layout
from handsearch.render.poses import hand_inside
from handsearch.render.rasterize import render_spheres
from handsearch.render.visibility import visibility_from_parts

__all__ = [
    "ATTEMPTS_PER_ALTERNATIVE",
    "DEPTH_TOLERANCE_MM",
    "LABEL_TOLERANCE",
    "Alternatives",
    "changed_pixels",
    "occluded_chains",
    "resampled_parameters",
    "sample_alternatives",
]

#: Largest fraction of the original's hand pixels an alternative may change.
LABEL_TOLERANCE = 0.002
#: Largest depth move (mm) of a hand pixel that does not count as a change (1 mm quantisation).
DEPTH_TOLERANCE_MM = 1.0
#: Default bound on the candidates tried per occluded finger, per alternative wanted.
ATTEMPTS_PER_ALTERNATIVE = 20

# Candidates per batch: three per alternative still wanted (about the rate that pass),
# at least this many.
_MIN_BATCH = 8
# Finger angles (offsets in the finger's four parameters: flex, abd, pip, dip) that
# move the joints from each level on: 0 PIP, 1 DIP, 2 TIP.
_DOF_FROM_LEVEL = ((0, 1, 2, 3), (2, 3), (3,))


def occluded_chains(visible: np.ndarray) -> list[tuple[int, int]]:
    """``(finger, level)`` of each finger with an occluded end: ``level`` 0 PIP, 1 DIP, 2 TIP.

    ``level`` is the first joint, from the PIP towards the tip, that is occluded
    together with every joint after it (Chapter 3.3); fingers whose tip is visible
    are left out.
    """
    visible = np.asarray(visible, dtype=bool)
    if visible.shape != (NUM_JOINTS,):
        raise ValueError(f"visible must have shape (21,), got {visible.shape}")
    chains = []
    for f, chain in enumerate(FINGERS):
        ends = chain[1:]  # PIP, DIP, TIP
        for level in range(3):
            if not visible[list(ends[level:])].any():
                chains.append((f, level))
                break
    return chains


def resampled_parameters(finger: int, level: int) -> np.ndarray:
    """Indices into the 26 parameters that move the joints of ``finger`` from ``level`` on."""
    return 6 + 4 * finger + np.array(_DOF_FROM_LEVEL[level])


def changed_pixels(
    depth: np.ndarray,
    parts: np.ndarray,
    ref_depth: np.ndarray,
    ref_parts: np.ndarray,
    depth_tolerance_mm: float = DEPTH_TOLERANCE_MM,
) -> np.ndarray:
    """Pixels ``(P,)`` of renderings ``(P, H, W)`` that differ from a reference ``(H, W)``.

    A pixel differs when its part label does (background -1 included) or, where both
    have the hand, its depth moves by more than ``depth_tolerance_mm``.
    """
    depth, parts = np.asarray(depth), np.asarray(parts)
    if depth.ndim == 2:
        depth, parts = depth[None], parts[None]
    both = (depth > 0) & (ref_depth > 0)
    moved = both & (np.abs(depth - ref_depth) > depth_tolerance_mm)
    return ((parts != ref_parts) | moved).sum(axis=(1, 2))


@dataclass(frozen=True)
class Alternatives:
    """Alternative poses of one frame and how they were found.

    ``joints`` ``(A, 21, 3)`` float32 mm, ``fingers`` ``(A,)`` the finger each one
    re-samples; ``chains`` the occluded ``(finger, level)`` pairs tried, with
    ``found`` and ``attempts`` (candidates rendered) for each.
    """

    joints: np.ndarray
    fingers: np.ndarray
    chains: tuple[tuple[int, int], ...]
    found: tuple[int, ...]
    attempts: tuple[int, ...]


class _FingerRenderer:
    """Renders poses that differ from ``base`` only at ``moved`` joints, in an image window.

    The spheres that do not touch a moved joint are rendered once (``static``); each
    candidate renders only its moved spheres and is composited in front of or behind
    the static image pixel by pixel, nearest wins. That is the full rendering (where
    the nearest sphere wins too) except for exact depth ties, which the full renderer
    gives to the lower sphere index; they have measure zero for sampled angles.
    """

    def __init__(
        self, base: np.ndarray, frame: Frame, moved: list[int], forearm: bool, window: Camera
    ) -> None:
        weights, _, labels = sphere_layout(forearm=forearm)
        self.mask = np.any(weights[:, moved] != 0, axis=1)
        self.labels = labels[self.mask]
        self.frame, self.forearm, self.window = frame, forearm, window
        spheres = build_spheres(base, frame.shape, forearm=forearm)
        static = ~self.mask
        self.static_depth, self.static_parts = render_spheres(
            spheres.centers[:, static], spheres.radii[:, static], labels[static], window
        )
        self.static_depth = self.static_depth[0]
        self.static_parts = self.static_parts[0]

    def __call__(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Whether each pose ``(P, 21, 3)`` lies inside the image, and its window depth, parts."""
        spheres = build_spheres(poses, self.frame.shape, forearm=self.forearm)
        centers = spheres.centers[:, self.mask]
        radii = np.ascontiguousarray(spheres.radii[:, self.mask])
        inside = hand_inside(centers, radii, self.frame.camera)
        depth, parts = render_spheres(centers, radii, self.labels, self.window)
        front = (depth > 0) & ((self.static_depth == 0) | (depth < self.static_depth))
        depth = np.where(front, depth, self.static_depth)
        parts = np.where(front, parts, self.static_parts)
        return inside, depth, parts


def _reach_window(
    base: np.ndarray, frame: Frame, finger: int, level: int
) -> tuple[slice, slice, Camera]:
    """Rows, columns and camera of the image window a re-sampled finger end can reach.

    The moved spheres stay in a ball around the fixed joint before them (radius: the
    remaining bones plus the thickest sphere); pixels outside the ball's projection
    render the same in every candidate, so only the window needs rendering. The bound
    ``|u - u_c| <= fx R sqrt(z² + x²) / (z (z - R))`` holds for every point of the ball.
    """
    camera, shape = frame.camera, frame.shape or HandShape.default()
    x, y, z = base[FINGERS[finger][level]].astype(np.float64)
    reach = shape.bone_lengths[finger, level:].sum() + shape.thickness.max() / 2 + 1.0
    if z <= reach + 1.0:
        return slice(0, camera.height), slice(0, camera.width), camera
    du = camera.fx * reach * np.hypot(z, x) / (z * (z - reach))
    dv = camera.fy * reach * np.hypot(z, y) / (z * (z - reach))
    u, v = camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy
    u0 = int(np.clip(np.floor(u - du) - 1, 0, camera.width - 1))
    u1 = int(np.clip(np.ceil(u + du) + 2, u0 + 1, camera.width))
    v0 = int(np.clip(np.floor(v - dv) - 1, 0, camera.height - 1))
    v1 = int(np.clip(np.ceil(v + dv) + 2, v0 + 1, camera.height))
    window = Camera(camera.fx, camera.fy, camera.cx - u0, camera.cy - v0, u1 - u0, v1 - v0)
    return slice(v0, v1), slice(u0, u1), window


def sample_alternatives(
    frame: Frame,
    count: int,
    rng: np.random.Generator,
    *,
    attempts: int | None = None,
    forearm: bool = False,
    articulations: Callable[[int, np.random.Generator], np.ndarray] | None = None,
    label_tolerance: float = LABEL_TOLERANCE,
    depth_tolerance_mm: float = DEPTH_TOLERANCE_MM,
) -> Alternatives:
    """Up to ``count`` alternative poses per occluded finger of a synthetic frame.

    ``frame`` needs ``joints``, ``visible``, ``params`` and ``shape`` (a synthetic
    frame); ``forearm`` must be what it was rendered with. ``articulations(n, rng)``
    draws ``(n, 20)`` finger angles (default: the built-in sampler); ``attempts`` bounds
    the candidates per occluded finger (default ``20 * count``). See the module
    docstring for what counts as the same image.
    """
    where = frame.meta.get("source", "frame")
    if count < 0:
        raise ValueError(f"number of alternatives must be >= 0, got {count}")
    for key in ("joints", "visible", "params"):
        if getattr(frame, key) is None:
            raise ValueError(
                f"{where}: alternatives need the frame's {key} (synthetic frames have them)"
            )
    attempts = ATTEMPTS_PER_ALTERNATIVE * count if attempts is None else attempts
    if attempts < 0:
        raise ValueError(f"attempts must be >= 0, got {attempts}")
    draw = articulations or sample_articulations
    camera, shape = frame.camera, frame.shape
    base = frame.joints  # float32: the stored labels are what must render the same
    chains = occluded_chains(frame.visible) if count > 0 else []
    kept: list[np.ndarray] = []
    fingers: list[int] = []
    found: list[int] = []
    tried: list[int] = []
    if chains:
        spheres = build_spheres(base, shape, forearm=forearm)
        ref_depth, ref_parts = render_spheres(
            spheres.centers, spheres.radii, spheres.labels, camera
        )
        ref_depth, ref_parts = ref_depth[0], ref_parts[0]
        tolerance = int(np.floor(label_tolerance * np.count_nonzero(ref_parts >= 0)))
        params = frame.params.astype(np.float64)
        # Visibility depends only on each part's count of measured pixels and their mean
        # depth (Chapter 3.2), so it is computed on the frame's measured pixels alone.
        measured = frame.depth > 0
        seen_depth = frame.depth[measured][None, None, :]
        seen_ref = ref_parts[measured]
        pixel = np.full(frame.depth.shape, -1, dtype=np.int64)
        pixel[measured] = np.arange(seen_ref.size)
    for finger, level in chains:
        dof = resampled_parameters(finger, level)
        moved = list(FINGERS[finger][1 + level :])
        rows, cols, window = _reach_window(base, frame, finger, level)
        render = _FingerRenderer(base, frame, moved, forearm, window)
        win_ref_depth, win_ref_parts = ref_depth[rows, cols], ref_parts[rows, cols]
        win_measured = measured[rows, cols]
        win_pixel = pixel[rows, cols][win_measured]
        accepted: list[np.ndarray] = []
        n_tried = 0
        while len(accepted) < count and n_tried < attempts:
            b = min(attempts - n_tried, max(_MIN_BATCH, 3 * (count - len(accepted))))
            n_tried += b
            candidates = np.repeat(params[None], b, axis=0)
            candidates[:, dof] = draw(b, rng)[:, dof - 6]
            poses = np.repeat(base[None], b, axis=0)
            poses[:, moved] = forward_kinematics(candidates, shape)[:, moved]
            ok, depth, parts = render(poses)
            changed = changed_pixels(depth, parts, win_ref_depth, win_ref_parts, depth_tolerance_mm)
            ok &= changed <= tolerance
            if ok.any():
                seen = np.repeat(seen_ref[None], np.count_nonzero(ok), axis=0)
                seen[:, win_pixel] = parts[ok][:, win_measured]
                seen = seen[:, None, :]
                visible = visibility_from_parts(
                    seen, np.broadcast_to(seen_depth, seen.shape), camera, shape
                )
                ok[ok] = np.all(visible == frame.visible, axis=1)
            accepted.extend(poses[ok][: count - len(accepted)])
        kept.extend(accepted)
        fingers.extend([finger] * len(accepted))
        found.append(len(accepted))
        tried.append(n_tried)
    joints = np.array(kept, dtype=np.float32).reshape(-1, NUM_JOINTS, 3)
    return Alternatives(
        joints=joints,
        fingers=np.array(fingers, dtype=np.int64),
        chains=tuple(chains),
        found=tuple(found),
        attempts=tuple(tried),
    )
