"""PPO in one file (plain PyTorch, no Stable-Baselines3) on the native vector HierarchicalPose-v0.

    python examples/cleanrl_ppo.py [--total-timesteps 50000] [--num-envs 16] [--proposals cnn]

The reference for researchers who write their own algorithm, laid out as CleanRL lays
out its single-file agents: arguments, a small actor-critic, a rollout buffer, GAE, the
clipped surrogate objective, and an evaluation at the end. It trains against
``gym.make_vec("handsearch/HierarchicalPose-v0", ...)`` directly — all copies stepped as
arrays — with residual actions (offsets from the proposals' mean, ±3σ) and the
privileged ``error`` reward (how much closer to the labels than the proposals' mean)
on the built-in training frames, and reports the mean joint error on held-out test
frames against the proposals' mean (the regressor's word), both printed as
``heldout_error_mm`` and ``reference_error_mm``.

The observation is reduced to what a small MLP can read: the depth crop pooled to
16 × 16, the joints fixed so far, the layer, and the proposals' mean and spread.
The native environment autoresets on the step after an episode ends (Gymnasium's
``NEXT_STEP`` mode); that step's transition is masked out of the loss.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import handsearch.envs  # noqa: F401  (registers the environments)
from handsearch.rl.evaluate import evaluate_answers, mean_answers


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--total-timesteps", type=int, default=50_000)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--num-steps", type=int, default=32, help="steps per copy per rollout")
    p.add_argument("--proposals", default="cnn", help="regressor whose proposals are observed")
    p.add_argument("--frames", type=int, default=2000, help="training frames")
    p.add_argument("--eval-frames", type=int, default=50, help="held-out test frames")
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--clip-coef", type=float, default=0.2)
    p.add_argument("--vf-coef", type=float, default=0.5)
    p.add_argument("--max-grad-norm", type=float, default=0.5)
    p.add_argument("--init-log-std", type=float, default=-1.5)
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args()


def features(obs: dict[str, np.ndarray]) -> torch.Tensor:
    """Pooled depth (256), fixed joints (63 + 21), layer one-hot (4), proposals' mean/std (36)."""
    depth = torch.as_tensor(obs["depth"], dtype=torch.float32)[:, None]
    pooled = F.avg_pool2d(depth, 4).flatten(1)
    n = depth.shape[0]
    layer = F.one_hot(torch.as_tensor(obs["layer"], dtype=torch.int64), 4).float()
    rest = [torch.as_tensor(obs[k], dtype=torch.float32).reshape(n, -1)
            for k in ("pose", "fixed", "proposal_mean", "proposal_std")]  # fmt: skip
    return torch.cat([pooled, layer, *rest], dim=1)


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias: float = 0.0) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


class Agent(nn.Module):
    def __init__(self, n_in: int, n_act: int, init_log_std: float) -> None:
        super().__init__()

        def mlp(out: int, std: float) -> nn.Sequential:
            return nn.Sequential(layer_init(nn.Linear(n_in, 128)), nn.Tanh(),
                                 layer_init(nn.Linear(128, 128)), nn.Tanh(),
                                 layer_init(nn.Linear(128, out), std=std))  # fmt: skip

        self.critic = mlp(1, 1.0)
        self.actor_mean = mlp(n_act, 0.01)  # starts at the proposals' mean
        self.actor_logstd = nn.Parameter(torch.full((1, n_act), init_log_std))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        dist = torch.distributions.Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(-1), dist.entropy().sum(-1), self.value(x)


def main() -> None:
    args = parse_args()
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    make = {"regressor": args.proposals, "action": "residual", "reward": "error"}
    envs = gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=args.num_envs,
                        split="train", frames=args.frames, **make)  # fmt: skip
    n, t = args.num_envs, args.num_steps
    obs, _ = envs.reset(seed=args.seed)
    x = features(obs)
    n_act = envs.single_action_space.shape[0]
    agent = Agent(x.shape[1], n_act, args.init_log_std)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    xs = torch.zeros((t, n, x.shape[1]))
    actions = torch.zeros((t, n, n_act))
    logprobs, rewards, values = torch.zeros((t, n)), torch.zeros((t, n)), torch.zeros((t, n))
    dones, valid = torch.zeros((t, n)), torch.zeros((t, n))
    done = torch.zeros(n)  # the copy's episode ended at the previous step: this one resets
    returns, episode = [], np.zeros(n)
    iterations = max(1, args.total_timesteps // (n * t))
    start = time.time()
    for iteration in range(1, iterations + 1):
        for step in range(t):
            xs[step], valid[step] = x, 1.0 - done  # an autoreset step teaches nothing
            with torch.no_grad():
                action, logprob, _, value = agent.act(x)
            actions[step], logprobs[step], values[step] = action, logprob, value
            obs, reward, terminated, truncated, _ = envs.step(action.clamp(-1, 1).numpy())
            episode += reward
            ended = np.logical_or(terminated, truncated)
            returns.extend(episode[ended].tolist())
            episode[ended] = 0.0
            rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
            done = torch.as_tensor(ended, dtype=torch.float32)
            dones[step] = done
            x = features(obs)
        with torch.no_grad():  # generalised advantage estimation, episodes cut at dones
            next_value = agent.value(x)
            advantages = torch.zeros((t, n))
            last = torch.zeros(n)
            for step in reversed(range(t)):
                following = next_value if step == t - 1 else values[step + 1]
                keep = 1.0 - dones[step]
                delta = rewards[step] + args.gamma * following * keep - values[step]
                last = delta + args.gamma * args.gae_lambda * keep * last
                advantages[step] = last
            targets = advantages + values
        b_x, b_a = xs.reshape(n * t, -1), actions.reshape(n * t, -1)
        b_logp, b_adv, b_ret = logprobs.reshape(-1), advantages.reshape(-1), targets.reshape(-1)
        b_valid = valid.reshape(-1)
        order = rng.permutation(n * t)
        size = max(1, (n * t) // args.minibatches)
        for _ in range(args.update_epochs):
            for first in range(0, n * t, size):
                mb = torch.as_tensor(order[first : first + size])
                w = b_valid[mb]
                _, logp, _, value = agent.act(b_x[mb], b_a[mb])
                ratio = (logp - b_logp[mb]).exp()
                adv = b_adv[mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                surrogate = torch.max(
                    -adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                )
                pg_loss = (surrogate * w).sum() / w.sum().clamp(min=1)
                v_loss = (((value - b_ret[mb]) ** 2) * w).sum() / w.sum().clamp(min=1)
                loss = pg_loss + args.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
        recent = np.mean(returns[-100:]) if returns else float("nan")
        print(
            f"iteration {iteration}/{iterations} steps {iteration * n * t} "
            f"return {recent:.4f} sps {iteration * n * t / (time.time() - start):.0f}"
        )

    test = gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=min(25, args.eval_frames),
                        split="test", frames=args.eval_frames, **make)  # fmt: skip

    def policy(o: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            return agent.actor_mean(features(o)).clamp(-1, 1).numpy()

    heldout = evaluate_answers(test, policy, args.eval_frames, seed=args.seed)
    reference = evaluate_answers(test, mean_answers(test), args.eval_frames, seed=args.seed)
    print(f"heldout_error_mm {heldout.error_mm:.2f} reference_error_mm {reference.error_mm:.2f}")


if __name__ == "__main__":
    main()
