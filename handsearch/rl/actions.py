"""HierarchicalPose-v0's action forms and rewards, shared by its environments and ``rl``.

An agent answers a layer either with the joints themselves (``absolute``: normalised
crop uvd) or with an offset from the proposal (``residual``): joint coordinate
``c = mean_c + RESIDUAL_SIGMAS · a_c · std_c`` for an action ``a`` in [-1, 1], where
``mean`` and ``std`` are the per-coordinate mean and standard deviation of the M
proposal samples the observation shows. The samples define the reference (not the
regressor's closed form) so that every proposal kind — Gaussian, mixture, leaf samples —
gives one, and the ``rl`` optimizer inside HSO, which sees only the samples, maps an
action exactly as the environment did in training.

Rewards are a weighted sum of three terms (mm, times the environment's ``reward_scale``):
``silver`` (minus the layer's silver energy, every step), ``golden`` (minus the full
pose's golden energy, at the last step) and ``error`` (privileged, labels needed: how
much closer to the truth the layer's joints are than the proposal's mean, in mean joint
error, every step — so an episode's return is the improvement over taking the
regressor's word). A name picks one set of weights; a mapping gives them.

The ``search`` form answers with a search distribution instead of one point, as the
``rl`` optimizer uses a policy inside HSO: 18 residual offsets give its centre, 18
codes its spread per coordinate (:func:`search_candidates`); the environment draws K
candidates from it, the silver energy picks one, and that is the layer's answer.

PoseRefine-v0 has a ``search`` form too (:func:`refine_search_steps`): 26 numbers give
the centre of a distribution over parameter steps, 26 more its spread per parameter;
the environment draws K steps from it, adds "no step", and takes the one whose pose
has the least golden energy. The golden energy never rises, and what a policy can
learn is where to look: which parameters to move, how far, in which direction. Its
``parts`` form asks only where: the action picks one part of the hand
(:data:`REFINE_PARTS`: the global rotation, the wrist's position or one finger) and the
environment searches that part's parameters alone (:func:`refine_part_steps`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = [
    "ACTIONS",
    "REFINE_ACTIONS",
    "REFINE_PARTS",
    "REFINE_REWARDS",
    "REFINE_TERMS",
    "RESIDUAL_SIGMAS",
    "REWARDS",
    "REWARD_TERMS",
    "SPREAD_FLOOR",
    "proposal_spread",
    "refine_part_steps",
    "refine_search_steps",
    "residual_to_joints",
    "reward_weights",
    "search_candidates",
]

ACTIONS = ("absolute", "residual", "search")
#: PoseRefine-v0's action spaces: steps on the 26 kinematic parameters, or on the joints.
REFINE_ACTIONS = ("params", "joints", "search", "parts")
#: The parts of the ``parts`` form, in action order, and the kinematic parameters of each
#: (:data:`handsearch.hand.kinematics.PARAM_NAMES`: rotation, translation, 4 per finger).
REFINE_PARTS: tuple[str, ...] = ("rotation", "wrist", "thumb", "index", "middle", "ring", "pinky")
PART_PARAMS: tuple[tuple[int, ...], ...] = (
    (0, 1, 2), (3, 4, 5), *(tuple(range(6 + 4 * f, 10 + 4 * f)) for f in range(5)),
)  # fmt: skip
#: PoseRefine-v0's search form: 26 step centres, then 26 spread codes.
REFINE_SEARCH_WIDTH = 52
#: Its spread ``m = exp(REFINE_LOG_CENTER + REFINE_LOG_HALF · b)`` in action units for a
#: code ``b`` in [-1, 1]: e^-4 ≈ 0.02 to e^0 = 1 of a step, e^-2 ≈ 0.14 at 0.
REFINE_LOG_CENTER, REFINE_LOG_HALF = -2.0, 2.0
#: The search form's action: 18 residual offsets, then 18 spread codes.
SEARCH_WIDTH = 36
#: The search form's spread multiplier ``m = exp(SEARCH_LOG_CENTER + SEARCH_LOG_HALF · b)``
#: for a code ``b`` in [-1, 1]: from e^-3 to e^1 proposal standard deviations, e^-1 at 0.
SEARCH_LOG_CENTER, SEARCH_LOG_HALF = -1.0, 2.0
#: The residual action's bound in standard deviations of the proposal (a = ±1 is ±3σ).
RESIDUAL_SIGMAS = 3.0
#: The smallest standard deviation a residual action is scaled by (normalised crop units;
#: about 1.25 mm for the 250 mm cube), so that a collapsed proposal can still be corrected.
SPREAD_FLOOR = 0.01
REWARD_TERMS = ("silver", "golden", "error")
REFINE_TERMS = ("golden", "error")
#: The named rewards and the weights each stands for.
REWARDS: dict[str, dict[str, float]] = {
    "silver": {"silver": 1.0},
    "golden": {"golden": 1.0},
    "both": {"silver": 1.0, "golden": 1.0},
    "error": {"error": 1.0},
}


#: PoseRefine-v0's named rewards: decreases of the golden energy and of the joint error.
REFINE_REWARDS: dict[str, dict[str, float]] = {
    "golden": {"golden": 1.0},
    "error": {"error": 1.0},
    "both": {"golden": 1.0, "error": 1.0},
}


def reward_weights(
    reward: Any,
    named: Mapping[str, Mapping[str, float]] = REWARDS,
    terms: tuple[str, ...] = REWARD_TERMS,
) -> dict[str, float]:
    """The weights of each of ``terms`` a ``reward`` option stands for.

    ``reward`` is a name of ``named`` (HierarchicalPose-v0's :data:`REWARDS` by default;
    PoseRefine-v0 passes :data:`REFINE_REWARDS` and its terms) or a mapping from terms
    to finite weights (e.g. ``{"error": 1.0, "silver": 0.1}``); anything else is
    refused by name.
    """
    if isinstance(reward, str):
        if reward not in named:
            raise ValueError(f"unknown reward {reward!r}; known rewards: {', '.join(named)} "
                             f"(or a mapping of {', '.join(terms)} to weights)")  # fmt: skip
        weights = dict(named[reward])
    elif isinstance(reward, Mapping):
        unknown = [k for k in reward if k not in terms]
        if unknown or not reward:
            raise ValueError(f"reward weights must name some of {', '.join(terms)}, "
                             f"got {dict(reward)!r}")  # fmt: skip
        weights = {}
        for key, value in reward.items():
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                    or not np.isfinite(value):  # fmt: skip
                raise ValueError(f"reward weight {key!r} must be a finite number, got {value!r}")
            weights[key] = float(value)
    else:
        raise TypeError(f"reward must be a name or a mapping of weights, got {reward!r} "
                        f"({type(reward).__name__})")  # fmt: skip
    return {term: weights.get(term, 0.0) for term in terms}


def proposal_spread(proposals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate mean and standard deviation over the samples axis (-2).

    ``proposals (..., M, 18)`` -> two ``(..., 18)`` float32 arrays; the standard
    deviation is floored at :data:`SPREAD_FLOOR`. (Computed in float32 without
    ``np.std``'s overhead: the environments call it at every step.)
    """
    proposals = np.asarray(proposals, dtype=np.float32)
    m = proposals.shape[-2]
    mean = proposals.sum(axis=-2) / np.float32(m)
    std = np.sqrt(np.square(proposals - mean[..., None, :]).sum(axis=-2) / np.float32(m))
    np.maximum(std, np.float32(SPREAD_FLOOR), out=std)
    return mean, std


def residual_to_joints(action: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Joints of residual actions: ``mean + RESIDUAL_SIGMAS · clip(a, -1, 1) · std``, in the box.

    Shapes broadcast (``(..., 18)`` each, or candidates ``(B, k, 18)`` against
    ``(B, 1, 18)``); the result is clipped to the crop box [-1, 1].
    """
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return np.clip(mean + RESIDUAL_SIGMAS * a * std, -1.0, 1.0)


def search_candidates(
    action: np.ndarray, mean: np.ndarray, std: np.ndarray, k: int, rng: np.random.Generator
) -> np.ndarray:
    """``k`` candidates ``(B, k, 18)`` of search actions ``(B, 36)``, clipped to the box.

    The first is the centre, ``mean + RESIDUAL_SIGMAS · a · std`` for the offsets ``a``
    (the first 18 numbers); the others are drawn around it with standard deviation
    ``m · std`` per coordinate, ``m = exp(SEARCH_LOG_CENTER + SEARCH_LOG_HALF · b)``
    for the codes ``b`` (the last 18).
    """
    action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    centre = residual_to_joints(action[:, :18], mean, std)
    spread = np.exp(SEARCH_LOG_CENTER + SEARCH_LOG_HALF * action[:, 18:]) * std
    noise = rng.standard_normal((len(action), max(k - 1, 0), centre.shape[1]))
    out = np.concatenate([centre[:, None], centre[:, None] + spread[:, None] * noise], axis=1)
    return np.clip(out, -1.0, 1.0)


def refine_search_steps(action: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """``k`` parameter steps ``(B, k, 26)`` in [-1, 1] of PoseRefine-v0 search actions ``(B, 52)``.

    The first is no step (all zeros), the second the centre (the first 26 numbers);
    the others are drawn around the centre with standard deviation
    ``exp(REFINE_LOG_CENTER + REFINE_LOG_HALF · b)`` per parameter for the codes ``b``
    (the last 26). ``k`` >= 2 keeps both.
    """
    action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    width = action.shape[1] // 2
    centre = action[:, None, :width]
    spread = np.exp(REFINE_LOG_CENTER + REFINE_LOG_HALF * action[:, None, width:])
    noise = rng.standard_normal((len(action), max(k - 2, 0), width))
    steps = np.concatenate([np.zeros_like(centre), centre, centre + spread * noise], axis=1)[:, :k]
    return np.clip(steps, -1.0, 1.0)


def refine_part_steps(
    parts: np.ndarray, k: int, spread: float, rng: np.random.Generator
) -> np.ndarray:
    """``k`` parameter steps ``(B, k, 26)`` in [-1, 1] for the parts ``(B,)`` of ``parts`` actions.

    The first is no step; the others move only the part's parameters
    (:data:`PART_PARAMS`), each by a normal draw of standard deviation ``spread`` (in
    steps), clipped to [-1, 1]; the other parameters stay.
    """
    parts = np.asarray(parts, dtype=np.int64).reshape(-1)
    steps = np.zeros((len(parts), k, 26))
    for row, part in enumerate(parts):
        cols = list(PART_PARAMS[part])
        drawn = spread * rng.standard_normal((max(k - 1, 0), len(cols)))
        steps[row, 1:, cols] = np.clip(drawn, -1.0, 1.0).T
    return steps
