"""Held-out evaluation of an answer rule on a vector environment: return and joint error.

An *answer rule* maps a vector observation (the native vector environment's ``Dict``)
to actions, one row per copy. :func:`evaluate_answers` runs one episode on each of a
fixed set of frames and reports the mean return and the mean joint error of the final
poses, so a learning curve can show both, and so a policy can be set against the two
non-learning references of the RL protocol:

- :func:`mean_answers` — take the regressor's word: the proposals' mean;
- :func:`naive_answers` — naive sampling at M silver evaluations per layer: the
  proposal of least silver energy (what HSO's ``naive`` optimizer does in one chain);

and, on PoseRefine-v0, against

- :func:`stay_answers` — no step at all: the pose the episode starts from (the
  regressor's estimate, fitted to the hand model);
- :func:`search_answers` — greedy random search: at each step the one of K
  candidate steps (no step, and K − 1 uniform in the action box) whose pose has the
  least golden energy;
- the same search choosing by the true error (``by="error"``, privileged): not a
  method but the headroom, how far the K steps tried can take the pose;
- :func:`random_answers` — uniform draws from the action space (for the ``parts``
  form: a random part each step), the level a policy must beat to have learnt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from handsearch.hand.skeleton import LAYERS

__all__ = [
    "Evaluation",
    "evaluate_answers",
    "mean_answers",
    "naive_answers",
    "random_answers",
    "search_answers",
    "stay_answers",
]

Answers = Callable[[dict[str, np.ndarray]], np.ndarray]


@dataclass(frozen=True)
class Evaluation:
    """Mean episode return and mean joint error (mm) of the final poses over the frames."""

    mean_return: float
    error_mm: float
    frames: int


def evaluate_answers(env: Any, answers: Answers, frames: int, seed: int = 0) -> Evaluation:
    """One episode per frame ``0..frames-1`` of a native vector env (HierarchicalPose-v0's
    or PoseRefine-v0's), ``answers`` giving the actions; ``env.num_envs`` frames run at a
    time, all of them until their episodes end."""
    n = env.num_envs
    returns, errors = [], []
    for start in range(0, frames, n):
        index = np.arange(start, start + n) % env.count
        obs, _ = env.reset(seed=seed + start, options={"frame": index})
        total = np.zeros(n)
        done = np.zeros(n, dtype=bool)
        while not done.all():
            obs, rewards, terminated, truncated, info = env.step(answers(obs))
            total += rewards
            done |= terminated | truncated
        keep = min(n, frames - start)
        returns.extend(total[:keep])
        errors.extend(np.nanmean(info["joint_error_mm"], axis=1)[:keep])
    return Evaluation(float(np.mean(returns)), float(np.mean(errors)), frames)


def mean_answers(env: Any) -> Answers:
    """The proposals' mean as the answer (an action of 0 for a residual environment)."""

    def answer(obs: dict[str, np.ndarray]) -> np.ndarray:
        if env.action_form == "residual":
            return np.zeros((env.num_envs, obs["proposals"].shape[2]), dtype=np.float32)
        return obs["proposal_mean"]

    return answer


def stay_answers(env: Any) -> Answers:
    """No step (PoseRefine-v0): every action 0, so the episode ends where it started."""

    def answer(obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.zeros(env.action_space.shape, dtype=np.float32)

    return answer


def search_answers(env: Any, candidates: int = 64, seed: int = 0, by: str = "golden") -> Answers:
    """The step of least golden energy (``by="error"``: of least true error) of
    ``candidates`` (PoseRefine-v0's vector env)."""
    if candidates < 1:
        raise ValueError(f"search_answers needs >= 1 candidate, got {candidates}")
    if by not in ("golden", "error"):
        raise ValueError(f"search_answers: by must be 'golden' or 'error', got {by!r}")
    score = env.candidate_golden if by == "golden" else env.candidate_errors
    rng = np.random.default_rng(seed)

    def answer(obs: dict[str, np.ndarray]) -> np.ndarray:
        n, width = env.action_space.shape
        tried = rng.uniform(-1.0, 1.0, (n, candidates - 1, width))
        steps = np.concatenate([np.zeros((n, 1, width)), tried], axis=1)
        best = np.argmin(score(steps), axis=1)
        return steps[np.arange(n), best].astype(np.float32)

    return answer


def random_answers(env: Any, seed: int = 0) -> Answers:
    """Actions drawn uniformly from the environment's action space (seeded): what a
    policy that has learnt nothing would answer (PoseRefine-v0's ``parts``: a random part)."""
    space = env.action_space
    space.seed(seed)

    def answer(obs: dict[str, np.ndarray]) -> np.ndarray:
        return space.sample()

    return answer


def naive_answers(env: Any) -> Answers:
    """The proposal of least silver energy (absolute-action environments only)."""
    if env.action_form != "absolute":
        raise ValueError("naive_answers needs an environment with action='absolute'")

    def answer(obs: dict[str, np.ndarray]) -> np.ndarray:
        layer = int(obs["layer"][0])
        ids = list(LAYERS[layer])
        k = len(ids)
        out = np.empty((env.num_envs, obs["proposals"].shape[2]), dtype=np.float32)
        for row in range(env.num_envs):
            props = obs["proposals"][row]
            silver = env._cache[env._index[row]].silver.from_crop(
                props[:, : 3 * k].reshape(len(props), k, 3).astype(np.float64), ids
            )
            out[row] = props[int(np.argmin(silver))]
        return out

    return answer
