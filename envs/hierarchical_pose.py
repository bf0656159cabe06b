"""`handsearch/HierarchicalPose-v0`: estimate a hand pose layer by layer, as HSO does."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from handsearch.energy import GoldenEnergy, SilverEnergy
from handsearch.hand.skeleton import LAYERS, NUM_JOINTS
from handsearch.regressors.base import Context
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.zoo import load_regressor

__all__ = ["HierarchicalPoseEnv"]

MAX_JOINTS = 6  # layer 0 has 6 joints, layers 1-3 have 5
BOUND = 1.0  # joints live in the crop box: normalised crop coordinates in [-1, 1]
REWARDS = ("silver", "golden", "both")


class HierarchicalPoseEnv(gym.Env):
    """
    ## Description

    One episode is one depth frame; each of the four steps fixes one layer of the
    hand's hierarchy (palm, PIPs, DIPs, tips), as Hierarchical Sampling Optimization
    does. At every step the regressor proposes a distribution over the current
    layer's joints given the joints fixed so far, and the observation carries M
    samples of it; the agent answers with the layer's joints.

    ## Action Space

    ``Box(-1, 1, (18,), float32)``: the current layer's joints in normalised crop
    coordinates (u, v, d per joint, joints in the order of ``LAYERS[layer]``; the crop
    cube spans [-1, 1]). Layers 1-3 have 5 joints: the last 3 numbers are then
    ignored (padding).

    | index | meaning | min | max |
    |---|---|---|---|
    | 3k, 3k+1, 3k+2 | u, v, d of the layer's joint k | -1 | 1 |

    ## Observation Space

    A ``Dict``:

    | key | space | meaning |
    |---|---|---|
    | ``depth`` | ``Box(-1, 1, (64, 64))`` | the normalised depth crop (background 1) |
    | ``pose`` | ``Box(-1, 1, (21, 3))`` | joints fixed so far (0 where not yet) |
    | ``fixed`` | ``MultiBinary(21)`` | which joints are fixed |
    | ``layer`` | ``Discrete(4)`` | the layer to fix now |
    | ``proposals`` | ``Box(-1, 1, (M, 18))`` | M samples of the layer's proposal |

    Boxes are float32 in normalised crop coordinates; proposals are clipped to the
    crop and padded like the action.

    ## Rewards

    ``reward="silver"`` (default): minus the silver energy of the layer's joints (mm)
    times ``reward_scale`` (0.01), every step. ``"golden"``: 0 until the last step, then
    minus the golden energy of the full pose (mm) times ``reward_scale``. ``"both"``:
    the silver reward every step plus the golden one at the end.

    ## Starting State

    A frame drawn with ``self.np_random`` from the data (default: the built-in
    synthetic third-person test set, cached on first use); nothing fixed; layer 0.

    ## Episode End

    1. Termination: after the fourth step (the tips), the pose is complete.
    2. Truncation: none (the episode always has four steps).

    ## Arguments

    ``data`` (a ``--data`` spec, default ``synthetic:third``), ``frames`` (how many
    frames of it, 200), ``regressor`` (name of a shipped regressor, ``forest``),
    ``samples`` (M, 16), ``reward`` (``silver``/``golden``/``both``), ``reward_scale``
    (0.01), ``render_mode`` (``rgb_array`` or None). ``info`` holds the energies and,
    for analysis only, the per-joint error of the fixed joints against the truth (mm).

    ## Examples

    >>> import gymnasium as gym
    >>> import handsearch.envs
    >>> env = gym.make("handsearch/HierarchicalPose-v0")
    >>> obs, info = env.reset(seed=123)
    >>> obs, reward, terminated, truncated, info = env.step(obs["proposals"][0])
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        data: str = "synthetic:third",
        frames: int = 200,
        regressor: str = "forest",
        samples: int = 16,
        reward: str = "silver",
        reward_scale: float = 0.01,
        render_mode: str | None = None,
    ) -> None:
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; known rewards: {', '.join(REWARDS)}")
        if samples < 1:
            raise ValueError(f"samples (M) must be >= 1, got {samples}")
        if frames < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; known: rgb_array")
        from handsearch.search.run import load_frames

        self.frames = load_frames(data, frames)
        self.count = min(frames, len(self.frames))
        self.regressor = load_regressor(regressor)
        self.samples, self.reward_mode, self.reward_scale = samples, reward, float(reward_scale)
        self.render_mode = render_mode
        width = MAX_JOINTS * 3
        self.action_space = spaces.Box(-BOUND, BOUND, (width,), np.float32)
        self.observation_space = spaces.Dict(
            {
                "depth": spaces.Box(-1.0, 1.0, (64, 64), np.float32),
                "pose": spaces.Box(-BOUND, BOUND, (NUM_JOINTS, 3), np.float32),
                "fixed": spaces.MultiBinary(NUM_JOINTS),
                "layer": spaces.Discrete(4),
                "proposals": spaces.Box(-BOUND, BOUND, (samples, width), np.float32),
            }
        )

    # --- gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        index = int(self.np_random.integers(self.count))
        self._frame = self.frames[index]
        self._batch = CropBatch.from_frames([self._frame])
        crop = self._batch.crops[0]
        self._silver = SilverEnergy(self._frame, crop=crop)
        self._golden = GoldenEnergy(self._frame, crop=crop)
        self._pose = np.zeros((NUM_JOINTS, 3))
        self._fixed = np.zeros(NUM_JOINTS, dtype=np.int8)
        self._layer = 0
        self._proposals = self._propose()
        return self._obs(), {"frame": index}

    def step(self, action):
        if self._layer > 3:
            raise RuntimeError("step() called after the episode terminated; call reset()")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {np.shape(action)}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError("action contains NaN or inf")
        ids = list(LAYERS[self._layer])
        joints = np.clip(action[: 3 * len(ids)], -BOUND, BOUND).reshape(len(ids), 3)
        self._pose[ids] = joints
        self._fixed[ids] = 1
        silver = float(self._silver.from_crop(joints[None], ids)[0])
        info: dict[str, Any] = {"layer": self._layer, "silver": silver}
        reward = -silver if self.reward_mode in ("silver", "both") else 0.0
        self._layer += 1
        terminated = self._layer == 4
        if terminated:
            xyz = self._batch.crops[0].crop_to_xyz(self._pose)
            golden = float(self._golden(xyz[None])[0])
            info["golden"] = golden
            if self.reward_mode in ("golden", "both"):
                reward -= golden
        else:
            self._proposals = self._propose()
        fixed = self._fixed.astype(bool)
        xyz = self._batch.crops[0].crop_to_xyz(self._pose[fixed])
        info["joint_error_mm"] = np.linalg.norm(xyz - self._frame.joints[fixed], axis=1)
        return self._obs(), reward * self.reward_scale, terminated, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        size = self._batch.images.shape[1]
        fig, ax = plt.subplots(figsize=(3, 3), dpi=80)
        ax.imshow(self._batch.images[0], cmap="gray", vmin=-1, vmax=1)
        px = (self._pose + 1) * size / 2 - 0.5
        fixed = self._fixed.astype(bool)
        ax.scatter(px[fixed, 0], px[fixed, 1], s=12, c="yellow")
        if self._layer < 4:
            props = self._proposals[:, : 3 * len(LAYERS[self._layer])].reshape(self.samples, -1, 3)
            pp = (props + 1) * size / 2 - 0.5
            ax.scatter(pp[..., 0].ravel(), pp[..., 1].ravel(), s=4, c="cyan", alpha=0.5)
        ax.set_xlim(-0.5, size - 0.5)
        ax.set_ylim(size - 0.5, -0.5)
        ax.axis("off")
        fig.canvas.draw()
        image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plt.close(fig)
        return image

    # --- helpers ------------------------------------------------------------------------
    def _propose(self) -> np.ndarray:
        fixed = self._pose[None, None]
        proposal = self.regressor.propose(self._batch, Context(self._layer, fixed))
        samples = proposal.sample(self.samples, self.np_random)[0, 0]  # (M, 3K)
        out = np.zeros((self.samples, MAX_JOINTS * 3), dtype=np.float32)
        out[:, : samples.shape[1]] = np.clip(samples, -BOUND, BOUND)
        return out

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "depth": self._batch.images[0].astype(np.float32),
            "pose": np.clip(self._pose, -BOUND, BOUND).astype(np.float32),
            "fixed": self._fixed.copy(),
            "layer": min(self._layer, 3),
            "proposals": self._proposals.copy(),
        }
