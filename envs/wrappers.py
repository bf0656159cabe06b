"""Wrappers for `handsearch/HierarchicalPose-v0`: pick-a-proposal actions, and SB3 observations."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from handsearch.rl.observations import FORMS, encode_observations, observation_space

__all__ = ["DiscreteProposals", "SB3Observation"]


def _dict_space(env: gym.Env, keys: tuple[str, ...], wrapper: str) -> spaces.Dict:
    """The env's ``Dict`` observation space, checked to hold ``keys``."""
    space = env.observation_space
    if not isinstance(space, spaces.Dict) or any(k not in space.spaces for k in keys):
        raise ValueError(
            f"{wrapper} needs a Dict observation with keys {', '.join(keys)} "
            f"(HierarchicalPose-v0's), got {space}; apply it before flattening wrappers"
        )
    return space


class DiscreteProposals(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """The action becomes ``Discrete(M)``: pick one of the M proposals of the observation.

    Action ``i`` answers the step with ``obs["proposals"][i]``, the i-th sample of
    the regressor's proposal for the current layer. HSO's ``naive`` optimizer (score
    the M samples by silver energy, keep the argmin) is then one policy among many:
    the one that picks the sample of least silver energy; a policy that always picks
    sample 0 takes the regressor's word without search. ``info["proposal"]`` holds
    the index picked. Apply it to the
    single environment (or through ``gym.make_vec(..., wrappers=[DiscreteProposals])``
    in ``"sync"``/``"async"`` mode), before :class:`SB3Observation`.

    >>> import gymnasium as gym
    >>> import handsearch.envs
    >>> env = DiscreteProposals(gym.make("handsearch/HierarchicalPose-v0"))
    >>> obs, info = env.reset(seed=123)
    >>> obs, reward, terminated, truncated, info = env.step(0)
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ActionWrapper.__init__(self, env)
        proposals = _dict_space(env, ("proposals",), "DiscreteProposals")["proposals"]
        self.action_space = spaces.Discrete(proposals.shape[0])
        self._proposals: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._proposals = obs["proposals"]
        return obs, info

    def step(self, action):
        index = self._index(action)
        obs, reward, terminated, truncated, info = self.env.step(self.action(index))
        self._proposals = obs["proposals"]
        info["proposal"] = index
        return obs, reward, terminated, truncated, info

    def action(self, action: Any) -> np.ndarray:
        """The proposal sample that action ``i`` picks."""
        if self._proposals is None:
            raise RuntimeError("step() called before reset()")
        return self._proposals[self._index(action)]

    def _index(self, action: Any) -> int:
        value = np.asarray(action)
        if value.size != 1 or not np.issubdtype(value.dtype, np.integer):
            raise ValueError(f"action must be one integer proposal index, got {action!r}")
        index = int(value.reshape(()))
        if not 0 <= index < self.action_space.n:
            raise ValueError(f"action must be in 0..{self.action_space.n - 1}, got {index}")
        return index


class SB3Observation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """The ``Dict`` observation in the forms Stable-Baselines3's policies take.

    SB3 accepts images only as ``uint8`` in [0, 255] and other entries of a ``Dict``
    only as flat vectors, so the depth crop is quantised and the rest flattened into
    ``state``: ``pose`` (63 numbers), ``fixed`` (21, 0 or 1), the ``layer`` one-hot
    (4) and the ``proposals`` (M × 18), float32 in [-1, 1].

    | ``form`` | observation | SB3 policy |
    |---|---|---|
    | ``"image"`` (default) | ``Dict(depth, state)`` | ``"MultiInputPolicy"`` |
    | ``"flat"`` | ``Box(-1, 1, (4096 + 88 + 18M,), float32)`` | ``"MlpPolicy"`` |

    ``"image"``: ``depth`` is ``Box(0, 255, (1, 64, 64), uint8)``, channel first,
    and ``state`` ``Box(-1, 1, (88 + 18M,), float32)``; the ``MultiInputPolicy``'s
    ``CombinedExtractor`` runs ``NatureCNN`` (``CnnPolicy``'s extractor) on the
    image and flattens ``state``. ``"flat"``: the depth crop as floats, then
    ``state``, one vector for an MLP. ``spread=True`` appends the proposals' mean and
    standard deviation (36 numbers) to ``state``: what a residual-action policy is
    measured against.

    The depth is quantised as ``round((d + 1) · 127.5)``: background (1) is 255,
    the cube's near face (-1) is 0, a step of 1 mm is about half a grey level for
    the default 250 mm cube. ``CnnPolicy`` alone (an image and nothing else) does
    not fit: the policy also needs the pose and the proposals.

    >>> import gymnasium as gym
    >>> import handsearch.envs
    >>> from stable_baselines3 import PPO  # doctest: +SKIP
    >>> env = SB3Observation(gym.make("handsearch/HierarchicalPose-v0"))
    >>> model = PPO("MultiInputPolicy", env)  # doctest: +SKIP
    """

    FORMS = FORMS

    def __init__(self, env: gym.Env, form: str = "image", spread: bool = False) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, form=form, spread=spread)
        gym.ObservationWrapper.__init__(self, env)
        if form not in self.FORMS:
            raise ValueError(f"unknown form {form!r}; known forms: {', '.join(self.FORMS)}")
        source = _dict_space(env, ("depth", "pose", "fixed", "layer", "proposals"),
                             "SB3Observation")  # fmt: skip
        self.form, self.spread = form, bool(spread)
        samples = int(source["proposals"].shape[0])
        self.observation_space = observation_space(samples, form, source["depth"].shape[0],
                                                   self.spread)  # fmt: skip

    def observation(self, observation: dict[str, Any]) -> Any:
        """One observation encoded as :func:`handsearch.rl.encode_observations` does."""
        encoded = encode_observations(
            np.asarray(observation["depth"])[None], np.asarray(observation["pose"])[None],
            np.asarray(observation["fixed"])[None], int(observation["layer"]),
            np.asarray(observation["proposals"])[None], self.form, self.spread,
        )  # fmt: skip
        if self.form == "flat":
            return encoded[0]
        return {key: value[0] for key, value in encoded.items()}
