"""The ``rl`` optimizer: a trained policy proposes the candidates, the silver energy picks.

Inside HSO each layer's problem carries, as its context, what HierarchicalPose-v0
observes (the depth crop, the joints fixed so far and their mask, the layer); the
problem's first M initial samples are the observation's proposals (M as the policy was
trained). The policy then answers every chain at once: a continuous policy with its
deterministic action and samples of its action distribution (joints, or for a
``residual`` policy offsets from the proposals' mean in units of their spread, read as
the environment reads them; a ``search`` policy's deterministic action as the
distribution to draw all of them from), a pick-a-proposal policy with the proposals
it ranks highest. The candidates, as many as the budget, are scored
in one round and the best is kept (the budget is spent like naive sampling's).

``policy`` is a policy file from ``handsearch train rl`` or the name of a shipped one
(``rl``: residual actions on the forest's proposals, the default; ``rl-cnn``: on the
CNN's; see their cards beside them and the README's RL section).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from handsearch.optimizers.protocol import BatchProblem, Optimizer
from handsearch.optimizers.registry import register

__all__ = ["RLPolicy"]

MAX_WIDTH = 18  # actions and proposals are padded to 6 joints x 3


@lru_cache(maxsize=8)
def _load(path: str):
    from handsearch.rl.policy import HIERARCHICAL, load_policy

    policy = load_policy(path)
    if policy.env != HIERARCHICAL:
        raise ValueError(f"{path}: a {policy.env} policy; the rl optimizer answers HSO's "
                         f"layers and needs a {HIERARCHICAL} policy")  # fmt: skip
    return policy


def _resolve(policy: str) -> str:
    path = Path(policy)
    if path.suffix or path.parent != Path("."):
        return str(path)
    from handsearch.regressors.zoo import MODEL_DIR

    shipped = MODEL_DIR / f"{policy}.pt"
    if not shipped.is_file():
        raise ValueError(f"no shipped policy {policy!r} (looked for {shipped}); give a policy file")
    return str(shipped)


@register("rl")
class RLPolicy(Optimizer):
    """Candidates from a trained policy (its action and samples, or its top proposals)."""

    batched = True

    def __init__(self, policy: str = "rl") -> None:
        if not isinstance(policy, str) or not policy:
            raise ValueError(f"RLPolicy: policy must be a file or shipped name, got {policy!r}")
        self.policy = policy
        self._path = _resolve(policy)  # an unknown name fails here, where it was written

    def _policy(self):
        return _load(self._path)

    def initial_needed(self, budget: int) -> int:
        """The proposals of the observation: M as the policy was trained with."""
        return self._policy().samples

    def _setup_batch(
        self, batch: BatchProblem, rng: np.random.Generator, budget: int | None
    ) -> None:
        contexts = batch.contexts
        if any(not isinstance(c, dict) or "depth" not in c for c in contexts):
            raise ValueError(
                "RLPolicy needs each problem's context to be the observation HSO gives "
                "(depth, pose, fixed, layer); run it inside HSO or pass such contexts"
            )
        self._done = False
        self._budget = budget or batch.initial.shape[1]

    def _ask_batch(self) -> np.ndarray:
        from handsearch.rl.actions import proposal_spread, residual_to_joints, search_candidates
        from handsearch.rl.observations import encode_observations

        policy, batch = self._policy(), self.batch_
        m, d = policy.samples, batch.dim
        if d > MAX_WIDTH:
            raise ValueError(f"RLPolicy answers at most {MAX_WIDTH} numbers, the problem has {d}")
        take = np.arange(m) % batch.initial.shape[1]  # repeat samples if fewer than M
        proposals = np.zeros((batch.size, m, MAX_WIDTH))
        proposals[:, :, :d] = batch.initial[:, take]
        ctx = batch.contexts
        observations = encode_observations(
            np.stack([c["depth"] for c in ctx]), np.stack([c["pose"] for c in ctx]),
            np.stack([c["fixed"] for c in ctx]), np.array([c["layer"] for c in ctx]),
            proposals, policy.form, policy.spread,
        )  # fmt: skip
        if policy.action != "absolute":  # the env's proposals are clipped, so are these
            mean, std = proposal_spread(np.clip(proposals, -1.0, 1.0))
        if policy.action == "search":  # the policy's search distribution, its centre first
            action = policy.candidates(observations, 1, self.rng_)[:, 0]
            return search_candidates(action, mean, std, self._budget, self.rng_)[:, :, :d]
        picks = policy.candidates(observations, self._budget, self.rng_)
        if policy.discrete:
            return np.take_along_axis(proposals[:, :, :d], picks[..., None], axis=1)
        if policy.action == "residual":  # offsets from the proposals' mean, as in training
            picks = residual_to_joints(picks, mean[:, None], std[:, None])
        return picks[:, :, :d]

    def _tell_batch(self, X: np.ndarray, F: np.ndarray) -> None:
        self._done = True

    def _is_stopped(self) -> bool:
        return getattr(self, "_done", False)
