"""Train a PPO policy (Stable-Baselines3) on HierarchicalPose-v0 and save it as a policy file.

This is an application on top of the environments (like the command line), so it
imports :mod:`handsearch.envs`; nothing below it does. ``train_ppo`` builds
``n_envs`` copies of the environment (optionally with the pick-a-proposal wrapper),
wraps their observations for SB3, trains PPO with a progress bar and writes the
policy file (loadable without pickle, see :mod:`handsearch.rl.policy`) and
``<out>.curve.png``, the learning curve (episode return against timesteps, and its
running mean).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import handsearch.envs  # noqa: F401  (registers the environments)
from handsearch.envs.wrappers import DiscreteProposals, SB3Observation
from handsearch.report.canvas import new_figure
from handsearch.report.frames import save_figure
from handsearch.rl.policy import PolicyFile, policy_class, policy_kwargs

__all__ = ["TrainedPolicy", "train_ppo"]

ENVS = ("HierarchicalPose-v0",)


@dataclass
class TrainedPolicy:
    """The policy file written, and the learning curve: (timestep, episode return) pairs."""

    policy: PolicyFile
    timesteps: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)


def _require_sb3():
    try:
        import stable_baselines3
    except ImportError as exc:
        raise RuntimeError(
            "training a policy needs Stable-Baselines3: pip install 'handsearch[rl]'"
        ) from exc
    return stable_baselines3


def _make_env(env: str, regressor: str, samples: int, frames: int, discrete: bool, form: str,
              data: str) -> Callable[[], Any]:  # fmt: skip
    def make():
        from stable_baselines3.common.monitor import Monitor

        e = gym.make(f"handsearch/{env}", data=data, regressor=regressor, samples=samples,
                     frames=frames)  # fmt: skip
        if discrete:
            e = DiscreteProposals(e)
        return Monitor(SB3Observation(e, form=form))

    return make


def train_ppo(
    out: str | Path,
    *,
    env: str = "HierarchicalPose-v0",
    timesteps: int = 20_000,
    regressor: str = "forest",
    samples: int = 16,
    discrete: bool = False,
    form: str = "image",
    data: str = "synthetic:third:test",
    frames: int = 200,
    n_envs: int = 4,
    seed: int = 0,
    progress: bool = True,
) -> TrainedPolicy:
    """Train PPO for ``timesteps`` environment steps and write the policy file ``out``."""
    if env not in ENVS:
        raise ValueError(f"train rl supports {', '.join(ENVS)}, got {env!r}")
    if timesteps < 1 or samples < 1 or n_envs < 1:
        raise ValueError("timesteps, samples and n_envs must be >= 1")
    _require_sb3()
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv
    from tqdm import tqdm

    torch.manual_seed(seed)
    venv = DummyVecEnv([_make_env(env, regressor, samples, frames, discrete, form, data)
                        for _ in range(n_envs)])  # fmt: skip
    venv.seed(seed)
    # exploration starts local (σ = e^-2 ≈ 0.14 crop units ≈ 17 mm), not over the whole box
    meta = {"form": form, "samples": samples, "discrete": discrete, "net_arch": [64, 64],
            "log_std_init": -2.0,
            "features_dim": 128, "env": env, "regressor": regressor, "timesteps": timesteps,
            "seed": seed, "data": data, "frames": frames}  # fmt: skip
    model = PPO(
        policy_class(form), venv, n_steps=128, batch_size=128, n_epochs=4, learning_rate=3e-4,
        gamma=0.99, ent_coef=0.0, seed=seed, device="cpu", verbose=0,
        policy_kwargs=policy_kwargs(meta),
    )  # fmt: skip
    curve = TrainedPolicy(PolicyFile(model.policy, meta))

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(total=timesteps, unit="step", desc="PPO", disable=not progress)

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    curve.timesteps.append(int(self.num_timesteps))
                    curve.returns.append(float(info["episode"]["r"]))
            if curve.returns:
                self.bar.set_postfix(ret=f"{np.mean(curve.returns[-50:]):.3f}")
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    model.learn(total_timesteps=timesteps, callback=Progress())
    venv.close()
    out = Path(out)
    curve.policy.save(out)
    _plot_curve(curve, out.with_suffix(".curve.png"), meta)
    return curve


def _plot_curve(curve: TrainedPolicy, path: Path, meta: dict[str, Any]) -> None:
    fig = new_figure(figsize=(6.5, 4))
    ax = fig.subplots()
    if curve.returns:
        ret = np.asarray(curve.returns)
        window = max(1, min(50, len(ret) // 5))
        smooth = np.convolve(ret, np.ones(window) / window, mode="valid")
        ax.plot(curve.timesteps, ret, ".", ms=2, alpha=0.3, label="episode return")
        ax.plot(curve.timesteps[window - 1 :], smooth, lw=2, label=f"mean of {window}")
    kind = "pick-a-proposal" if meta["discrete"] else "continuous"
    title = f"PPO on {meta['env']} ({kind}, {meta['regressor']} proposals, M={meta['samples']})"
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("timesteps")
    ax.set_ylabel("episode return (−0.01 × silver energy, mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)
