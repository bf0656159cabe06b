"""The native vector version of `handsearch/HierarchicalPose-v0`: all copies stepped as arrays."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from handsearch._resources import check_fits, single_thread
from handsearch.data.sources import load_frames
from handsearch.energy import SilverEnergy
from handsearch.envs._checks import (
    DEFAULT_FRAMES,
    as_actions,
    check_center,
    check_frame_indices,
    check_int,
    check_reset_mask,
    check_reset_options,
    resolve_regressor,
)
from handsearch.envs.hierarchical_pose import (
    _LAYER_IDS,
    SAMPLE_BYTES,
    WIDTH,
    FrameCache,
    action_space,
    answer_joints,
    check_options,
    make_proposer,
    observation_space,
    render_rgb,
    search_answers,
)
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.localize.centers import CenterSource
from handsearch.names import DEFAULT_CENTER
from handsearch.regressors.base import Regressor
from handsearch.rl.actions import RESIDUAL_SIGMAS, proposal_spread

__all__ = ["HierarchicalPoseVectorEnv"]

#: About the bytes of one copy's state and observation besides its proposals.
COPY_BYTES = 2**15


class HierarchicalPoseVectorEnv(VectorEnv):
    """
    ## Description

    ``num_envs`` copies of :class:`~handsearch.envs.HierarchicalPoseEnv` in one
    object, stepped as arrays, as Gymnasium's ``CartPoleVectorEnv`` is for CartPole:
    one proposal draw per step for all copies at a layer (``regressor.propose`` on a
    batch of their frames with one chain each; for the forest, one call of the
    forest's serial sampling kernel), the crop-to-mm conversion and the errors of
    all copies at once, and per-frame crops, energies and layer-0 proposals computed
    once and shared by every copy. The silver and golden energies are one frame's
    each, so they are called once per copy. Reached with

    ``gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=8)`` (the default
    ``vectorization_mode`` is ``"vector_entry_point"``; ``"sync"`` and ``"async"``
    wrap single environments instead). For ``"async"`` pass
    ``vector_kwargs={"context": "forkserver"}`` (or ``"spawn"``) once the process
    has run any energy or regressor: Numba's GNU OpenMP threads do not survive a
    ``fork``, and a forked copy stops with "fork() called from a process already
    using GNU OpenMP".

    Each copy sees what a single environment would, with the same rewards, energies
    and errors for the same frame and actions; only the random numbers differ: all
    copies draw their frames and proposal samples from the one generator
    ``self.np_random`` (``reset(seed=s)`` seeds it), not one generator per copy.

    ## Action Space

    ``Box(-1, 1, (num_envs, 18), float32)``: one row per copy, as the single
    environment's action (the layer's joints in normalised crop uvd, padded to 18).

    ## Observation Space

    The single environment's ``Dict`` with every entry batched along a first axis of
    ``num_envs``: ``depth (n, 64, 64)``, ``pose (n, 21, 3)``, ``fixed (n, 21)``,
    ``layer (n,)`` (a ``MultiDiscrete``), ``proposals (n, M, 18)``, ``proposal_mean``
    and ``proposal_std`` ``(n, 18)``.

    ## Rewards

    As the single environment's, per copy; ``(num_envs,)`` float64.

    ## Starting State

    Every copy on a frame drawn from ``self.np_random``, nothing fixed, layer 0.
    ``reset(options={"reset_mask": mask})`` resets only the copies where the
    boolean ``mask (num_envs,)`` is True (as ``SyncVectorEnv`` does).

    ## Episode End

    Per copy, as the single environment under ``gym.make``:

    1. Termination: after the fourth step.
    2. Truncation: only after ``max_episode_steps`` steps when one is given (the id
       registers none, so ``make_vec`` passes none: an episode ends for one reason,
       as the single environment's).

    Autoreset: ``AutoresetMode.NEXT_STEP``. The step after a copy's episode ended
    ignores its action, starts its next episode and returns the first observation,
    with reward 0 and neither terminated nor truncated.

    ## Arguments

    ``num_envs`` (>= 1) and ``max_episode_steps`` (None: no limit), then the single
    environment's ``data`` or ``split``, ``frames``, ``regressor`` (a name, a model file
    or a ``Regressor``), ``samples``, ``reward``, ``action`` (and ``search_samples``),
    ``reward_scale``,
    ``render_mode``
    (``rgb_array``: ``render()`` returns one image per copy) and ``center``, checked as
    there.
    ``reset`` takes two options, ``reset_mask`` and ``frame`` (one frame index per copy
    reset, instead of drawn ones: evaluation on fixed frames); other keys are refused.

    ``info`` follows Gymnasium's vector convention, each key with a boolean mask
    ``_key`` of the copies that have it: ``layer``, ``silver`` and ``joint_error_mm``
    for the copies that took a step (``joint_error_mm`` is ``(num_envs, 21)``, NaN
    at the joints not fixed yet, instead of the single environment's list of the
    fixed ones), ``golden`` for the copies that terminated, ``frame`` for the copies
    that started an episode (at ``reset`` and at an autoreset).

    ## Examples

    >>> import gymnasium as gym
    >>> import handsearch.envs
    >>> envs = gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=8)
    >>> obs, info = envs.reset(seed=123)
    >>> obs, rewards, terminated, truncated, info = envs.step(obs["proposals"][:, 0])
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 4,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        data: str | None = None,
        frames: int | None = None,
        regressor: str | os.PathLike[str] | Regressor = "forest",
        samples: int = 16,
        reward: str | Mapping[str, float] = "silver",
        reward_scale: float = 0.01,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        center: str | os.PathLike[str] | CenterSource = DEFAULT_CENTER,
        action: str = "absolute",
        split: str | None = None,
        search_samples: int = 16,
    ) -> None:
        n = check_int("num_envs", num_envs)
        if max_episode_steps is not None:
            max_episode_steps = check_int("max_episode_steps", max_episode_steps)
        checked = check_options(data, split, frames, samples, reward, reward_scale, action,
                                render_mode, self.metadata["render_modes"],
                                search_samples)  # fmt: skip
        self.search_samples = checked.search_samples
        data, frames, samples = checked.data, checked.frames, checked.samples
        check_fits("num_envs", n, n * (samples * SAMPLE_BYTES + COPY_BYTES))
        self.num_envs = n
        self.max_episode_steps = max_episode_steps
        self.data, self.action_form, self.weights = data, checked.action, checked.weights
        self.center = check_center(center, data)
        self.regressor = resolve_regressor(regressor)
        self.frames = load_frames(data, frames, default=DEFAULT_FRAMES)
        self.count = len(self.frames)
        self.samples, self.reward_mode, self.reward_scale = samples, reward, checked.reward_scale
        self.render_mode = render_mode
        self._cache = FrameCache(self.frames, self.count, self.center, checked.labels_for)
        self._proposer = make_proposer(self.regressor, self._cache, samples)
        self.single_action_space = action_space(checked.action)
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = observation_space(samples)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._index = np.zeros(n, dtype=np.int64)
        self._pose = np.zeros((n, NUM_JOINTS, 3))
        self._xyz = np.zeros((n, NUM_JOINTS, 3))
        self._errors = np.full((n, NUM_JOINTS), np.nan)
        self._fixed = np.zeros((n, NUM_JOINTS), dtype=np.int8)
        self._layer = np.zeros(n, dtype=np.int64)
        self._steps = np.zeros(n, dtype=np.int64)
        self._proposals = np.zeros((n, samples, WIDTH), dtype=np.float32)
        self._mean = np.zeros((n, WIDTH), dtype=np.float32)  # the proposals' mean and spread
        self._std = np.ones((n, WIDTH), dtype=np.float32)
        self._autoreset = np.zeros(n, dtype=bool)
        self._started = False

    # --- gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = check_reset_options(options, ("reset_mask", "frame"))
        mask = np.ones(self.num_envs, dtype=bool)
        if options.get("reset_mask") is not None:
            mask = check_reset_mask(options["reset_mask"], self.num_envs, self._started)
        frames = check_frame_indices(options.get("frame"), int(mask.sum()), self.count)
        self._begin(mask, frames)
        self._autoreset[mask] = False
        self._started = True
        return self._obs(), {"frame": self._index.copy(), "_frame": mask}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() called before reset()")
        n = self.num_envs
        actions = as_actions(actions, self.action_space.shape, "actions")
        restart = self._autoreset
        active = ~restart
        silver = np.zeros(n)
        gain = np.zeros(n)  # the error reward: reference's mean joint error minus the answer's
        fixed_layer = self._layer.copy()
        for layer in np.unique(self._layer[active]):
            rows = np.flatnonzero(active & (self._layer == layer))
            ids = _LAYER_IDS[layer]
            mean = self._mean[rows]
            energies = [self._cache[self._index[row]].silver for row in rows]
            if self.action_form == "search":  # K candidates per copy, the least silver answers
                joints, silver[rows] = search_answers(actions[rows], mean, self._std[rows], ids,
                                                      energies, self.search_samples,
                                                      self.np_random)  # fmt: skip
            else:
                joints = answer_joints(actions[rows], mean, self._std[rows], len(ids),
                                       self.action_form)  # fmt: skip
                silver[rows] = SilverEnergy.from_crop_frames(energies, joints[:, None], ids)[:, 0]
            self._pose[rows[:, None], ids] = joints
            self._fixed[rows[:, None], ids] = 1
            xyz = self._cache.to_xyz(self._index[rows], joints)
            self._xyz[rows[:, None], ids] = xyz
            truth = self._cache.truth[self._index[rows][:, None], ids]
            errors = np.sqrt(((xyz - truth) ** 2).sum(axis=-1))
            self._errors[rows[:, None], ids] = errors
            if self.weights["error"]:
                reference = mean[:, : 3 * len(ids)].reshape(len(rows), len(ids), 3)
                ref = self._cache.to_xyz(self._index[rows], reference)
                ref_errors = np.sqrt(((ref - truth) ** 2).sum(axis=-1))
                gain[rows] = ref_errors.mean(axis=1) - errors.mean(axis=1)
        self._layer[active] += 1
        self._steps[active] += 1
        terminated = active & (self._layer == 4)
        truncated = np.zeros(n, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = active & (self._steps >= self.max_episode_steps)
        golden = np.zeros(n)
        with single_thread():
            for row in np.flatnonzero(terminated):
                record = self._cache[self._index[row]]
                golden[row] = record.golden(self._xyz[row][None])[0]
        weights = self.weights
        rewards = weights["error"] * gain - weights["silver"] * silver - weights["golden"] * golden
        rewards *= self.reward_scale
        self._propose(active & ~terminated)
        if restart.any():
            self._begin(restart)
        info: dict[str, Any] = {
            "layer": fixed_layer, "_layer": active.copy(),
            "silver": silver, "_silver": active.copy(),
            "golden": golden, "_golden": terminated.copy(),
            "joint_error_mm": self._errors.copy(), "_joint_error_mm": active.copy(),
        }  # fmt: skip
        if restart.any():
            info["frame"], info["_frame"] = self._index.copy(), restart.copy()
        self._autoreset = terminated | truncated
        return self._obs(), rewards, terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array":
            return None
        images = self._cache.images[self._index]
        return tuple(
            render_rgb(images[i], self._pose[i], self._fixed[i], self._proposals[i], int(layer))
            for i, layer in enumerate(self._layer)
        )

    def oracle_actions(self) -> np.ndarray:
        """The actions ``(num_envs, 18)`` that put each copy's current layer on its labels.

        Privileged (it reads the labels): a teacher for imitation in simulation
        (:func:`handsearch.rl.imitate.train_imitation`), never an answer at test time.
        ``absolute``: the labels in normalised crop uvd, clipped to the box; ``residual``:
        their offsets from the proposals' mean in units of ``RESIDUAL_SIGMAS`` × their
        spread, clipped to [-1, 1] (a label more than 3σ away is answered at the bound).
        Coordinates past the layer's joints, and copies whose episode has just ended,
        are 0. The ``search`` form (a distribution, not a point) is refused, as is a copy
        whose frame has no labels, by its frame index.
        """
        if not self._started:
            raise RuntimeError("oracle_actions() called before reset()")
        if self.action_form == "search":
            raise ValueError("oracle_actions: the search form answers with a distribution, "
                             "not a point; use action='absolute' or 'residual'")  # fmt: skip
        out = np.zeros((self.num_envs, WIDTH), dtype=np.float32)
        for layer in np.unique(self._layer[self._layer < len(_LAYER_IDS)]):
            rows = np.flatnonzero(self._layer == layer)
            ids = _LAYER_IDS[layer]
            frames = self._index[rows]
            truth = self._cache.truth[frames[:, None], ids]
            missing = np.isnan(truth).any(axis=(1, 2))
            if missing.any():
                raise ValueError(f"oracle_actions needs labelled frames; frame "
                                 f"{int(frames[missing][0])} has no joints")  # fmt: skip
            uvd = self._cache.to_crop(frames, truth).reshape(len(rows), -1)
            width = uvd.shape[1]
            if self.action_form == "residual":
                scale = RESIDUAL_SIGMAS * self._std[rows, :width]
                uvd = (uvd - self._mean[rows, :width]) / scale
            out[rows, :width] = np.clip(uvd, -1.0, 1.0)
        return out

    # --- helpers ------------------------------------------------------------------------
    def _begin(self, mask: np.ndarray, frames: np.ndarray | None = None) -> None:
        """Start new episodes in the copies of ``mask``: draw frames (or take ``frames``),
        clear, propose layer 0."""
        rows = np.flatnonzero(mask)
        if frames is None:
            frames = self._cache.draw_usable(self.np_random, len(rows))
        self._index[rows] = frames
        self._pose[rows] = 0.0
        self._xyz[rows] = 0.0
        self._errors[rows] = np.nan
        self._fixed[rows] = 0
        self._layer[rows] = 0
        self._steps[rows] = 0
        self._propose(mask)

    def _propose(self, mask: np.ndarray) -> None:
        """New proposal samples for the copies of ``mask``, one call per layer present."""
        for layer in np.unique(self._layer[mask]):
            rows = np.flatnonzero(mask & (self._layer == layer))
            self._proposals[rows] = self._proposer.sample(
                self._index[rows], int(layer), self._pose[rows], self.np_random
            )
            self._mean[rows], self._std[rows] = proposal_spread(self._proposals[rows])

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "depth": self._cache.images[self._index],
            "pose": self._pose.astype(np.float32),
            "fixed": self._fixed.copy(),
            "layer": np.minimum(self._layer, 3),
            "proposals": self._proposals.copy(),
            "proposal_mean": self._mean.copy(),
            "proposal_std": self._std.copy(),
        }
