"""Train a policy (Stable-Baselines3 PPO, A2C or SAC) on an environment and save it.

This is an application on top of the environments (like the command line), so it
imports :mod:`handsearch.envs`; nothing below it does. ``train_ppo`` builds the native
vector environment with ``n_envs`` copies on the training frames (through the
:class:`~handsearch.rl.vec_env.NativeVecEnv` adapter; a pick-a-proposal policy picks
one of the M proposals), trains with a progress bar and, every ``eval_every`` steps,
runs the deterministic policy on ``eval_frames`` held-out frames (the built-in test
set by default) for the mean return and the mean joint error of its final poses. It
writes the policy file (loadable without pickle, see :mod:`handsearch.rl.policy`),
``<out>.curve.png`` (training return and held-out error against steps, with the
proposals' mean and naive sampling as references) and ``<out>.curve.csv``.

On PoseRefine-v0 (``env="PoseRefine-v0"``) the policy steps the regressor's full-pose
estimate for the environment's 10 steps (``action``: ``params`` or ``joints``, through
:class:`~handsearch.rl.vec_env.RefineVecEnv`). Its references are the pose it starts
from and a greedy golden-energy search over the same steps: the curve shows by how
much the policy lowers the error of the estimate, and whether it beats a search that
learns nothing.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import handsearch.envs  # noqa: F401  (registers the environments)
from handsearch.data.shards import atomic_write_bytes
from handsearch.report.canvas import new_figure
from handsearch.report.frames import save_figure
from handsearch.rl.actions import (
    ACTIONS,
    REFINE_ACTIONS,
    REFINE_REWARDS,
    REFINE_TERMS,
    reward_weights,
)
from handsearch.rl.evaluate import (
    Answers,
    Evaluation,
    evaluate_answers,
    mean_answers,
    naive_answers,
    random_answers,
    search_answers,
    stay_answers,
)
from handsearch.rl.policy import (
    ALGO_KINDS,
    HIERARCHICAL,
    REFINE,
    PolicyFile,
    policy_class,
    policy_kwargs,
)
from handsearch.rl.vec_env import NativeVecEnv, RefineVecEnv

__all__ = [
    "ALGOS",
    "ENVS",
    "TrainedPolicy",
    "check_env_options",
    "joint_references",
    "plot_curve",
    "save_trained",
    "train_ppo",
    "vector_env",
    "write_curve",
]

ENVS = (HIERARCHICAL, REFINE)
#: Each environment's action forms, default first, and its default reward.
ENV_ACTIONS = {HIERARCHICAL: ACTIONS, REFINE: REFINE_ACTIONS}
DEFAULT_REWARDS = {HIERARCHICAL: "silver", REFINE: "golden"}
#: Candidate steps per step of the PoseRefine-v0 reference search (least golden energy).
SEARCH_CANDIDATES = 64
#: The algorithms a policy file can hold (:data:`handsearch.rl.policy.ALGO_KINDS`; all
#: SB3's but ``bc``, which :mod:`handsearch.rl.imitate` trains).
ALGOS = tuple(ALGO_KINDS)


@dataclass
class TrainedPolicy:
    """The policy file written, its training returns and its held-out evaluations.

    ``timesteps``/``returns``: one (step, episode return) pair per training episode;
    ``curve``: ``(step, held-out mean return, held-out mean error mm)`` rows, the first
    at step 0 (the untrained policy); ``references``: the same evaluation of the
    proposals' mean and of naive sampling; ``losses``: (steps fitted, mean loss) per
    epoch of an imitated policy (:mod:`handsearch.rl.imitate`; it has no returns).
    """

    policy: PolicyFile
    timesteps: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    curve: list[tuple[int, float, float]] = field(default_factory=list)
    references: dict[str, Evaluation] = field(default_factory=dict)
    losses: list[tuple[int, float]] = field(default_factory=list)


def _require_sb3():
    try:
        import stable_baselines3
    except ImportError as exc:
        raise RuntimeError(
            "training a policy needs Stable-Baselines3: pip install 'handsearch[rl]'"
        ) from exc
    return stable_baselines3


def vector_env(n: int, data: str, frames: int, regressor: str, samples: int, reward: Any,
               action: str, search_samples: int = 16) -> Any:  # fmt: skip
    """``n`` copies of HierarchicalPose-v0 (its native vector env) on the first ``frames``
    frames of ``data``."""
    return gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=n, data=data, frames=frames,
                        regressor=regressor, samples=samples, reward=reward, action=action,
                        search_samples=search_samples)  # fmt: skip


def joint_references(eval_env: Any, eval_data: str, eval_frames: int, regressor: str,
                     samples: int, reward: Any) -> dict[str, tuple[Any, Answers]]:  # fmt: skip
    """HierarchicalPose-v0's references, the proposals' mean and naive sampling, each with
    the environment it answers in: ``eval_env`` if it takes joints, else an absolute copy
    (the references answer with joints, whatever the policy's form)."""
    ref_env = (
        eval_env
        if eval_env.action_form == "absolute"
        else vector_env(min(eval_frames, 25), eval_data, eval_frames, regressor, samples, reward,
                         "absolute")
    )  # fmt: skip
    return {"mean": (ref_env, mean_answers(ref_env)), "naive": (ref_env, naive_answers(ref_env))}


def _refine_env(n: int, data: str, frames: int, regressor: str, reward: Any, action: str,
                search_samples: int = 16) -> Any:  # fmt: skip
    return gym.make_vec(f"handsearch/{REFINE}", num_envs=n, data=data, frames=frames,
                        regressor=regressor, reward=reward, action_space=action,
                        search_samples=search_samples)  # fmt: skip


def check_env_options(env: str, action: str | None, reward: Any, discrete: bool) -> tuple[str, Any]:
    """The action form and reward for ``env`` (its defaults for None), refused by name."""
    if env not in ENVS:
        raise ValueError(f"train rl supports {', '.join(ENVS)}, got {env!r}")
    action = ENV_ACTIONS[env][0] if action is None else action
    if action not in ENV_ACTIONS[env]:
        raise ValueError(f"unknown action form {action!r} for {env}; known: "
                         f"{', '.join(ENV_ACTIONS[env])}")  # fmt: skip
    if discrete and env == REFINE:
        raise ValueError(f"{REFINE} steps a full pose: it has no pick-a-proposal form")
    reward = DEFAULT_REWARDS[env] if reward is None else reward
    if env == REFINE:
        reward_weights(reward, REFINE_REWARDS, REFINE_TERMS)
    else:
        reward_weights(reward)
    return action, reward


def train_ppo(
    out: str | Path,
    *,
    env: str = HIERARCHICAL,
    timesteps: int = 20_000,
    regressor: str = "forest",
    samples: int = 16,
    discrete: bool = False,
    form: str = "image",
    data: str = "synthetic:third:train",
    frames: int = 200,
    n_envs: int = 8,
    seed: int = 0,
    progress: bool = True,
    algo: str = "ppo",
    action: str | None = None,
    reward: str | Mapping[str, float] | None = None,
    eval_data: str = "synthetic:third:test",
    eval_frames: int = 50,
    eval_every: int | None = None,
    log_std_init: float = -2.0,
    search_samples: int = 16,
    share_features: bool = True,
    learning_rate: float = 3e-4,
) -> TrainedPolicy:
    """Train for ``timesteps`` environment steps and write the policy file ``out``.

    ``eval_every`` (default: a tenth of ``timesteps``) sets how often the policy is
    evaluated on ``eval_frames`` frames of ``eval_data``; 0 evaluates only at the start
    and the end. The residual and search forms observe the proposals' spread; the search
    form draws ``search_samples`` candidates per step (PoseRefine-v0's search form too:
    steps, no step among them, of which the golden energy takes one). ``action`` and
    ``reward`` default to the environment's (``absolute`` and ``silver`` on
    HierarchicalPose-v0, ``params`` and ``golden`` on PoseRefine-v0); ``samples`` and
    ``discrete`` are HierarchicalPose-v0's.
    ``share_features=False`` gives PPO's and A2C's actor and critic an image network
    each, so that the value loss does not move the actions. ``learning_rate`` is the
    optimiser's (Adam) step size.
    """
    action, reward = check_env_options(env, action, reward, discrete)
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; known: {', '.join(ALGOS)}")
    if algo == "bc":
        raise ValueError("bc imitates the oracle's actions instead of learning from rewards: "
                         "handsearch.rl.imitate.train_imitation trains it")  # fmt: skip
    if discrete and action != "absolute":
        raise ValueError("a pick-a-proposal (discrete) policy has no residual form")
    if discrete and algo == "sac":
        raise ValueError("SAC acts in continuous spaces: a pick-a-proposal policy needs ppo or a2c")
    if action == "parts" and algo == "sac":
        raise ValueError("SAC acts in continuous spaces: a parts policy needs ppo or a2c")
    if not (np.isfinite(learning_rate) and 0 < learning_rate <= 1):
        raise ValueError(f"learning_rate must be in (0, 1], got {learning_rate}")
    if timesteps < 1 or samples < 1 or n_envs < 1 or eval_frames < 1:
        raise ValueError("timesteps, samples, n_envs and eval_frames must be >= 1")
    _require_sb3()
    import torch
    from stable_baselines3 import A2C, PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor
    from tqdm import tqdm

    torch.manual_seed(seed)
    spread = action in ("residual", "search")
    references: dict[str, tuple[Any, Answers]] = {}
    if env == REFINE:
        train_env = _refine_env(n_envs, data, frames, regressor, reward, action, search_samples)
        native: NativeVecEnv = RefineVecEnv(train_env, form)
        eval_env = _refine_env(min(eval_frames, 25), eval_data, eval_frames, regressor, reward,
                               action, search_samples)  # fmt: skip
        # the references take parameter steps, whatever the policy's form
        ref_env = (
            eval_env
            if action in ("params", "joints")
            else _refine_env(min(eval_frames, 25), eval_data, eval_frames, regressor, reward,
                             "params")
        )  # fmt: skip
        references["start"] = (ref_env, stay_answers(ref_env))
        for name, by in (("search", "golden"), ("oracle", "error")):
            answers = search_answers(ref_env, SEARCH_CANDIDATES, seed, by)
            references[name] = (ref_env, answers)
        if action == "parts":  # what a policy that has learnt nothing does
            references["random part"] = (eval_env, random_answers(eval_env, seed))
    else:
        train_env = vector_env(n_envs, data, frames, regressor, samples, reward, action,
                                search_samples)  # fmt: skip
        native = NativeVecEnv(train_env, form, spread, discrete)
        eval_env = vector_env(min(eval_frames, 25), eval_data, eval_frames, regressor, samples,
                               reward, action, search_samples)  # fmt: skip
        references.update(joint_references(eval_env, eval_data, eval_frames, regressor, samples,
                                           reward))  # fmt: skip
    venv = VecMonitor(native)
    venv.seed(seed)
    # exploration starts local (σ = e^-2 ≈ 0.14 of the action range), not over the whole box
    meta = {"form": form, "samples": samples, "discrete": discrete, "net_arch": [64, 64],
            "log_std_init": log_std_init, "features_dim": 128, "env": env,
            "regressor": regressor, "timesteps": timesteps, "seed": seed, "data": data,
            "frames": frames, "algo": algo, "action": action, "spread": spread,
            "reward": reward if isinstance(reward, str) else dict(reward),
            "eval_data": eval_data, "eval_frames": eval_frames,
            "search_samples": search_samples, "share_features": bool(share_features),
            "learning_rate": float(learning_rate)}  # fmt: skip
    common = {"policy": policy_class(form, algo), "env": venv, "learning_rate": learning_rate,
              "gamma": 0.99, "seed": seed, "device": "cpu", "verbose": 0,
              "policy_kwargs": policy_kwargs(meta)}  # fmt: skip
    if algo == "ppo":
        n_steps = max(8, min(1024 // n_envs, -(-timesteps // n_envs)))  # no rollout past the end
        model = PPO(n_steps=n_steps, batch_size=min(256, n_steps * n_envs), n_epochs=4,
                    ent_coef=0.0, **common)  # fmt: skip
    elif algo == "a2c":
        model = A2C(n_steps=8, ent_coef=0.0, **common)
    else:  # off-policy: a replay buffer of at most 50,000 steps (images: ~0.4 GB)
        model = SAC(buffer_size=min(timesteps, 50_000), learning_starts=min(1000, timesteps // 10),
                    batch_size=256, train_freq=1, gradient_steps=1, ent_coef="auto",
                    **common)  # fmt: skip
    trained = TrainedPolicy(PolicyFile(model.policy, meta))
    every = max(1, timesteps // 10) if eval_every is None else eval_every

    def policy_answers(obs: dict[str, np.ndarray]) -> np.ndarray:
        picks = trained.policy.candidates(native.encode(obs), 1, np.random.default_rng(0))
        if discrete:
            return obs["proposals"][np.arange(len(picks)), picks[:, 0]]
        if action == "parts":  # the most probable part
            return picks[:, 0]
        return picks[:, 0].astype(np.float32)

    def evaluate(step: int) -> None:
        result = evaluate_answers(eval_env, policy_answers, eval_frames, seed=seed)
        trained.curve.append((step, result.mean_return, result.error_mm))

    for name, (ref_env, answers) in references.items():
        trained.references[name] = evaluate_answers(ref_env, answers, eval_frames, seed=seed)
    evaluate(0)

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(total=timesteps, unit="step", desc=algo.upper(), disable=not progress)
            self.next_eval = every if every else None

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    trained.timesteps.append(int(self.num_timesteps))
                    trained.returns.append(float(info["episode"]["r"]))
            if self.next_eval is not None and self.num_timesteps >= self.next_eval:
                evaluate(int(self.num_timesteps))
                self.next_eval += every
            if trained.returns:
                self.bar.set_postfix(ret=f"{np.mean(trained.returns[-50:]):.3f}",
                                     err=f"{trained.curve[-1][2]:.1f}mm")  # fmt: skip
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    model.learn(total_timesteps=timesteps, callback=Progress())
    if trained.curve[-1][0] != model.num_timesteps:
        evaluate(int(model.num_timesteps))
    venv.close()
    save_trained(trained, out, meta)
    return trained


def save_trained(trained: TrainedPolicy, out: str | Path, meta: dict[str, Any]) -> None:
    """Write the policy file ``out`` (its last held-out error and the references' in its
    header), ``<out>.curve.csv`` and ``<out>.curve.png``."""
    out = Path(out)
    trained.policy.meta["eval_error_mm"] = round(trained.curve[-1][2], 2)
    references = {k: round(v.error_mm, 2) for k, v in trained.references.items()}
    trained.policy.meta["reference_error_mm"] = references
    trained.policy.save(out)
    write_curve(trained, out.with_suffix(".curve.csv"))
    plot_curve(trained, out.with_suffix(".curve.png"), meta)


def write_curve(trained: TrainedPolicy, path: Path) -> None:
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(["timesteps", "eval_return", "eval_error_mm"])
    writer.writerows((t, f"{r:.4f}", f"{e:.3f}") for t, r, e in trained.curve)
    for name, ref in trained.references.items():
        writer.writerow([f"reference:{name}", f"{ref.mean_return:.4f}", f"{ref.error_mm:.3f}"])
    atomic_write_bytes(path, text.getvalue().encode())


def plot_curve(trained: TrainedPolicy, path: Path, meta: dict[str, Any]) -> None:
    fig = new_figure(figsize=(10, 4), layout="constrained")
    left, right = fig.subplots(1, 2)
    if trained.returns:
        ret = np.asarray(trained.returns)
        window = max(1, min(200, len(ret) // 5))
        smooth = np.convolve(ret, np.ones(window) / window, mode="valid")
        left.plot(trained.timesteps, ret, ".", ms=2, alpha=0.2, label="episode return")
        left.plot(trained.timesteps[window - 1 :], smooth, lw=2, label=f"mean of {window}")
    if trained.losses:  # imitation: the fit's loss per epoch instead of returns
        seen, loss = zip(*trained.losses)
        left.plot(seen, loss, "o-", label="mean squared error to the oracle's action")
    xlabel = "labelled steps fitted (epochs × steps)" if trained.losses else "timesteps"
    left.set_xlabel(xlabel)
    left.set_ylabel("imitation loss" if trained.losses
                    else f"training return ({meta.get('reward', 'silver')} reward)")  # fmt: skip
    left.grid(alpha=0.3)
    left.legend(fontsize=8)
    if trained.curve:
        steps, _, errors = zip(*trained.curve)
        right.plot(steps, errors, "o-", label="policy (deterministic)")
    styles = {"mean": ("--", "proposals' mean"), "naive": (":", "naive (least silver of M)"),
              "start": ("--", "the pose it starts from"),
              "search": (":", f"golden search ({SEARCH_CANDIDATES} tried per step)"),
              "oracle": ("-.", "the same choosing by the true error"),
              "random part": ("-", "a random part each step")}  # fmt: skip
    for name, ref in trained.references.items():
        style, label = styles[name]
        right.axhline(ref.error_mm, ls=style, c="grey", label=f"{label}: {ref.error_mm:.1f}")
    right.set_xlabel(xlabel)
    right.set_ylabel(f"mean joint error on {meta.get('eval_frames', '?')} held-out frames (mm)")
    right.grid(alpha=0.3)
    right.legend(fontsize=8)
    kind = "pick-a-proposal" if meta["discrete"] else meta.get("action", "absolute")
    what = (f"{meta['regressor']} estimates" if meta["env"] == REFINE
            else f"{meta['regressor']} proposals, M={meta['samples']}")  # fmt: skip
    fig.suptitle(f"{meta.get('algo', 'ppo').upper()} on {meta['env']} ({kind}, {what})",
                 fontsize=9)  # fmt: skip
    save_figure(fig, path)
