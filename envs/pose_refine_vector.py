"""The native vector version of `handsearch/PoseRefine-v0`: all copies stepped as arrays."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from handsearch._resources import check_fits, single_thread
from handsearch.envs._checks import (
    check_frame_indices,
    check_int,
    check_reset_mask,
    check_reset_options,
)
from handsearch.envs.pose_refine import (
    CROP_SIZE,
    SEARCHED,
    RefineSetup,
    RefineSource,
    check_options,
    checked_actions,
    clip_to_crop,
    draw,
    drawn_steps,
    mean_error,
    observation_space,
    observed_params,
    param_steps,
    pose_joints,
    rendered_image,
    search_pick,
    step_params,
)
from handsearch.hand.kinematics import NUM_PARAMS
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.localize.centers import CenterSource
from handsearch.names import DEFAULT_CENTER
from handsearch.regressors.base import Regressor
from handsearch.rl.actions import REFINE_REWARDS, REFINE_TERMS, reward_weights
from handsearch.rl.refine_observations import refine_action_space

__all__ = ["PoseRefineVectorEnv"]

#: About the bytes of one copy's state and observation (two crops, joints, parameters).
COPY_BYTES = 2**16


class PoseRefineVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~handsearch.envs.pose_refine.PoseRefineEnv` as arrays.

    Same spaces (batched), rewards and arguments as the single environment; reached
    with ``gym.make_vec("handsearch/PoseRefine-v0", num_envs=8,
    vectorization_mode="vector_entry_point")``. The kinematics of all copies run in
    one batched call per step; the golden energy and the rendering run per copy, as
    each copy has its own frame. The episode length is ``max_steps`` when given, else
    ``max_episode_steps`` (``gym.make_vec`` passes it when asked to; the id registers
    none), else 10; the environment truncates there itself, an episode's one end.
    Arguments are checked as the single environment's, and ``num_envs`` too. ``reset``
    takes two options, as HierarchicalPose-v0's vector env: ``reset_mask`` (a bool array
    ``(num_envs,)``: reset only those copies) and ``frame`` (one frame index per copy
    reset, instead of drawn ones: evaluation on fixed frames); other keys are refused
    by name. Copies reset themselves on the step
    after they end (``AutoresetMode.NEXT_STEP``, as Gymnasium's ``CartPoleVectorEnv``):
    that step ignores their action and returns the first observation of the new
    episode with reward 0. ``info`` holds
    ``frame`` ``(N,)``, ``golden`` ``(N,)`` and ``joint_error_mm`` ``(N, 21)`` (when
    every frame has labels), each with its ``_key`` mask.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 4,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        data: str = "synthetic:third:test",
        frames: int | None = None,
        regressor: str | os.PathLike[str] | Regressor = "forest",
        action_space: str = "params",
        max_steps: int | None = None,
        max_episode_steps: int | None = None,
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
        n = check_int("num_envs", num_envs)
        check_fits("num_envs", n, n * COPY_BYTES)
        name = "max_steps"
        if max_steps is None:
            name, max_steps = "max_episode_steps", max_episode_steps
            if max_steps is None:
                name, max_steps = "max_steps", 10
        check_int(name, max_steps)
        self.weights = reward_weights(reward, REFINE_REWARDS, REFINE_TERMS)
        max_steps, reward_scale, self.search_samples, steps = check_options(
            action_space, max_steps, reward_scale, render_mode, search_samples,
            rotation_step=rotation_step, translation_step=translation_step,
            angle_step=angle_step, joint_step=joint_step, part_spread=part_spread,
        )  # fmt: skip
        self.part_spread = steps["part_spread"]
        self.num_envs = n
        self.source = RefineSource(data, frames, regressor, center)
        self.mode, self.max_steps = action_space, max_steps
        self.on_params = action_space != "joints"
        self.reward_scale = reward_scale
        self.steps = param_steps(steps["rotation_step"], steps["translation_step"],
                                 steps["angle_step"])  # fmt: skip
        self.joint_step = steps["joint_step"]
        self.render_mode = render_mode
        self.single_action_space = refine_action_space(action_space)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = observation_space(action_space, self.max_steps)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n = self.num_envs
        self._setups: list[RefineSetup | None] = [None] * n
        self._index = np.zeros(n, dtype=np.int64)
        self._scale = np.ones(n)
        self._centers = np.zeros((n, 3))
        self._params = np.zeros((n, NUM_PARAMS))
        self._joints = np.zeros((n, NUM_JOINTS, 3))
        self._golden = np.zeros(n)
        self._error = np.full(n, np.nan)  # mean joint error, kept for the error reward
        self._rendered = np.ones((n, CROP_SIZE, CROP_SIZE), dtype=np.float32)
        self._step = np.zeros(n, dtype=np.int64)
        self._prev_done = np.zeros(n, dtype=bool)
        self._started = False

    @property
    def count(self) -> int:
        """How many frames the copies draw their episodes from (``options["frame"]``'s range)."""
        return self.source.count

    # --- gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = check_reset_options(options, ("reset_mask", "frame"))
        mask = np.ones(self.num_envs, dtype=bool)
        if options.get("reset_mask") is not None:
            mask = check_reset_mask(options["reset_mask"], self.num_envs, self._started)
        frames = check_frame_indices(options.get("frame"), int(mask.sum()), self.count)
        self._start(np.flatnonzero(mask), frames)
        self._prev_done[mask] = False
        self._started = True
        return self._obs(), self._info()

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() called before reset()")
        n = self.num_envs
        actions = checked_actions(self.mode, actions, self.action_space.shape, "actions")
        restart = self._prev_done.copy()
        moving = ~restart
        before, error_before = self._golden.copy(), self._error.copy()
        if moving.any():
            self._move(np.flatnonzero(moving), actions[moving])
        reward = np.zeros(n)
        with single_thread():
            for i in np.flatnonzero(moving):
                if self.mode not in SEARCHED:  # a search has its pick's energy already
                    self._golden[i] = self._setups[i].golden(self._joints[i][None])[0]
                self._rendered[i] = rendered_image(self._joints[i], self._setups[i])
                self._error[i] = mean_error(self._joints[i], self._setups[i],
                                            self.weights["error"], int(self._index[i]))  # fmt: skip
        gain = self.weights["golden"] * (before - self._golden)
        if self.weights["error"]:
            gain += self.weights["error"] * (error_before - self._error)
        reward[moving] = gain[moving] * self.reward_scale
        self._step[moving] += 1
        truncated = moving & (self._step >= self.max_steps)
        if restart.any():
            self._start(np.flatnonzero(restart))
        self._prev_done = truncated.copy()
        terminated = np.zeros(n, dtype=bool)
        return self._obs(), reward, terminated, truncated, self._info()

    def render(self):
        if self.render_mode != "rgb_array" or not self._started:
            return None
        out = []
        for i, setup in enumerate(self._setups):
            joints = np.clip(setup.crop.xyz_to_crop(self._joints[i]), -1.0, 1.0)
            out.append(draw(setup.image, self._rendered[i], joints))
        return out

    # --- what-if queries (search baselines) ----------------------------------------------
    def candidate_joints(self, actions: Any) -> np.ndarray:
        """The joints ``(N, K, 21, 3)`` mm each copy would reach with each of ``K``
        candidate actions ``(N, K, D)``, as :meth:`step` would move it; nothing moves.
        In the ``search`` and ``parts`` forms the candidates are parameter steps
        (``D`` = 26), the steps their search draws from."""
        if not self._started:
            raise RuntimeError("candidate_joints() called before reset()")
        actions = np.asarray(actions, dtype=np.float64)
        n = self.num_envs
        width = NUM_PARAMS if self.mode in SEARCHED else self.single_action_space.shape[0]
        if actions.ndim != 3 or actions.shape[0] != n or actions.shape[2] != width:
            raise ValueError(f"candidate actions must have shape ({n}, K, {width}), "
                             f"got {actions.shape}")  # fmt: skip
        if not np.isfinite(actions).all():
            raise ValueError("candidate actions must be finite (NaN or inf found)")
        k = actions.shape[1]
        _, joints = self._reach(np.repeat(np.arange(n), k), actions.reshape(n * k, width))
        return joints.reshape(n, k, NUM_JOINTS, 3)

    def candidate_golden(self, actions: Any) -> np.ndarray:
        """The golden energy ``(N, K)`` of each copy's pose after each candidate action
        (:meth:`candidate_joints`); nothing moves."""
        joints = self.candidate_joints(actions)
        with single_thread():
            return np.stack([setup.golden(j) for setup, j in zip(self._setups, joints)])

    def candidate_errors(self, actions: Any) -> np.ndarray:
        """The mean joint error ``(N, K)`` mm against the labels of each copy's pose after
        each candidate action (privileged: an oracle's view, for references only)."""
        if any(setup.truth is None for setup in self._setups):
            raise ValueError("candidate_errors needs labelled frames; some copy has none")
        truth = np.stack([setup.truth for setup in self._setups])[:, None]
        return np.linalg.norm(self.candidate_joints(actions) - truth, axis=-1).mean(-1)

    # --- helpers ------------------------------------------------------------------------
    def _start(self, which: np.ndarray, frames: np.ndarray | None = None) -> None:
        """New episodes for the copies ``which``: on ``frames``, or frames drawn with
        ``self.np_random``."""
        index = self.np_random.integers(self.count, size=len(which)) if frames is None else frames
        setups = self.source.setups(index)
        for i, k, setup in zip(which, index, setups):
            self._setups[i] = setup
            self._index[i] = k
            self._scale[i] = setup.scale
            self._centers[i] = setup.crop.center
            self._params[i] = setup.params
            if self.mode == "joints":
                self._joints[i] = setup.joints
        if self.on_params:
            self._joints[which] = pose_joints(self._params[which], self._scale[which])
        with single_thread():
            for i in which:
                setup = self._setups[i]
                self._golden[i] = setup.golden(self._joints[i][None])[0]
                self._rendered[i] = rendered_image(self._joints[i], setup)
                self._error[i] = mean_error(self._joints[i], setup, self.weights["error"],
                                            int(self._index[i]))  # fmt: skip
        self._step[which] = 0

    def _move(self, which: np.ndarray, actions: np.ndarray) -> None:
        """Apply the actions ``(k, D)`` to the copies ``which`` (the searched forms: each
        copy's least-golden of its drawn steps, whose energy it keeps)."""
        if self.mode in SEARCHED:
            k = self.search_samples
            steps = drawn_steps(self.mode, actions, k, self.part_spread, self.np_random)
            params = step_params(
                np.repeat(self._params[which], k, 0), steps.reshape(-1, NUM_PARAMS), self.steps,
                np.repeat(self._centers[which], k, 0),
            ).reshape(len(which), k, NUM_PARAMS)  # fmt: skip
            with single_thread():
                for row, i in enumerate(which):
                    setup = self._setups[i]
                    self._params[i], self._joints[i], self._golden[i] = search_pick(
                        params[row], setup.scale, setup.golden
                    )
            return
        params, joints = self._reach(which, actions)
        if params is not None:
            self._params[which] = params
        self._joints[which] = joints

    def _reach(self, rows: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Parameters (``params`` mode; else None) and joints after the actions ``(k, D)``
        from the copies ``rows`` (a copy may repeat), without moving any."""
        if self.on_params:
            params = step_params(self._params[rows], actions, self.steps, self._centers[rows])
            return params, pose_joints(params, self._scale[rows])
        moved = (
            self._joints[rows]
            + np.clip(actions, -1.0, 1.0).reshape(len(rows), NUM_JOINTS, 3) * self.joint_step
        )
        return None, np.stack([clip_to_crop(m, self._setups[i].crop) for i, m in zip(rows, moved)])

    def _obs(self) -> dict[str, np.ndarray]:
        crops = [setup.crop for setup in self._setups]
        joints = np.stack([crop.xyz_to_crop(j) for crop, j in zip(crops, self._joints)])
        obs = {
            "depth": np.stack([setup.image for setup in self._setups]),
            "rendered": self._rendered.copy(),
            "joints": np.clip(joints, -1.0, 1.0).astype(np.float32),
        }
        if self.on_params:
            obs["params"] = np.stack([observed_params(p, c) for p, c in zip(self._params, crops)])
        obs["step"] = self._step.copy()
        return obs

    def _info(self) -> dict[str, Any]:
        n = self.num_envs
        every = np.ones(n, dtype=bool)
        info: dict[str, Any] = {"frame": self._index.copy(), "_frame": every,
                                "golden": self._golden.copy(), "_golden": every}  # fmt: skip
        if all(setup.truth is not None for setup in self._setups):
            truth = np.stack([setup.truth for setup in self._setups])
            info["joint_error_mm"] = np.linalg.norm(self._joints - truth, axis=-1)
            info["_joint_error_mm"] = every.copy()
        return info
