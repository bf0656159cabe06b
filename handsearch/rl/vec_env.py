"""Stable-Baselines3's ``VecEnv`` over the native vector environments.

SB3 steps a ``VecEnv``; without this adapter it would wrap single environments in a
``DummyVecEnv`` and step them one by one, while
:class:`~handsearch.envs.HierarchicalPoseVectorEnv` steps all copies as arrays (one
proposal draw per layer for all of them). The adapter encodes observations as
:func:`~handsearch.rl.observations.encode_observations` does (what
:class:`~handsearch.envs.wrappers.SB3Observation` gives a single environment), turns a
pick-a-proposal action into the proposal it picks, and resets finished copies in the
same step, as SB3 expects: the last observation of an episode goes into the copy's
``info["terminal_observation"]``, with ``info["joint_error_mm"]`` (mean error of its
final pose, mm) and ``info["golden"]`` beside it. :class:`RefineVecEnv` does the same
for :class:`~handsearch.envs.PoseRefineVectorEnv`, encoding as
:func:`~handsearch.rl.refine_observations.encode_refine`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

try:  # Stable-Baselines3 is the optional ``rl`` extra; the class refuses to start without it
    from stable_baselines3.common.vec_env import VecEnv
except ImportError:  # pragma: no cover - exercised only where SB3 is not installed
    VecEnv = object  # type: ignore[assignment,misc]

from handsearch.rl.observations import encode_observations, observation_space
from handsearch.rl.refine_observations import encode_refine, refine_observation_space

__all__ = ["NativeVecEnv", "RefineVecEnv"]


class NativeVecEnv(VecEnv):
    """All copies of a ``HierarchicalPoseVectorEnv`` as one SB3 ``VecEnv``."""

    #: Whether SB3 should bootstrap a truncated episode's last reward with the critic's
    #: value of its final observation (``info["TimeLimit.truncated"]``).
    bootstrap_truncation = True

    def __init__(self, env: Any, form: str = "image", spread: bool = False,
                 discrete: bool = False) -> None:  # fmt: skip
        samples = int(env.single_observation_space["proposals"].shape[0])
        size = int(env.single_observation_space["depth"].shape[0])
        action_space = spaces.Discrete(samples) if discrete else env.single_action_space
        self._adapt(env, form, observation_space(samples, form, size, bool(spread)), action_space,
                    spread, discrete)  # fmt: skip

    def _adapt(self, env: Any, form: str, obs_space: spaces.Space, action_space: spaces.Space,
               spread: bool = False, discrete: bool = False) -> None:  # fmt: skip
        """Wrap ``env`` with SB3's spaces ``obs_space`` and ``action_space``."""
        if VecEnv is object:
            raise RuntimeError(f"{type(self).__name__} needs Stable-Baselines3: "
                               "pip install 'handsearch[rl]'")  # fmt: skip
        self.env, self.form, self.spread, self.discrete = env, form, bool(spread), discrete
        VecEnv.__init__(self, env.num_envs, obs_space, action_space)
        self._raw: dict[str, np.ndarray] | None = None
        self._actions: np.ndarray | None = None

    # --- the VecEnv interface -----------------------------------------------------------
    def reset(self):
        seed = self._seeds[0]
        obs, _ = self.env.reset(seed=seed)
        self._reset_seeds()
        self._raw = obs
        return self.encode(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._raw is None or self._actions is None:
            raise RuntimeError("step() called before reset()")
        actions = self._actions
        if self.discrete:
            picks = actions.reshape(self.num_envs).astype(np.int64)
            actions = self._raw["proposals"][np.arange(self.num_envs), picks]
        obs, rewards, terminated, truncated, info = self.env.step(actions)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            last = self.encode(obs)
            errors = np.nanmean(info["joint_error_mm"], axis=1)
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = _row(last, i)
                cut = bool(truncated[i] and not terminated[i])
                infos[i]["TimeLimit.truncated"] = cut and self.bootstrap_truncation
                infos[i]["joint_error_mm"] = float(errors[i])
                if info.get("_golden", np.zeros(0, bool))[i]:
                    infos[i]["golden"] = float(info["golden"][i])
            obs, _ = self.env.reset(options={"reset_mask": done})
        self._raw = obs
        return self.encode(obs), rewards.astype(np.float32), done, infos

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.env, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        result = getattr(self.env, method_name)(*args, **kwargs)
        return [result] * len(list(self._get_indices(indices)))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))

    def get_images(self) -> Sequence[np.ndarray | None]:
        images = self.env.render()
        return list(images) if images is not None else [None] * self.num_envs

    # --- helpers ------------------------------------------------------------------------
    def encode(self, obs: dict[str, np.ndarray]) -> Any:
        """The vector env's ``Dict`` observation as the policy reads it (batched)."""
        return encode_observations(obs["depth"], obs["pose"], obs["fixed"], obs["layer"],
                                   obs["proposals"], self.form, self.spread)  # fmt: skip


class RefineVecEnv(NativeVecEnv):
    """All copies of a ``PoseRefineVectorEnv`` as one SB3 ``VecEnv``.

    PoseRefine-v0 truncates after its ``max_steps``, but those steps are the task: the
    step is observed and nothing follows. So the end is terminal for the learner (no
    ``TimeLimit.truncated``): SB3 does not add the critic's value of a final
    observation, a state it never trains on, to the last reward.
    """

    bootstrap_truncation = False

    def __init__(self, env: Any, form: str = "image") -> None:
        single = env.single_observation_space
        params = single.spaces.get("params")
        self.action_form = str(env.unwrapped.mode)  # params, joints, search or parts
        self._bounds = None if params is None else (params.low, params.high)
        self.max_steps = int(env.max_steps)
        size = int(single["depth"].shape[0])
        self._adapt(env, form, refine_observation_space(self.action_form, form, size),
                    env.single_action_space)  # fmt: skip

    def encode(self, obs: dict[str, np.ndarray]) -> Any:
        """The vector env's ``Dict`` observation as the policy reads it (batched)."""
        return encode_refine(obs, self.max_steps, self.form, self._bounds)


def _row(encoded: Any, i: int) -> Any:
    if isinstance(encoded, dict):
        return {key: value[i] for key, value in encoded.items()}
    return encoded[i]
