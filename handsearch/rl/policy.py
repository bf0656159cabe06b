"""Policy files: a trained policy as plain weights and metadata, loaded without pickle.

Stable-Baselines3's own ``.zip`` stores parts of the model with ``cloudpickle``, which
runs code on load. A handsearch policy file instead holds the policy network's
``state_dict`` and a JSON-able header (observation form, M, action kind, network
sizes), written with ``torch.save`` and read with ``torch.load(weights_only=True)``; the
network is rebuilt from the header and the weights are loaded into it.

The network is SB3's actor-critic policy (PPO and A2C; file kind ``ppo``) or SAC's
policy (kind ``sac``: its actor, critics and target critics; actions squashed by tanh).
A policy answers for many observations at once with *candidates*: for a continuous
(Box) policy its deterministic action then samples of its (squashed) Gaussian action
distribution; for a pick-a-proposal (Discrete) policy the proposals in order of its
probabilities.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from handsearch.data.shards import atomic_write_bytes
from handsearch.rl.actions import ACTIONS, REFINE_ACTIONS, SEARCH_WIDTH
from handsearch.rl.observations import MAX_JOINTS, _check_form, observation_space
from handsearch.rl.refine_observations import refine_action_space, refine_observation_space
from handsearch.safe_load import check_model_header, load_torch

__all__ = [
    "ALGO_KINDS",
    "FORMAT",
    "HIERARCHICAL",
    "REFINE",
    "PolicyFile",
    "build_policy",
    "load_policy",
    "policy_class",
    "policy_kwargs",
    "share_image_features",
]

FORMAT = "handsearch-policy"
VERSION = 1


#: The environment a policy file's ``env`` names when it has none (files before PoseRefine).
HIERARCHICAL = "HierarchicalPose-v0"
#: The environment of a PoseRefine-v0 policy (its observation and action differ).
REFINE = "PoseRefine-v0"

#: The algorithms whose policies a policy file holds, and the file kind of each (``bc``,
#: behaviour cloning, fits the same actor-critic network as PPO and A2C).
ALGO_KINDS = {"ppo": "ppo", "a2c": "ppo", "sac": "sac", "bc": "ppo"}


def policy_class(form: str, algo: str = "ppo"):
    """The SB3 policy class for an observation form (``image``: a ``Dict`` with an image)
    and an algorithm (``sac``: SAC's policy; otherwise the actor-critic of PPO and A2C)."""
    if algo == "sac":
        from stable_baselines3.sac.policies import MultiInputPolicy, SACPolicy

        return MultiInputPolicy if form == "image" else SACPolicy
    from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy

    return MultiInputActorCriticPolicy if form == "image" else ActorCriticPolicy


def policy_kwargs(meta: dict[str, Any]) -> dict[str, Any]:
    """The SB3 ``policy_kwargs`` a header describes (network sizes)."""
    kwargs: dict[str, Any] = {"net_arch": [int(x) for x in meta.get("net_arch", [64, 64])]}
    if meta.get("algo", "ppo") != "sac":  # SAC's actor and critics never share one
        kwargs["share_features_extractor"] = bool(meta.get("share_features", True))
    if not meta["discrete"]:
        kwargs["log_std_init"] = float(meta.get("log_std_init", 0.0))
    if meta["form"] == "image":
        kwargs["features_extractor_kwargs"] = {"cnn_output_dim": int(meta.get("features_dim", 128))}
    return kwargs


def build_policy(meta: dict[str, Any]):
    """A fresh SB3 actor-critic policy network for a header (see :class:`PolicyFile`)."""
    if meta.get("env", HIERARCHICAL) == REFINE:
        obs_space = refine_observation_space(str(meta["action"]), meta["form"])
        action_space = refine_action_space(str(meta["action"]))
    else:
        obs_space = observation_space(int(meta["samples"]), meta["form"],
                                      spread=bool(meta.get("spread", False)))  # fmt: skip
        width = SEARCH_WIDTH if meta.get("action") == "search" else MAX_JOINTS * 3
        action_space = (spaces.Discrete(int(meta["samples"])) if meta["discrete"]
                        else spaces.Box(-1.0, 1.0, (width,), np.float32))  # fmt: skip
    return policy_class(meta["form"], str(meta.get("algo", "ppo")))(
        obs_space, action_space, lambda _: 0.0, **policy_kwargs(meta)
    )


@dataclass
class PolicyFile:
    """A policy network with what is needed to feed it: form, M, action kind, provenance."""

    policy: Any  # stable_baselines3 ActorCriticPolicy
    meta: dict[str, Any]

    @property
    def samples(self) -> int:
        """M, the proposal samples per observation the policy was trained with."""
        return int(self.meta["samples"])

    @property
    def discrete(self) -> bool:
        """True for a pick-a-proposal policy, False for one that answers with joints."""
        return bool(self.meta["discrete"])

    @property
    def action(self) -> str:
        """How a continuous policy's action is read: ``absolute``, ``residual`` or ``search``
        (HierarchicalPose-v0), ``params``, ``joints``, ``search`` or ``parts`` (PoseRefine-v0)."""
        return str(self.meta.get("action", "absolute"))

    @property
    def env(self) -> str:
        """The environment the policy was trained on (its observations and actions)."""
        return str(self.meta.get("env", HIERARCHICAL))

    @property
    def spread(self) -> bool:
        """Whether the policy observes the proposals' mean and spread."""
        return bool(self.meta.get("spread", False))

    @property
    def form(self) -> str:
        """The observation form, ``image`` or ``flat``."""
        return str(self.meta["form"])

    def save(self, path: str | Path) -> None:
        """Weights (float32) and header via ``torch.save``, atomically."""
        import torch

        buffer = io.BytesIO()
        state = {k: v.detach().cpu() for k, v in self.policy.state_dict().items()}
        kind = ALGO_KINDS[str(self.meta.get("algo", "ppo"))]
        meta = dict(self.meta, format=FORMAT, version=VERSION, kind=kind)
        torch.save({"meta": meta, "state": state}, buffer)
        atomic_write_bytes(path, buffer.getvalue())

    def candidates(self, observations: Any, k: int, rng: np.random.Generator) -> np.ndarray:
        """``k`` candidate answers per observation.

        Continuous: ``(B, k, A)`` (A: the action's width, 18 on HierarchicalPose-v0) —
        the deterministic action, then ``k - 1`` samples of
        the action distribution (drawn from ``rng``), clipped to the crop box.
        Discrete: ``(B, k)`` proposal indices (PoseRefine-v0's ``parts``: part indices),
        most probable first (``k`` at most the number of choices).
        """
        import torch

        with torch.no_grad():
            obs, _ = self.policy.obs_to_tensor(observations)
            if self.meta.get("algo") == "sac":
                return self._squashed_candidates(obs, k, rng)
            dist = self.policy.get_distribution(obs).distribution
            if isinstance(self.policy.action_space, spaces.Discrete):  # pick-a-proposal, parts
                probs = dist.probs.cpu().numpy()
                return np.argsort(-probs, axis=1, kind="stable")[:, : min(k, probs.shape[1])]
            mean = dist.mean.cpu().numpy().astype(np.float64)
            std = dist.stddev.cpu().numpy().astype(np.float64)
        noise = rng.standard_normal((mean.shape[0], max(k - 1, 0), mean.shape[1]))
        out = np.concatenate([mean[:, None], mean[:, None] + std[:, None] * noise], axis=1)
        return np.clip(out, -1.0, 1.0)

    def _squashed_candidates(self, obs: Any, k: int, rng: np.random.Generator) -> np.ndarray:
        """SAC's candidates: tanh of the Gaussian's mean, then of ``k - 1`` of its samples."""
        mean, log_std, _ = self.policy.actor.get_action_dist_params(obs)
        mean = mean.cpu().numpy().astype(np.float64)
        std = np.exp(log_std.cpu().numpy().astype(np.float64))
        noise = rng.standard_normal((mean.shape[0], max(k - 1, 0), mean.shape[1]))
        return np.tanh(np.concatenate([mean[:, None], mean[:, None] + std[:, None] * noise], 1))


def share_image_features(policy: Any) -> None:
    """Make the policy's image network run once per distinct depth image of a call.

    Inside HSO a call holds one observation per chain, and the N chains of a frame share
    its depth image: rows equal to the row before them reuse its features (exactly the
    same numbers), so the convolutions run once per frame instead of once per chain.
    The module's weights and ``state_dict`` are untouched.
    """
    from stable_baselines3.common.torch_layers import CombinedExtractor

    for module in policy.modules():
        if not isinstance(module, CombinedExtractor) or "depth" not in module.extractors:
            continue
        cnn = module.extractors["depth"]
        if not getattr(cnn, "_shares_rows", False):
            cnn.forward, cnn._shares_rows = _once_per_distinct_row(cnn.forward), True


def _once_per_distinct_row(forward):
    import torch

    def shared(x):
        new = torch.ones(len(x), dtype=torch.bool)
        new[1:] = (x[1:] != x[:-1]).flatten(1).any(1)  # differs from the row before
        if bool(new.all()):
            return forward(x)
        return forward(x[new])[torch.cumsum(new, 0) - 1]

    return shared


def load_policy(path: str | Path) -> PolicyFile:
    """Load a policy file written by :meth:`PolicyFile.save`; refuses other files clearly."""
    path = Path(path)
    blob = load_torch(path, "handsearch policy file")  # weights_only; refusals name the file
    meta = blob.get("meta") if isinstance(blob, dict) else None
    algo = str(meta.get("algo", "ppo")) if isinstance(meta, dict) else "ppo"
    check_model_header(meta, str(path), FORMAT, VERSION, ALGO_KINDS.get(algo, "ppo"))
    try:
        _check_form(str(meta["form"]))
        env = meta.get("env", HIERARCHICAL)
        if env not in (HIERARCHICAL, REFINE):
            raise ValueError(f"unknown environment {env!r}")
        if meta.get("action", "absolute") not in (REFINE_ACTIONS if env == REFINE else ACTIONS):
            raise ValueError(f"unknown action form {meta.get('action')!r} for {env}")
        policy = build_policy(meta)
        policy.load_state_dict(blob["state"])
        share_image_features(policy)
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise ValueError(f"{path}: policy header or weights do not fit ({exc})") from exc
    return PolicyFile(policy.eval(), meta)
