"""`handsearch/PoseRefine-v0`: refine a regressor's full-pose estimate against the golden energy."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from handsearch._resources import check_fits, single_thread
from handsearch.camera import Camera, Crop
from handsearch.data.datasets.bighand import BIGHAND_JOINTS  # our 21 joints, identity
from handsearch.data.frame import Frame
from handsearch.data.sources import load_frames
from handsearch.energy import GoldenEnergy
from handsearch.envs._checks import (
    DEFAULT_FRAMES,
    as_actions,
    as_choices,
    check_center,
    check_choice,
    check_data,
    check_frame,
    check_int,
    check_real,
    check_reset_options,
    resolve_regressor,
)
from handsearch.hand.fitting import fit_labels
from handsearch.hand.kinematics import NUM_PARAMS, forward_kinematics, joint_limits
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.localize.centers import CenterSource, DepthCenters
from handsearch.names import DEFAULT_CENTER
from handsearch.regressors.base import Regressor, chained_mean
from handsearch.regressors.inputs import CropBatch
from handsearch.render import render_poses
from handsearch.report.canvas import figure_rgb, new_figure
from handsearch.rl.actions import (
    REFINE_ACTIONS,
    REFINE_PARTS,
    REFINE_REWARDS,
    REFINE_TERMS,
    refine_part_steps,
    refine_search_steps,
    reward_weights,
)
from handsearch.rl.refine_observations import refine_action_space

__all__ = ["ACTION_SPACES", "PoseRefineEnv", "RefineSetup", "RefineSource"]

ACTION_SPACES = REFINE_ACTIONS
CROP_SIZE = 64  # the crop every regressor and energy works in (docs/design.md)
CUBE_MM = 250.0
HALF_CUBE = CUBE_MM / 2


# --- pieces the single and the vector environment share ---------------------------------
#: About the bytes each frame costs the per-frame cache (crops, energy, renderings).
FRAME_BYTES = 2**16
#: Frames prepared together (:meth:`RefineSource.setups`): consecutive indices in fixed
#: blocks, so a frame's start pose does not depend on the frames asked for with it.
SETUP_BLOCK = 8


@dataclass
class RefineSetup:
    """What an episode on one frame needs; computed once per frame and cached.

    ``crop`` and ``image`` the frame's crop and its normalised depth ``(64, 64)``,
    ``camera`` the camera whose image is the crop (for rendering); ``golden`` the
    golden energy with the fitted hand shape ``shape``; ``scale`` the uniform scale of
    the default hand fitted to the estimate; ``params`` ``(26,)`` the fit
    (the starting pose of ``action_space="params"``); ``joints`` ``(21, 3)`` mm the
    regressor's estimate (the start of ``"joints"``); ``truth`` the labelled joints.
    """

    crop: Crop
    image: np.ndarray
    camera: Camera
    golden: GoldenEnergy
    shape: HandShape
    scale: float
    params: np.ndarray
    joints: np.ndarray
    truth: np.ndarray | None


class RefineSource:
    """Frames of a data spec, a regressor, and the cached per-frame starting points.

    The starting point is the regressor's deterministic hierarchical estimate (layer
    by layer the proposal's mean, as ``HSO(regressor, optimizer=None)``), and the
    26-DoF model fitted to it by :func:`handsearch.hand.fitting.fit_labels` on the
    default hand with a fitted uniform scale. Frames are prepared in fixed blocks of
    ``SETUP_BLOCK`` consecutive indices, whichever env asks first: the refined centre
    and the regressor's batch then never depend on which frames were asked for together
    (their float rounding does, and a forest's estimate can jump with it).
    """

    def __init__(
        self,
        data: str,
        frames: int | None,
        regressor: str | os.PathLike[str] | Regressor,
        center: str | os.PathLike[str] | CenterSource = DEFAULT_CENTER,
    ) -> None:
        check_data(data)
        if frames is not None:
            frames = check_int("frames", frames)
            check_fits("frames", frames, frames * FRAME_BYTES)
        self.center = check_center(center, data)
        self.regressor = resolve_regressor(regressor)
        self.frames = load_frames(data, frames, default=DEFAULT_FRAMES)
        self.count = len(self.frames)
        self._cache: dict[int, RefineSetup] = {}

    def setups(self, indices: Sequence[int]) -> list[RefineSetup]:
        """The setup of each frame index; each missing block of frames in one regressor batch."""
        for block in sorted({int(i) // SETUP_BLOCK for i in indices}):
            if block * SETUP_BLOCK in self._cache:  # blocks are prepared whole
                continue
            missing = list(range(block * SETUP_BLOCK, min((block + 1) * SETUP_BLOCK, self.count)))
            frames = [self.frames[i] for i in missing]
            with single_thread():
                for i, setup in zip(missing, self._prepare(frames, missing)):
                    self._cache[i] = setup
        return [self._cache[int(i)] for i in indices]

    def _prepare(self, frames: list[Frame], indices: list[int]) -> list[RefineSetup]:
        centers = None  # the depth-only estimate, inside CropBatch as always
        if type(self.center) is not DepthCenters:
            centers = self.center.centers(frames, indices)
        batch = CropBatch.from_frames(frames, cube_mm=CUBE_MM, size=CROP_SIZE, centers=centers)
        estimates = batch.to_xyz(chained_mean(self.regressor, batch))  # (n, 21, 3) mm
        out = []
        for b, frame in enumerate(frames):
            fit = fit_labels(estimates[b][None], BIGHAND_JOINTS, skeleton=HandShape.default(),
                             warm_start=False)  # fmt: skip
            scale = float(fit.scale[0])
            shape = HandShape.default().scaled(scale)
            crop = batch.crops[b]
            params = fit.params[0].copy()
            params[:3] = Rotation.from_rotvec(params[:3]).as_rotvec()  # norm <= pi
            params[3:6] = np.clip(params[3:6], crop.center - HALF_CUBE, crop.center + HALF_CUBE)
            joints = clip_to_crop(estimates[b], crop)
            out.append(
                RefineSetup(
                    crop=crop,
                    image=batch.images[b].astype(np.float32),
                    camera=crop.crop_camera,
                    golden=GoldenEnergy(frame, crop=crop, shape=shape),
                    shape=shape,
                    scale=scale,
                    params=params,
                    joints=joints,
                    truth=None if frame.joints is None else frame.joints.astype(np.float64),
                )
            )
        return out


def pose_joints(params: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Joints ``(B, 21, 3)`` mm of parameters ``(B, 26)`` on the default hand scaled by ``(B,)``.

    The same as :func:`forward_kinematics` with ``HandShape.default().scaled(s)``
    (every length scales about the wrist), but one call for copies of any scale.
    """
    joints = forward_kinematics(params)
    wrist = params[:, None, 3:6]
    return wrist + np.asarray(scale, dtype=np.float64)[:, None, None] * (joints - wrist)


def param_steps(rotation: float, translation: float, angle: float) -> np.ndarray:
    """The 26 step sizes: rotation (rad) ×3, translation (mm) ×3, finger angles (rad) ×20."""
    return np.r_[np.full(3, rotation), np.full(3, translation), np.full(20, angle)]


def step_params(
    params: np.ndarray, action: np.ndarray, steps: np.ndarray, centers: np.ndarray
) -> np.ndarray:
    """Parameters ``(B, 26)`` after actions ``(B, 26)`` in [-1, 1] scaled by ``steps``.

    The rotation step turns the hand about the camera's x, y, z axes through the wrist
    (composed on the left, so its meaning does not depend on the current rotation);
    the wrist stays in the crop cube around ``centers`` ``(B, 3)``; finger angles stay
    within the joint limits.
    """
    delta = np.clip(action, -1.0, 1.0) * steps
    out = params + delta
    turn = Rotation.from_rotvec(delta[:, :3]) * Rotation.from_rotvec(params[:, :3])
    out[:, :3] = turn.as_rotvec()
    out[:, 3:6] = np.clip(out[:, 3:6], centers - HALF_CUBE, centers + HALF_CUBE)
    lower, upper = joint_limits()
    out[:, 6:] = np.clip(out[:, 6:], lower[6:], upper[6:])
    return out


def clip_to_crop(joints: np.ndarray, crop: Crop) -> np.ndarray:
    """Joints ``(21, 3)`` mm moved to the nearest point inside the crop box."""
    uvd = crop.xyz_to_crop(joints)
    if np.all(np.abs(uvd) <= 1.0):
        return np.asarray(joints, dtype=np.float64)
    return crop.crop_to_xyz(np.clip(uvd, -1.0, 1.0))


def observed_params(params: np.ndarray, crop: Crop) -> np.ndarray:
    """The ``params`` observation: translation relative to the crop centre, float32."""
    out = np.array(params, dtype=np.float64)
    out[3:6] -= crop.center
    return out.astype(np.float32)


def params_space() -> spaces.Box:
    """Bounds of the ``params`` observation."""
    lower, upper = joint_limits()
    low = np.r_[np.full(3, -np.pi), np.full(3, -HALF_CUBE), lower[6:]]
    high = np.r_[np.full(3, np.pi), np.full(3, HALF_CUBE), upper[6:]]
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), (NUM_PARAMS,), np.float32)


def rendered_image(joints: np.ndarray, setup: RefineSetup) -> np.ndarray:
    """The hypothesis ``(21, 3)`` mm rendered in the frame's crop, normalised like the input."""
    depth, _ = render_poses(joints[None], setup.camera, setup.shape)
    return setup.crop.normalize_depth(depth[0])


def mean_error(joints: np.ndarray, setup: RefineSetup, weight: float, index: int) -> float:
    """Mean joint error (mm) of ``joints`` when the ``error`` reward needs it (else NaN).

    A frame without labels is refused when the error reward has a weight.
    """
    if not weight:
        return float("nan")
    if setup.truth is None:
        raise ValueError(f"reward 'error' needs labelled frames; frame {index} has no joints "
                         "(use reward='golden' on unlabelled data)")  # fmt: skip
    return float(np.linalg.norm(joints - setup.truth, axis=-1).mean())


def check_options(
    action_space: Any,
    max_steps: Any,
    reward_scale: Any,
    render_mode: Any,
    search_samples: Any,
    **steps: Any,
) -> tuple[int, float, int, dict[str, float]]:
    """Refuse bad constructor options, naming the option;
    ``(max_steps, reward_scale, search_samples, steps)``."""
    check_choice("action_space", action_space, ACTION_SPACES)
    max_steps = check_int("max_steps", max_steps)
    reward_scale = check_real("reward_scale", reward_scale)
    check_choice("render_mode", render_mode, (None, "rgb_array"))
    search_samples = check_int("search_samples", search_samples, high=100_000)
    steps = {k: check_real(k, v, positive=True) for k, v in steps.items()}
    return max_steps, reward_scale, search_samples, steps


#: The action forms whose step is the least-golden of steps the environment draws.
SEARCHED = ("search", "parts")


def checked_actions(mode: str, actions: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """The actions as the form reads them: part indices for ``parts``, else floats."""
    if mode == "parts":
        return as_choices(actions, shape, len(REFINE_PARTS), name)
    return as_actions(actions, shape, name)


def drawn_steps(
    mode: str, actions: np.ndarray, k: int, part_spread: float, rng: np.random.Generator
) -> np.ndarray:
    """The ``k`` parameter steps ``(B, k, 26)`` a searched form tries for actions ``(B, ...)``."""
    if mode == "search":
        return refine_search_steps(actions, k, rng)
    return refine_part_steps(actions, k, part_spread, rng)


def search_pick(
    candidates: np.ndarray, scale: float, golden: GoldenEnergy
) -> tuple[np.ndarray, np.ndarray, float]:
    """The candidate parameters ``(k, 26)`` whose pose has the least golden energy:
    its parameters, its joints ``(21, 3)`` mm and its energy (the first on ties)."""
    joints = pose_joints(candidates, np.full(len(candidates), scale))
    energies = golden(joints)
    best = int(np.argmin(energies))
    return candidates[best], joints[best], float(energies[best])


def draw(image: np.ndarray, rendered: np.ndarray, joints_crop: np.ndarray) -> np.ndarray:
    """An RGB picture: the observed crop with the pose, beside the rendered hypothesis.

    Drawn on a :class:`matplotlib.figure.Figure` of its own, not through pyplot: no
    backend is chosen and no pyplot figure is left open.
    """
    size = image.shape[0]
    fig = new_figure(figsize=(6, 3), dpi=80)
    axes = fig.subplots(1, 2)
    px = (joints_crop + 1) * size / 2 - 0.5
    for ax, picture, title in zip(axes, (image, rendered), ("observed", "hypothesis")):
        ax.imshow(picture, cmap="gray", vmin=-1, vmax=1)
        ax.scatter(px[:, 0], px[:, 1], s=12, c="yellow")
        ax.set_xlim(-0.5, size - 0.5)
        ax.set_ylim(size - 0.5, -0.5)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    return figure_rgb(fig)


# --- the environment ----------------------------------------------------------------------
def observation_space(action_space: str, max_steps: int) -> spaces.Dict:
    """The observation ``Dict`` of one copy: observed and rendered crops, joints, (params), step."""
    image = spaces.Box(-1.0, 1.0, (CROP_SIZE, CROP_SIZE), np.float32)
    observation = {
        "depth": image,
        "rendered": image,
        "joints": spaces.Box(-1.0, 1.0, (NUM_JOINTS, 3), np.float32),
    }
    if action_space != "joints":
        observation["params"] = params_space()
    observation["step"] = spaces.Discrete(max_steps + 1)
    return spaces.Dict(observation)


class PoseRefineEnv(gym.Env):
    """
    ## Description

    One episode is one depth frame and a fixed number of refinement steps. It starts
    from the regressor's deterministic estimate of the full pose (layer by layer the
    proposal's mean, as HSO without an optimizer), with the 26-DoF hand model fitted
    to it (:func:`handsearch.hand.fitting.fit_labels`, default hand with a fitted
    uniform scale, kept for the episode). Each step moves the pose a bounded amount;
    the golden energy (render the sphere model, compare with the input) says whether
    the move helped. The observation shows the rendered hypothesis next to the
    observed depth, so a policy can see where they disagree.

    ## Action Space

    ``action_space="params"`` (default): ``Box(-1, 1, (26,), float32)``, a step on the
    kinematic parameters (:mod:`handsearch.hand.kinematics` order), each number times
    its step size. Actions outside [-1, 1] are clipped.

    | index | meaning | step size (action 1) |
    |---|---|---|
    | 0-2 | turn about the camera's x, y, z axes through the wrist | ``rotation_step`` rad (0.05) |
    | 3-5 | move the wrist along x, y, z (camera frame) | ``translation_step`` mm (5) |
    | 6-25 | finger angles: flexion, abduction, PIP, DIP per finger | ``angle_step`` rad (0.1) |

    The wrist stays inside the 250 mm crop cube; finger angles stay within the joint
    limits.

    ``action_space="joints"``: ``Box(-1, 1, (63,), float32)``, a free step on the 21
    joint positions (index ``3j + c``: joint ``j``, camera axis ``c`` = x, y, z), each
    times ``joint_step`` mm (5); joints stay inside the crop box. It starts from the
    regressor's joints themselves, and nothing keeps the bones at their lengths.

    ``action_space="search"``: ``Box(-1, 1, (52,), float32)``, a distribution over
    ``params`` steps rather than one step (:func:`handsearch.rl.actions.refine_search_steps`):
    the first 26 numbers are its centre, the last 26 code its spread per parameter,
    ``exp(-2 + 2b)`` of a step for a code ``b``. The environment draws
    ``search_samples`` steps (16): no step, the centre, and the rest around the centre
    (with ``self.np_random``), and takes the one whose pose has the least golden
    energy. So the golden energy never rises; a policy learns where the search should
    look.

    ``action_space="parts"``: ``Discrete(7)``, the part of the hand to refine
    (:data:`handsearch.rl.actions.REFINE_PARTS`: 0 the global rotation, 1 the wrist's
    position, 2-6 thumb, index, middle, ring, pinky). The environment draws
    ``search_samples`` steps of that part's parameters alone (normal, ``part_spread``
    steps wide, 0.6; no step among them) and takes the least-golden one, as above.

    ## Observation Space

    A ``Dict``:

    | key | space | meaning |
    |---|---|---|
    | ``depth`` | ``Box(-1, 1, (64, 64))`` | the normalised observed depth crop (background 1) |
    | ``rendered`` | ``Box(-1, 1, (64, 64))`` | the current hypothesis rendered in the same crop |
    | ``joints`` | ``Box(-1, 1, (21, 3))`` | its joints, normalised crop uvd (clipped to the box) |
    | ``params`` | ``Box(low, high, (26,))`` | its parameters (all forms but ``joints``) |
    | ``step`` | ``Discrete(max_steps + 1)`` | steps taken so far |

    Boxes are float32. ``params`` hold the rotation vector (rad, within ±π), the wrist
    relative to the crop centre (mm, within ±125) and the finger angles (rad, within
    the joint limits).

    ## Rewards

    The decrease of the golden energy (mm) of the hypothesis, previous minus current,
    times ``reward_scale`` (0.01): positive when a step brings the rendered hand
    closer to the observed one. The rewards of an episode sum to the total decrease.
    ``reward="error"`` (privileged: for training in simulation; frames without labels
    are refused) pays the decrease of the mean joint error against the labels instead,
    ``"both"`` the sum, and a mapping weighs the two terms
    (``{"golden": 1.0, "error": 0.5}``).

    ## Starting State

    A frame drawn with ``self.np_random`` from the data (default: the built-in
    synthetic third-person test set, cached on first use), or the one given by
    ``reset(options={"frame": i})``; the pose is the regressor's estimate. The
    estimate and the fit are made once per frame and kept.

    ## Episode End

    1. Termination: none (refinement has no goal state).
    2. Truncation: after ``max_steps`` steps (10), by the environment itself. The id
       is registered without ``max_episode_steps``, so ``gym.make`` adds no
       ``TimeLimit`` that could end an episode for another reason.

    ## Arguments

    ``data`` (a ``--data`` spec, default ``synthetic:third:test``), ``frames`` (how many
    frames of it; default all, up to 200), ``regressor`` (the name of a shipped regressor, default
    ``forest``; a model file, ``.npz`` or ``.pt``; or a ``Regressor`` instance),
    ``action_space`` (``params``, ``joints``, ``search`` or ``parts``), ``search_samples``
    (the steps the search and parts forms try, no step among them; 16),
    ``part_spread`` (the parts form's spread, in steps; 0.6), ``max_steps`` (10), ``reward``
    (``golden``, ``error``, ``both`` or weights), ``reward_scale``
    (finite, 0.01), ``rotation_step`` (rad, 0.05), ``translation_step`` (mm, 5.0),
    ``angle_step`` (rad, 0.1), ``joint_step`` (mm, 5.0; the steps finite and > 0),
    ``render_mode`` (``rgb_array`` or None: the observed crop with the pose beside the
    rendered hypothesis), ``center`` (where each frame's crop goes: ``refined``, the default,
    ``depth``, ``gt`` or a centre file, see :mod:`handsearch.localize`); a wrong one is
    refused with an error naming it. ``reset``
    takes one option, ``frame``; other keys are refused. ``info`` holds ``frame``
    (its index), ``golden`` (the golden energy of the hypothesis, mm) and, for
    analysis only, ``joint_error_mm`` ``(21,)``, the distance of each joint from the
    ground truth (when the frame has labels).

    ## Examples

    >>> import gymnasium as gym
    >>> import handsearch.envs
    >>> env = gym.make("handsearch/PoseRefine-v0")
    >>> obs, info = env.reset(seed=123)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        data: str = "synthetic:third:test",
        frames: int | None = None,
        regressor: str | os.PathLike[str] | Regressor = "forest",
        action_space: str = "params",
        max_steps: int = 10,
        reward_scale: float = 0.01,
        rotation_step: float = 0.05,
        translation_step: float = 5.0,
        angle_step: float = 0.1,
        joint_step: float = 5.0,
        render_mode: str | None = None,
        center: str | os.PathLike[str] | CenterSource = DEFAULT_CENTER,
        reward: str | Mapping[str, float] = "golden",
        search_samples: int = 16,
        part_spread: float = 0.6,
    ) -> None:
        self.weights = reward_weights(reward, REFINE_REWARDS, REFINE_TERMS)
        max_steps, reward_scale, self.search_samples, steps = check_options(
            action_space, max_steps, reward_scale, render_mode, search_samples,
            rotation_step=rotation_step, translation_step=translation_step,
            angle_step=angle_step, joint_step=joint_step, part_spread=part_spread,
        )  # fmt: skip
        self.part_spread = steps["part_spread"]
        self.source = RefineSource(data, frames, regressor, center)
        self.mode, self.max_steps = action_space, max_steps
        self.on_params = action_space != "joints"
        self.reward_scale = reward_scale
        self.steps = param_steps(steps["rotation_step"], steps["translation_step"],
                                 steps["angle_step"])  # fmt: skip
        self.joint_step = steps["joint_step"]
        self.render_mode = render_mode
        self.action_space = refine_action_space(action_space)
        self.observation_space = observation_space(action_space, self.max_steps)
        self._setup: RefineSetup | None = None

    # --- gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        index = check_frame(check_reset_options(options, ("frame",)), self.source.count)
        drawn = int(self.np_random.integers(self.source.count))  # drawn anyway, as it was
        self._index = index = drawn if index is None else index
        self._setup = setup = self.source.setups([index])[0]
        self._params = setup.params.copy()
        self._joints = (
            pose_joints(self._params[None], [setup.scale])[0]
            if self.on_params
            else setup.joints.copy()
        )
        self._step = 0
        with single_thread():
            self._golden = float(setup.golden(self._joints[None])[0])
            self._rendered = rendered_image(self._joints, setup)
        self._error = mean_error(self._joints, setup, self.weights["error"], index)
        return self._obs(), self._info()

    def step(self, action):
        if self._setup is None:
            raise RuntimeError("step() called before reset()")
        if self._step >= self.max_steps:
            raise RuntimeError("step() called after the episode was truncated; call reset()")
        action = checked_actions(self.mode, action, self.action_space.shape, "action")
        setup = self._setup
        center = setup.crop.center[None]
        golden = None
        if self.mode in SEARCHED:
            steps = drawn_steps(self.mode, action[None], self.search_samples, self.part_spread,
                                self.np_random)[0]  # fmt: skip
            candidates = step_params(np.repeat(self._params[None], len(steps), 0), steps,
                                     self.steps, center)  # fmt: skip
            with single_thread():
                self._params, self._joints, golden = search_pick(candidates, setup.scale,
                                                                 setup.golden)  # fmt: skip
        elif self.mode == "params":
            self._params = step_params(self._params[None], action[None], self.steps, center)[0]
            self._joints = pose_joints(self._params[None], [setup.scale])[0]
        else:
            step = np.clip(action, -1.0, 1.0).reshape(NUM_JOINTS, 3) * self.joint_step
            moved = self._joints + step
            self._joints = clip_to_crop(moved, setup.crop)
        self._step += 1
        with single_thread():
            if golden is None:
                golden = float(setup.golden(self._joints[None])[0])
            self._rendered = rendered_image(self._joints, setup)
        error = mean_error(self._joints, setup, self.weights["error"], self._index)
        gain = self.weights["golden"] * (self._golden - golden)
        if self.weights["error"]:
            gain += self.weights["error"] * (self._error - error)
        reward = gain * self.reward_scale
        self._golden, self._error = golden, error
        truncated = self._step >= self.max_steps
        return self._obs(), reward, False, truncated, self._info()

    def render(self):
        if self.render_mode != "rgb_array" or self._setup is None:
            return None
        joints = np.clip(self._setup.crop.xyz_to_crop(self._joints), -1.0, 1.0)
        return draw(self._setup.image, self._rendered, joints)

    # --- helpers ------------------------------------------------------------------------
    def _obs(self) -> dict[str, Any]:
        setup = self._setup
        obs: dict[str, Any] = {
            "depth": setup.image.copy(),
            "rendered": self._rendered.copy(),
            "joints": np.clip(setup.crop.xyz_to_crop(self._joints), -1.0, 1.0).astype(np.float32),
        }
        if self.on_params:
            obs["params"] = observed_params(self._params, setup.crop)
        obs["step"] = self._step
        return obs

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {"frame": self._index, "golden": self._golden}
        if self._setup.truth is not None:
            info["joint_error_mm"] = np.linalg.norm(self._joints - self._setup.truth, axis=1)
        return info
