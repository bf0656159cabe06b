"""Behaviour cloning of the privileged oracle: a residual policy taught where the labels are.

PPO with the ``error`` reward learns next to nothing at the budgets this project can
afford (the README's RL section): a layer is a one-step bandit with an 18-dimensional
continuous action, and the reward's gradient reaches the policy only through noisy
returns. In simulation the labels are known, so the best action of every step is known
too: :meth:`~handsearch.envs.HierarchicalPoseVectorEnv.oracle_actions`, the offset that
lands the layer on the labels (a teacher, as in teacher-student learning; only training
sees the labels). ``train_imitation`` rolls the native vector environment out on the
training frames, records each step's observation with the oracle's action and fits the
policy's action mean to it (masked mean squared error, Adam), then writes a policy file
that the ``rl`` optimizer loads like any other (``algo: "bc"``: the same actor-critic
network as PPO's; its critic is left untrained, and its action spread stays at
``log_std``, since imitation of a point teaches no spread).

The parents a step sees come from the roll-out's own actions, drawn as the ``rl``
optimizer draws its candidates: the proposals' mean jittered by ``explore`` of the
action range (0.135, e^-2, PPO's initial spread), so the policy is trained on the kind
of partial poses HSO hands it. Each frame is rolled out ``steps / (4 · frames)`` times,
with new proposal draws each time. Frames on which the environment finds no hand are
skipped and counted. The training frames should be frames the proposals' regressor was
not trained on (the shipped forest saw the first 40,000 of ``synthetic:third:train``):
on its own training frames its proposals are better than anywhere else, and the policy
would learn to correct them too little.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import handsearch.envs  # noqa: F401  (registers the environments)
from handsearch.hand.skeleton import LAYERS
from handsearch.rl.evaluate import evaluate_answers
from handsearch.rl.policy import HIERARCHICAL, PolicyFile, build_policy
from handsearch.rl.train import TrainedPolicy, joint_references, save_trained, vector_env
from handsearch.rl.vec_env import NativeVecEnv

__all__ = ["EXPLORE", "collect_oracle_steps", "train_imitation"]

#: How far the roll-out's actions stray from the proposals' mean (action units, e^-2).
EXPLORE = 0.135
#: Observations per minibatch of the fit.
BATCH = 256


def _usable_frames(env: Any, progress: bool) -> np.ndarray:
    """Indices of the frames whose records build (a hand found); the others end up in
    the cache's ``skipped``."""
    from tqdm import tqdm

    cache = env._cache
    frames = tqdm(range(cache.count), desc="frames", unit="frame", disable=not progress)
    return np.asarray([i for i in frames if cache.usable(i)], dtype=np.int64)


def collect_oracle_steps(
    env: Any, native: NativeVecEnv, frames: np.ndarray, steps: int, explore: float,
    rng: np.random.Generator, seed: int = 0, progress: bool = False,
) -> dict[str, np.ndarray]:  # fmt: skip
    """Roll ``env`` out on ``frames`` for about ``steps`` steps; per step the encoded
    observation (``depth``, ``state``), the oracle's action and the mask of the layer's
    coordinates (``action``, ``mask``: ``(S, 18)``)."""
    from tqdm import tqdm

    n, layers = env.num_envs, 4
    reps = max(1, -(-steps // (layers * len(frames))))
    depth, state, target, mask = [], [], [], []
    total = reps * (len(frames) // n) * n * layers
    bar = tqdm(total=min(total, steps), desc="oracle steps", unit="step", disable=not progress)
    seen = 0
    for rep in range(reps):
        order = rng.permutation(frames)
        for start in range(0, len(order) - n + 1, n):
            if seen >= steps:
                break
            obs, _ = env.reset(seed=seed + rep * len(order) + start,
                               options={"frame": order[start : start + n]})  # fmt: skip
            for layer in range(layers):  # every copy starts together, so all are at `layer`
                encoded = native.encode(obs)
                depth.append(encoded["depth"])
                state.append(encoded["state"])
                target.append(env.oracle_actions())
                coords = np.arange(target[-1].shape[1]) < 3 * len(LAYERS[layer])
                mask.append(np.broadcast_to(coords, target[-1].shape))
                jitter = explore * rng.standard_normal(target[-1].shape)
                obs, *_ = env.step(np.clip(jitter, -1.0, 1.0).astype(np.float32))
            seen += n * layers
            bar.update(n * layers)
    bar.close()
    if not depth:
        raise ValueError(f"no steps collected: {len(frames)} usable frames for {n} copies")
    return {"depth": np.concatenate(depth), "state": np.concatenate(state),
            "action": np.concatenate(target),
            "mask": np.concatenate(mask).astype(np.float32)}  # fmt: skip


def train_imitation(
    out: str | Path,
    *,
    regressor: str = "forest",
    samples: int = 16,
    data: str = "synthetic:third:train",
    frames: int = 2000,
    steps: int = 80_000,
    epochs: int = 8,
    n_envs: int = 64,
    seed: int = 0,
    explore: float = EXPLORE,
    log_std: float = -2.0,
    learning_rate: float = 3e-4,
    eval_data: str = "synthetic:third:test",
    eval_frames: int = 50,
    progress: bool = True,
) -> TrainedPolicy:
    """Fit a residual policy to the oracle's actions on ``frames`` frames of ``data`` and
    write the policy file ``out`` (with ``.curve.png`` and ``.curve.csv`` beside it).

    ``steps`` oracle-labelled steps are collected (each frame rolled out about
    ``steps / (4 · frames)`` times) and fitted for ``epochs`` passes. After every epoch
    the deterministic policy runs on ``eval_frames`` frames of ``eval_data`` (the curve's
    mean joint error; the policy kept is the last epoch's, not the best, so the curve
    selects nothing); the proposals' mean and naive sampling are its references.
    """
    if steps < 1 or epochs < 1 or n_envs < 1 or eval_frames < 1 or samples < 1:
        raise ValueError("steps, epochs, n_envs, eval_frames and samples must be >= 1")
    if not (np.isfinite(explore) and 0 <= explore <= 1):
        raise ValueError(f"explore must be in [0, 1], got {explore}")
    if not (np.isfinite(learning_rate) and 0 < learning_rate <= 1):
        raise ValueError(f"learning_rate must be in (0, 1], got {learning_rate}")
    if not (np.isfinite(log_std) and -20 <= log_std <= 2):
        raise ValueError(f"log_std must be in -20..2, got {log_std}")
    import torch
    from tqdm import tqdm

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = vector_env(n_envs, data, frames, regressor, samples, "error", "residual")
    native = NativeVecEnv(env, "image", spread=True)
    usable = _usable_frames(env, progress)
    if len(usable) < n_envs:
        raise ValueError(f"{len(usable)} of {frames} frames of {data} have a hand the "
                         f"environment finds; {n_envs} copies need at least as many")  # fmt: skip
    batch = collect_oracle_steps(env, native, usable, steps, explore, rng, seed, progress)
    meta = {"form": "image", "samples": samples, "discrete": False, "net_arch": [64, 64],
            "log_std_init": float(log_std), "features_dim": 128, "env": HIERARCHICAL,
            "regressor": regressor, "timesteps": len(batch["action"]), "seed": seed,
            "data": data, "frames": frames, "skipped_frames": len(env._cache.skipped), "algo": "bc",
            "action": "residual", "spread": True, "reward": "error", "teacher": "oracle_actions",
            "epochs": epochs, "explore": float(explore), "eval_data": eval_data,
            "eval_frames": eval_frames, "share_features": True,
            "learning_rate": float(learning_rate)}  # fmt: skip
    policy = build_policy(meta)
    trained = TrainedPolicy(PolicyFile(policy, meta))
    eval_env = vector_env(min(eval_frames, 25), eval_data, eval_frames, regressor, samples,
                           "error", "residual")  # fmt: skip
    references = joint_references(eval_env, eval_data, eval_frames, regressor, samples, "error")
    for name, (ref_env, ref_answers) in references.items():
        trained.references[name] = evaluate_answers(ref_env, ref_answers, eval_frames, seed=seed)

    def answers(obs: dict[str, np.ndarray]) -> np.ndarray:
        picks = trained.policy.candidates(native.encode(obs), 1, np.random.default_rng(0))
        return picks[:, 0].astype(np.float32)

    def evaluate(step: int) -> None:
        policy.eval()
        result = evaluate_answers(eval_env, answers, eval_frames, seed=seed)
        trained.curve.append((step, result.mean_return, result.error_mm))

    evaluate(0)
    tensors = {k: torch.as_tensor(v) for k, v in batch.items()}
    count = len(tensors["action"])
    optimiser = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    bar = tqdm(range(epochs), desc="BC", unit="epoch", disable=not progress)
    for epoch in bar:
        policy.train()
        order = torch.randperm(count)
        total = 0.0
        for start in range(0, count, BATCH):
            rows = order[start : start + BATCH]
            obs = {"depth": tensors["depth"][rows].float(), "state": tensors["state"][rows]}
            mean = policy.get_distribution(obs).distribution.mean
            weight = tensors["mask"][rows]
            loss = (((mean - tensors["action"][rows]) ** 2) * weight).sum() / weight.sum()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(rows)
        trained.losses.append(((epoch + 1) * count, total / count))
        evaluate((epoch + 1) * count)
        bar.set_postfix(loss=f"{total / count:.4f}", err=f"{trained.curve[-1][2]:.1f}mm")
    save_trained(trained, out, meta)
    return trained
