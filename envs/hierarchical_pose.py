"""`handsearch/HierarchicalPose-v0`: estimate a hand pose layer by layer, as HSO does."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from handsearch._resources import check_fits, single_thread
from handsearch.camera import Crop
from handsearch.data.frame import Frame
from handsearch.data.sources import load_frames
from handsearch.energy import GoldenEnergy, SilverEnergy
from handsearch.envs._checks import (
    DEFAULT_FRAMES,
    as_actions,
    check_center,
    check_choice,
    check_data,
    check_frame,
    check_int,
    check_real,
    check_reset_options,
    resolve_regressor,
)
from handsearch.hand.skeleton import FINGERS, LAYERS, NUM_JOINTS
from handsearch.localize.blob import NoHandError
from handsearch.localize.centers import CenterSource, DepthCenters
from handsearch.names import DEFAULT_CENTER
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.forest import Forest, HierForest, sample_parts_serial
from handsearch.regressors.inputs import CropBatch, in_plane_angle, rotation_2d
from handsearch.regressors.proposals import Proposal
from handsearch.report.canvas import figure_rgb, new_figure
from handsearch.rl.actions import (
    ACTIONS,
    SEARCH_WIDTH,
    proposal_spread,
    residual_to_joints,
    reward_weights,
    search_candidates,
)

__all__ = ["HierarchicalPoseEnv"]

MAX_JOINTS = 6  # layer 0 has 6 joints, layers 1-3 have 5
WIDTH = 3 * MAX_JOINTS  # the action and each proposal: u, v, d of up to 6 joints
BOUND = 1.0  # joints live in the crop box: normalised crop coordinates in [-1, 1]
CROP_SIZE = 64
SPLITS = ("train", "test")
_LAYER_IDS = [list(ids) for ids in LAYERS]


class HierarchicalPoseEnv(gym.Env):
    """
    ## Description

    One episode is one depth frame; each of the four steps fixes one layer of the
    hand's hierarchy (palm, PIPs, DIPs, tips), as Hierarchical Sampling Optimization
    does. At every step the regressor proposes a distribution over the current
    layer's joints given the joints fixed so far, and the observation carries M
    samples of it; the agent answers with the layer's joints.

    Everything that depends only on the frame (its crop, the silver and golden
    energies, the layer-0 proposal) is computed once per frame and kept, so
    episodes on frames seen before cost only the regressor's answer to the agent's
    joints and the energies. A native vector version steps many copies as arrays:
    ``gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=8)``
    (:class:`~handsearch.envs.hierarchical_pose_vector.HierarchicalPoseVectorEnv`).

    ## Action Space

    ``Box(-1, 1, (18,), float32)``. With ``action="absolute"`` (default): the current
    layer's joints in normalised crop coordinates (u, v, d per joint, joints in the
    order of ``LAYERS[layer]``; the crop cube spans [-1, 1]). With
    ``action="residual"``: an offset from the proposal, coordinate ``c`` answered as
    ``proposal_mean[c] + 3 · a[c] · proposal_std[c]`` (so ±1 is ±3σ; a = 0 takes the
    regressor's word; see :mod:`handsearch.rl.actions`). With ``action="search"``,
    ``Box(-1, 1, (36,))``: a search distribution — 18 residual offsets for its centre,
    18 codes for its spread (``e^(-1 + 2b)`` proposal standard deviations per
    coordinate) — from which the environment draws ``search_samples`` candidates
    (16) and answers with the one of least silver energy, as the ``rl`` optimizer
    uses such a policy inside HSO. Layers 1-3 have 5 joints: the last 3 numbers (of
    each half) are then ignored (padding). Values outside [-1, 1] are clipped. The
    pick-one-of-M form is the :class:`~handsearch.envs.wrappers.DiscreteProposals`
    wrapper.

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
    | ``proposal_mean`` | ``Box(-1, 1, (18,))`` | their mean per coordinate |
    | ``proposal_std`` | ``Box(0, 1, (18,))`` | their standard deviation (at least 0.01) |

    Boxes are float32 in normalised crop coordinates; proposals are clipped to the
    crop and padded like the action. After the last step ``layer`` stays 3 and the
    proposals are those of the last layer.

    ## Rewards

    Every term in mm, times ``reward_scale`` (0.01). ``reward="silver"`` (default):
    minus the silver energy of the layer's joints, every step. ``"golden"``: 0 until
    the last step, then minus the golden energy of the full pose. ``"both"``: the
    silver reward every step plus the golden one at the end. ``"error"``
    (privileged: for training in simulation, never at test time; frames without labels
    are refused): how much lower the mean error of the layer's joints against the
    labels is than that of the proposals' mean, every step — the return is the
    improvement over taking the regressor's word. A mapping combines the terms with
    weights: ``reward={"error": 1.0, "silver": 0.1}`` pays
    ``error_decrease − 0.1 · silver`` (see :func:`handsearch.rl.actions.reward_weights`).

    ## Starting State

    A frame drawn with ``self.np_random`` from the first ``frames`` frames of the
    data (default: the built-in synthetic third-person test set, cached on first
    use; ``split="train"``: the built-in training frames, seeded apart from the test
    set so that they never overlap it), or the frame ``options={"frame": i}`` names;
    nothing fixed; layer 0.

    ## Episode End

    1. Termination: after the fourth step (the tips), the pose is complete.
    2. Truncation: none. The id is registered without ``max_episode_steps``, so
       ``gym.make`` adds no ``TimeLimit``: an episode ends for one reason, never
       terminated and truncated at once.

    ## Arguments

    ``data`` (a ``--data`` spec, default ``synthetic:third:test``) or ``split``
    (``train`` or ``test``: the built-in third-person frames), ``frames`` (how many
    frames of it; default all, up to 200), ``action`` (``absolute``, ``residual`` or
    ``search``, with ``search_samples``),
    ``regressor`` (the name of a shipped regressor, default
    ``forest``; a model file written by a regressor's ``save``, ``.npz`` or ``.pt``,
    whose header says its kind; or a :class:`~handsearch.regressors.base.Regressor`
    instance), ``samples`` (M, 16), ``reward`` (``silver``/``golden``/``both``/``error``
    or weights), ``reward_scale`` (finite, 0.01), ``render_mode`` (``rgb_array`` or None),
    ``center``
    (where each frame's crop goes: ``refined``, the default, the shipped centre refiner
    the shipped regressors were trained on; ``depth``, the depth-only estimate; ``gt``,
    the labels' reference point; or a centre file, see :mod:`handsearch.localize`). Each is
    checked, and a wrong one refused with an error that names it. ``info`` holds the
    layer, the energies (``silver`` every step, ``golden`` at the last) and, for
    analysis only, ``joint_error_mm``: the error of the fixed joints against the truth
    (mm, in joint-id order; NaN for frames without labels). ``reset`` reports the
    ``frame``; its only option is ``frame``, and other keys are refused.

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
        data: str | None = None,
        frames: int | None = None,
        regressor: str | os.PathLike[str] | Regressor = "forest",
        samples: int = 16,
        reward: str | Mapping[str, float] = "silver",
        reward_scale: float = 0.01,
        render_mode: str | None = None,
        center: str | os.PathLike[str] | CenterSource = DEFAULT_CENTER,
        action: str = "absolute",
        split: str | None = None,
        search_samples: int = 16,
    ) -> None:
        checked = check_options(data, split, frames, samples, reward, reward_scale, action,
                                render_mode, self.metadata["render_modes"],
                                search_samples)  # fmt: skip
        self.search_samples = checked.search_samples
        data, frames, samples, reward_scale = checked.data, checked.frames, checked.samples, \
            checked.reward_scale  # fmt: skip
        self.data, self.action_form, self.weights = data, checked.action, checked.weights
        self.center = check_center(center, data)
        self.regressor = resolve_regressor(regressor)
        self.frames = load_frames(data, frames, default=DEFAULT_FRAMES)
        self.count = len(self.frames)
        self.samples, self.reward_mode, self.reward_scale = samples, reward, reward_scale
        self.render_mode = render_mode
        self._cache = FrameCache(self.frames, self.count, self.center, checked.labels_for)
        self._proposer = make_proposer(self.regressor, self._cache, samples)
        self.action_space = action_space(self.action_form)
        self.observation_space = observation_space(samples)
        self._layer = 4  # no episode yet: step() before reset() is refused

    # --- gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        index = check_frame(check_reset_options(options, ("frame",)), self.count)
        if index is None:
            index = int(self._cache.draw_usable(self.np_random, 1)[0])
        self._index = index
        self._record = record = self._cache[index]
        self._batch = record.batch
        self._pose = np.zeros((NUM_JOINTS, 3))
        self._xyz = np.zeros((NUM_JOINTS, 3))
        self._errors = np.zeros(NUM_JOINTS)
        self._fixed = np.zeros(NUM_JOINTS, dtype=np.int8)
        self._layer = 0
        self._proposals = self._propose()
        return self._obs(), {"frame": index}

    def step(self, action):
        if self._layer > 3:
            raise RuntimeError("step() called before reset() or after the episode terminated")
        action = as_actions(action, self.action_space.shape)
        record, layer = self._record, self._layer
        ids = _LAYER_IDS[layer]
        mean, std = self._spread
        if self.action_form == "search":  # K candidates of the action's distribution
            joints, silver = search_answer(action, mean, std, ids, record.silver,
                                           self.search_samples, self.np_random)  # fmt: skip
        else:
            joints = answer_joints(action[None], mean[None], std[None], len(ids),
                                   self.action_form)[0]  # fmt: skip
            silver = float(record.silver.from_crop(joints[None], ids)[0])
        self._pose[ids] = joints
        self._fixed[ids] = 1
        xyz = self._cache.to_xyz(self._index, joints)
        self._xyz[ids] = xyz
        self._errors[ids] = np.sqrt(((xyz - record.truth[ids]) ** 2).sum(axis=1))
        info: dict[str, Any] = {"layer": layer, "silver": silver}
        weights = self.weights
        reward = -weights["silver"] * silver
        if weights["error"]:  # against the proposals' mean: the regressor's word
            ref = self._cache.to_xyz(self._index, mean[: 3 * len(ids)].reshape(-1, 3))
            ref_error = np.sqrt(((ref - record.truth[ids]) ** 2).sum(axis=1)).mean()
            reward += weights["error"] * float(ref_error - self._errors[ids].mean())
        self._layer += 1
        terminated = self._layer == 4
        if terminated:
            with single_thread():
                golden = float(record.golden(self._xyz[None])[0])
            info["golden"] = golden
            reward -= weights["golden"] * golden
        else:
            self._proposals = self._propose()
        info["joint_error_mm"] = self._errors[self._fixed.astype(bool)]
        return self._obs(), reward * self.reward_scale, terminated, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return render_rgb(self._batch.images[0], self._pose, self._fixed, self._proposals,
                          self._layer)  # fmt: skip

    # --- helpers ------------------------------------------------------------------------
    def _propose(self) -> np.ndarray:
        """The layer's proposal samples; their mean and spread are kept beside them."""
        index = np.array([self._index])
        drawn = self._proposer.sample(index, self._layer, self._pose[None], self.np_random)[0]
        self._spread = proposal_spread(drawn)
        return drawn

    def _obs(self) -> dict[str, np.ndarray]:
        mean, std = self._spread
        return {
            "depth": self._record.image.copy(),
            "pose": self._pose.astype(np.float32),
            "fixed": self._fixed.copy(),
            "layer": min(self._layer, 3),
            "proposals": self._proposals.copy(),
            "proposal_mean": mean.copy(),
            "proposal_std": std.copy(),
        }


# --- shared with the vector environment -------------------------------------------------
#: About the bytes each proposal sample costs one copy (the proposals of the step, their
#: copy in the observation, the space's bounds, the regressor's float64 samples).
SAMPLE_BYTES = 640
#: About the bytes each frame costs the per-frame cache (its crop, truth and constants).
FRAME_BYTES = 2**15


@dataclass(frozen=True)
class Options:
    """The constructor options of HierarchicalPose-v0 after checking (see :func:`check_options`)."""

    data: str
    frames: int | None
    samples: int
    reward_scale: float
    weights: dict[str, float]  # silver, golden, error
    action: str
    search_samples: int

    @property
    def labels_for(self) -> str | None:
        """What needs labelled frames (the error reward), for :class:`FrameCache`."""
        return "reward 'error'" if self.weights["error"] else None


def check_options(
    data: Any,
    split: Any,
    frames: Any,
    samples: Any,
    reward: Any,
    reward_scale: Any,
    action: Any,
    render_mode: Any,
    render_modes: Sequence[str],
    search_samples: Any = 16,
) -> Options:
    """Refuse bad constructor options, naming the option.

    ``split`` (``train``/``test``) names the built-in third-person frames and excludes
    ``data``; neither gives the test frames. Sizes that cannot fit in memory are
    refused here, before anything is allocated.
    """
    check_choice("split", split, [None, *SPLITS], "known splits")
    if data is not None and split is not None:
        raise ValueError(f"give data or split, not both (data={data!r}, split={split!r})")
    data = check_data(data if data is not None else f"synthetic:third:{split or 'test'}")
    weights = reward_weights(reward)
    check_choice("action", action, ACTIONS, "known action forms")
    samples = check_int("samples", samples)
    check_fits("samples", samples, samples * SAMPLE_BYTES)
    if frames is not None:
        frames = check_int("frames", frames)
        check_fits("frames", frames, frames * FRAME_BYTES)
    reward_scale = check_real("reward_scale", reward_scale)
    check_choice("render_mode", render_mode, [None, *render_modes])
    search_samples = check_int("search_samples", search_samples, high=100_000)
    return Options(data, frames, samples, reward_scale, weights, action, search_samples)


def action_space(form: str) -> spaces.Box:
    """One copy's action space: 18 numbers, or 36 for the ``search`` form."""
    return spaces.Box(-BOUND, BOUND, (SEARCH_WIDTH if form == "search" else WIDTH,), np.float32)


def search_answer(
    action: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray,
    ids: Sequence[int],
    silver: SilverEnergy,
    k: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, float]:
    """The ``search`` form's answer: the least-silver of ``k`` candidates, and its energy."""
    joints, energies = search_answers(action[None], mean[None], std[None], ids, [silver], k, rng)
    return joints[0], float(energies[0])


def search_answers(
    actions: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray,
    ids: Sequence[int],
    silvers: Sequence[SilverEnergy],
    k: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`search_answer` of ``B`` copies at once (row ``b`` on ``silvers[b]``'s frame):
    joints ``(B, K, 3)`` and energies ``(B,)``; the draws are those of ``B`` calls in turn."""
    b, n = len(actions), len(ids)
    drawn = search_candidates(actions, mean, std, k, rng)  # (B, k, 18)
    joints = drawn[:, :, : 3 * n].reshape(b, k, n, 3)
    energies = SilverEnergy.from_crop_frames(silvers, joints, ids)  # (B, k)
    best = np.argmin(energies, axis=1)
    rows = np.arange(b)
    return joints[rows, best], energies[rows, best]


def answer_joints(
    actions: np.ndarray, mean: np.ndarray, std: np.ndarray, joints: int, form: str
) -> np.ndarray:
    """The layer's joints ``(B, K, 3)`` that actions ``(B, 18)`` stand for.

    ``form`` ``absolute``: the actions clipped to the box; ``residual``: offsets from
    the proposals' ``mean`` ``(B, 18)`` in units of their spread ``std``
    (:func:`handsearch.rl.actions.residual_to_joints`).
    """
    if form == "residual":
        answer = residual_to_joints(actions, mean, std)
    else:
        answer = np.clip(actions, -BOUND, BOUND)
    return answer[:, : 3 * joints].reshape(len(actions), joints, 3)


def observation_space(samples: int) -> spaces.Dict:
    """The observation space of one copy (see the table in the class docstring)."""
    return spaces.Dict(
        {
            "depth": spaces.Box(-1.0, 1.0, (CROP_SIZE, CROP_SIZE), np.float32),
            "pose": spaces.Box(-BOUND, BOUND, (NUM_JOINTS, 3), np.float32),
            "fixed": spaces.MultiBinary(NUM_JOINTS),
            "layer": spaces.Discrete(4),
            "proposals": spaces.Box(-BOUND, BOUND, (samples, WIDTH), np.float32),
            "proposal_mean": spaces.Box(-BOUND, BOUND, (WIDTH,), np.float32),
            "proposal_std": spaces.Box(0.0, BOUND, (WIDTH,), np.float32),
        }
    )


def render_rgb(image: np.ndarray, pose: np.ndarray, fixed: np.ndarray, proposals: np.ndarray,
               layer: int) -> np.ndarray:  # fmt: skip
    """An RGB image of the crop with the fixed joints (yellow) and the proposals (cyan).

    Drawn on a :class:`matplotlib.figure.Figure` of its own (Agg canvas), not through
    pyplot: no backend is chosen and no pyplot figure is left open.
    """
    size = image.shape[0]
    fig = new_figure(figsize=(3, 3), dpi=80)
    ax = fig.subplots()
    ax.imshow(image, cmap="gray", vmin=-1, vmax=1)
    px = (pose + 1) * size / 2 - 0.5
    mask = fixed.astype(bool)
    ax.scatter(px[mask, 0], px[mask, 1], s=12, c="yellow")
    if layer < 4:
        props = proposals[:, : 3 * len(LAYERS[layer])].reshape(len(proposals), -1, 3)
        pp = (props + 1) * size / 2 - 0.5
        ax.scatter(pp[..., 0].ravel(), pp[..., 1].ravel(), s=4, c="cyan", alpha=0.5)
    ax.set_xlim(-0.5, size - 0.5)
    ax.set_ylim(size - 0.5, -0.5)
    ax.axis("off")
    return figure_rgb(fig)


@dataclass
class FrameRecord:
    """What an episode on one frame needs, computed once: crop, image, energies, truth."""

    image: np.ndarray  # (64, 64) float32, a view into FrameCache.images
    crop: Crop
    batch: CropBatch  # the one-frame batch a regressor reads
    truth: np.ndarray  # (21, 3) mm, NaN without labels; a view into FrameCache.truth
    silver: SilverEnergy
    golden: GoldenEnergy
    proposals: dict[int, Proposal] = field(default_factory=dict)  # cached by layer


class FrameCache:
    """Per-frame records of the first ``count`` frames, built on first use and kept.

    ``center`` says where each frame's crop goes (None: the depth-only estimate).
    Besides the records it keeps, as arrays over frames, the crop images, the true
    joints and the constants of each crop's ``crop_to_xyz`` (see :meth:`to_xyz`), so that the
    vector environment converts all copies' joints in one go.
    """

    def __init__(
        self,
        frames: Sequence[Frame],
        count: int,
        center: CenterSource | None = None,
        labels_for: str | None = None,
    ) -> None:
        self.frames, self.count = frames, count
        self.center = center
        self.labels_for = labels_for  # what needs labels: a frame without them is refused
        self.images = np.ones((count, CROP_SIZE, CROP_SIZE), dtype=np.float32)
        self.truth = np.full((count, NUM_JOINTS, 3), np.nan)  # mm; NaN without labels
        self._xyz = np.zeros((count, 6))  # a_u, a_v, b_u, b_v, s, c of each crop
        self._records: list[FrameRecord | None] = [None] * count
        #: Frames set aside by :meth:`draw_usable`: no hand found at their centre.
        self.skipped: set[int] = set()

    def __getitem__(self, index: int) -> FrameRecord:
        record = self._records[index]
        if record is None:
            record = self._records[index] = self._build(int(index))
        return record

    def _build(self, index: int) -> FrameRecord:
        frame = self.frames[index]
        if self.labels_for and frame.joints is None:
            raise ValueError(f"{self.labels_for} needs labelled frames; frame {index} has no "
                             "joints (use another reward on unlabelled data)")  # fmt: skip
        centers = None  # the depth-only estimate, inside CropBatch as always
        if self.center is not None and type(self.center) is not DepthCenters:
            centers = self.center.centers([frame], [index])
        one = CropBatch.from_frames([frame], size=CROP_SIZE, centers=centers)
        crop = one.crops[0]
        self.images[index] = one.images[0]
        image = self.images[index]
        if frame.joints is not None:
            self.truth[index] = frame.joints
        at0, at1 = crop.crop_to_xyz(np.zeros(3)), crop.crop_to_xyz(np.ones(3))
        b = at0[:2] / at0[2]
        self._xyz[index] = [*(at1[:2] / at1[2] - b), *b, at1[2] - at0[2], at0[2]]
        return FrameRecord(
            image=image,
            crop=crop,
            batch=CropBatch(self.images[index : index + 1], [crop], one.joints),
            truth=self.truth[index],
            silver=SilverEnergy(frame, crop=crop),
            golden=GoldenEnergy(frame, crop=crop),
        )

    def to_xyz(self, index: int | np.ndarray, uvd_n: np.ndarray) -> np.ndarray:
        """Normalised crop uvd -> camera-frame mm, ``Crop.crop_to_xyz`` of each frame's crop.

        ``index`` is one frame (``uvd_n (..., 3)``) or B frames (``uvd_n (B, K, 3)``).
        For the pinhole camera, crop uvd ``(u, v, d)`` maps to ``x = (a_u·u + b_u)·z``,
        ``y = (a_v·v + b_v)·z``, ``z = s·d + c``; the constants are read off
        :meth:`Crop.crop_to_xyz` itself at two points when the record is built, so
        the convention stays in ``handsearch.camera`` and a call is three array
        operations (for any number of frames) instead of two projections with checks.
        """
        k = self._xyz[index][..., None, :]
        out = np.empty(uvd_n.shape)
        z = uvd_n[..., 2] * k[..., 4] + k[..., 5]
        out[..., :2] = (uvd_n[..., :2] * k[..., 0:2] + k[..., 2:4]) * z[..., None]
        out[..., 2] = z
        return out

    def to_crop(self, index: int | np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """Camera-frame mm -> normalised crop uvd, the inverse of :meth:`to_xyz` (same shapes).

        It puts the labels in the action's units: :meth:`HierarchicalPoseVectorEnv.
        oracle_actions` answers with them.
        """
        k = self._xyz[index][..., None, :]
        xyz = np.asarray(xyz, dtype=np.float64)
        out = np.empty(xyz.shape)
        z = xyz[..., 2]
        out[..., 0] = (xyz[..., 0] / z - k[..., 2]) / k[..., 0]
        out[..., 1] = (xyz[..., 1] / z - k[..., 3]) / k[..., 1]
        out[..., 2] = (z - k[..., 5]) / k[..., 4]
        return out

    def draw_usable(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` frame indices drawn uniformly from those with a hand the crop finds.

        A drawn frame on which the hand centre finds no hand (:class:`NoHandError`: a
        wall, an empty image) is set aside, counted in :attr:`skipped`, and drawn again,
        so that an episode never starts on it; the first draw is the one a set without
        such frames gets, so seeded runs on such sets are unchanged. Frames named by a
        reset's ``frame`` option are not drawn and are still refused by name.
        """
        out = rng.integers(self.count, size=n)
        for k in range(n):
            while not self.usable(int(out[k])):
                if len(self.skipped) >= self.count:
                    raise NoHandError(f"none of the {self.count} frames has a hand the "
                                      "crop finds")  # fmt: skip
                out[k] = rng.integers(self.count)
        return out

    def usable(self, index: int) -> bool:
        """Whether frame ``index`` has a hand the crop finds (its record built, or it is
        set aside in :attr:`skipped`)."""
        if index in self.skipped:
            return False
        try:
            self[index]
        except NoHandError:
            self.skipped.add(index)
            return False
        return True

    def build(self, index: np.ndarray) -> None:
        """Build the records of the frames ``index`` not built yet."""
        for i in index.tolist():
            if self._records[i] is None:
                self._records[i] = self._build(i)

    def batch(self, index: np.ndarray) -> CropBatch:
        """The crops of the given frames (records built first) as one batch."""
        crops = [self[i].crop for i in index]
        return CropBatch(self.images[index], crops)


# --- proposals --------------------------------------------------------------------------
class Proposer:
    """M samples ``(B, M, 18)`` float32 of each copy's proposal, clipped to the crop, padded.

    Goes through ``regressor.propose``: one call for all B copies of a layer, on a
    batch of their frames with one chain each. Proposals that do not depend on the
    joints fixed so far (layer 0, and every layer of a holistic regressor) are
    computed once per frame and kept.
    """

    def __init__(self, regressor: Regressor, cache: FrameCache, samples: int) -> None:
        self.regressor, self.cache, self.samples = regressor, cache, samples

    def sample(
        self, index: np.ndarray, layer: int, pose: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """Samples for the copies on frames ``index (B,)`` with fixed joints ``pose (B, 21, 3)``."""
        out = np.zeros((len(index), self.samples, WIDTH), dtype=np.float32)
        dim = 3 * len(LAYERS[layer])
        if layer == 0 or not self.regressor.hierarchical:
            for row, frame in enumerate(index):
                drawn = self._kept(int(frame), layer).sample(self.samples, rng)[0, 0]
                out[row, :, :dim] = np.clip(drawn, -BOUND, BOUND)
            return out
        proposal = self.regressor.propose(self.cache.batch(index), Context(layer, pose[:, None]))
        out[:, :, :dim] = np.clip(proposal.sample(self.samples, rng)[:, 0], -BOUND, BOUND)
        return out

    def _kept(self, frame: int, layer: int) -> Proposal:
        record = self.cache[frame]
        if layer not in record.proposals:
            fixed = np.zeros((1, 1, NUM_JOINTS, 3))
            record.proposals[layer] = self.regressor.propose(record.batch, Context(layer, fixed))
        return record.proposals[layer]


_KINDS = {"left": np.int32, "right": np.int32, "feature": np.int32, "threshold": np.float64,
          "offsets": np.float64, "roots": np.int64, "leaf_start": np.int64,
          "leaf_count": np.int64, "sample_ids": np.int64, "targets": np.float32}  # fmt: skip


@dataclass
class _Bank:
    """The forests of one layer's parts in one node table (for :func:`sample_parts_serial`)."""

    tables: dict[str, np.ndarray]  # Forest.FIELDS, concatenated; roots (K, T)
    parts: int
    local: bool

    def __post_init__(self) -> None:
        order = ("left", "right", "feature", "threshold", "roots", "offsets", "leaf_start",
                 "leaf_count", "sample_ids", "targets")  # fmt: skip
        self.arrays = tuple(self.tables[k] for k in order)  # sample_parts_serial's order

    @classmethod
    def of(cls, forests: list[Forest], local: bool) -> _Bank | None:
        """Concatenate ``forests``; None if they do not fit one table (then use propose)."""
        trees = {len(f.roots) for f in forests}
        dims = {f.targets.shape[1] for f in forests}
        if len(trees) != 1 or len(dims) != 1 or (local and dims != {3}):
            return None
        if any(np.any(f.leaf_count[f.left < 0] < 1) for f in forests):
            return None  # an empty leaf has no sample to draw: leave it to the regressor
        parts: dict[str, list[np.ndarray]] = {k: [] for k in Forest.FIELDS}
        nodes = feats = rows = ids = 0
        for f in forests:
            parts["left"].append(np.where(f.left >= 0, f.left + nodes, -1))
            parts["right"].append(np.where(f.right >= 0, f.right + nodes, -1))
            parts["feature"].append(f.feature + feats)
            parts["threshold"].append(f.threshold)
            parts["offsets"].append(f.offsets)
            parts["roots"].append(f.roots + nodes)
            parts["leaf_start"].append(f.leaf_start + ids)
            parts["leaf_count"].append(f.leaf_count)
            parts["sample_ids"].append(f.sample_ids + rows)
            parts["targets"].append(f.targets)
            nodes, feats = nodes + len(f.left), feats + len(f.offsets)
            rows, ids = rows + len(f.targets), ids + len(f.sample_ids)
        join = {k: np.stack if k == "roots" else np.concatenate for k in parts}
        tables = {k: np.ascontiguousarray(join[k](v), dtype=_KINDS[k]) for k, v in parts.items()}
        return cls(tables, len(forests), local)


class ForestProposer(Proposer):
    """The hierarchical forest's proposals, sampled without building them.

    ``HierForest.propose`` builds every finger's leaf-sample set as an
    :class:`Empirical` — about 0.2 ms of fixed cost per call, most of a step for one
    copy. This draws the same distribution (each tree weighs 1/T, then a leaf sample
    uniformly) with the forest's serial kernel
    (:func:`~handsearch.regressors.forest.sample_parts_serial`) over the forest's own
    tables, the five fingers of a layer concatenated into one: their trees traversed
    around the parent joints, rotated by the palm's in-plane angle, local offsets
    turned back into crop coordinates.
    """

    def __init__(self, regressor: HierForest, cache: FrameCache, samples: int) -> None:
        super().__init__(regressor, cache, samples)
        forests = regressor.forests_
        self.banks = [_Bank.of([forests["palm"]], local=False)] + [
            _Bank.of([forests[f"L{layer}F{f}"] for f in range(len(FINGERS))], local=True)
            for layer in (1, 2, 3)
        ]
        self.parents = [None] + [[chain[layer - 1] for chain in FINGERS] for layer in (1, 2, 3)]

    def sample(
        self, index: np.ndarray, layer: int, pose: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        bank = self.banks[layer]
        if bank is None:
            return super().sample(index, layer, pose, rng)
        index = np.asarray(index, dtype=np.int64)
        n = len(index)
        self.cache.build(index)  # the crop images must be there
        if layer == 0:
            refs = np.zeros((n, 1, 3))
            rots = np.zeros((n, 2, 2))
            rots[:, 0, 0] = rots[:, 1, 1] = 1.0
        else:
            pose = np.asarray(pose, dtype=np.float64)
            refs = pose[:, self.parents[layer]]
            rots = np.ascontiguousarray(rotation_2d(in_plane_angle(pose)))
        uniforms = rng.random((n, bank.parts, self.samples))
        out = np.zeros((n, self.samples, WIDTH), dtype=np.float32)
        sample_parts_serial(*bank.arrays, self.cache.images, index, refs, rots, bank.local,
                            uniforms, out)  # fmt: skip
        return out


def make_proposer(regressor: Regressor, cache: FrameCache, samples: int) -> Proposer:
    """The fast forest path for :class:`HierForest`, the regressor's ``propose`` otherwise."""
    if type(regressor) is HierForest:
        return ForestProposer(regressor, cache, samples)
    return Proposer(regressor, cache, samples)
