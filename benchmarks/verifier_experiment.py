"""Experiment (issue 17): does a learned verifier pick better HSO chains than the golden energy?

    python benchmarks/verifier_experiment.py [--train 600] [--test 100] [--epochs 6] [--out DIR]

After Krull et al. (2015), learn to compare the observed crop with a rendering of a
hypothesis. Stage 1 runs HS_CO_P (N = 100, M = 150, the shipped models) on training
frames (the first ``--train`` of ``synthetic:third:train``) and on the first
``--test`` frames of the built-in test set, keeping every chain. Stage 2 renders every
chain's sphere model into its frame's crop. Stage 3 trains a small CNN on
``[observed, rendered, observed − rendered]`` to predict a chain's mean joint error
*relative to its frame* (minus the frame's median chain error: only the ranking within
a frame matters for a pick). On the test frames it reports the mean joint error of the
golden pick, the verifier's pick, the mean of the verifier's best k chains, the best
chain (the oracle) and the median chain, and the cost per hypothesis. Prints JSON and
writes it to ``DIR/verifier.json``. Not a shipped model: the measurement that says
whether ``handsearch train verifier`` is worth building.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from handsearch.data.sources import load_frames
from handsearch.localize.centers import resolve_center
from handsearch.regressors.inputs import CropBatch
from handsearch.render.poses import render_poses
from handsearch.search.variants import build


def chains_of(spec: str, count: int, seed: int) -> dict[str, np.ndarray]:
    """Observed crops (F, 64, 64), rendered chains (F, N, 64, 64), their errors (F, N),
    golden energies (F, N), the chains (F, N, 21, 3) mm and the labels (F, 21, 3).

    Chains are rendered with the default hand shape, as the golden energy sees them.
    """
    frames = list(load_frames(spec, count))
    hso, _ = build("HS_CO_P", chains=100, samples=150)
    centers = resolve_center("refined").centers(frames, list(range(len(frames))))
    batch = CropBatch.from_frames(frames, centers=centers)
    observed, rendered, errors, golden, chains = [], [], [], [], []
    for start in range(0, len(frames), 20):
        part = frames[start : start + 20]
        for i, (frame, est) in enumerate(zip(part, hso.estimate(part, rng=seed + start))):
            crop = batch.crops[start + i]
            depth, _ = render_poses(est.chains, crop.crop_camera)
            observed.append(batch.images[start + i])
            rendered.append(crop.normalize_depth(depth))
            errors.append(np.linalg.norm(est.chains - frame.joints, axis=-1).mean(axis=-1))
            golden.append(est.golden)
            chains.append(est.chains)
        print(f"{spec}: {start + len(part)}/{len(frames)} frames", flush=True)
    return {"observed": np.stack(observed), "rendered": np.stack(rendered),
            "errors": np.stack(errors), "golden": np.stack(golden), "chains": np.stack(chains),
            "truth": np.stack([fr.joints for fr in frames])}  # fmt: skip


class Verifier(nn.Module):
    """Three channels in (observed, rendered, difference), one relative error (mm) out."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(64 * 16, 128), nn.ReLU(), nn.Linear(128, 1),
        )  # fmt: skip

    def forward(self, observed: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
        return self.net(torch.stack([observed, rendered, observed - rendered], 1)).squeeze(1)


def predict(model: Verifier, observed: np.ndarray, rendered: np.ndarray) -> np.ndarray:
    """Predicted relative errors (F, N) of every chain of every frame."""
    f, n = rendered.shape[:2]
    out = np.empty((f, n), dtype=np.float32)
    with torch.no_grad():
        for i in range(f):
            obs = torch.as_tensor(observed[i])[None].expand(n, -1, -1)
            out[i] = model(obs, torch.as_tensor(rendered[i])).numpy()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=int, default=600, help="training frames")
    parser.add_argument("--test", type=int, default=100, help="test frames")
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--out", default="runs/verifier")
    args = parser.parse_args()
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    t0 = time.time()
    train = chains_of("synthetic:third:train", args.train, seed=1000)
    test = chains_of("synthetic:third:test", args.test, seed=0)
    stage1 = time.time() - t0

    obs, ren, err = train["observed"], train["rendered"], train["errors"]
    target = err - np.median(err, axis=1, keepdims=True)
    f, n = err.shape
    model = Verifier()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    t1 = time.time()
    for epoch in range(args.epochs):
        order = rng.permutation(f * n)
        total = 0.0
        for first in range(0, f * n, 256):
            idx = order[first : first + 256]
            fi, ci = idx // n, idx % n
            pred = model(torch.as_tensor(obs[fi]), torch.as_tensor(ren[fi, ci]))
            loss = nn.functional.smooth_l1_loss(
                pred, torch.as_tensor(target[fi, ci], dtype=torch.float32)
            )
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
        print(f"epoch {epoch + 1}: loss {total / (f * n):.3f}", flush=True)
    train_seconds = time.time() - t1

    obs, ren, err, golden = test["observed"], test["rendered"], test["errors"], test["golden"]
    t2 = time.time()
    score = predict(model, obs, ren)
    per_hypothesis_us = (time.time() - t2) / score.size * 1e6
    rows = np.arange(len(err))
    ranked = np.argsort(score, axis=1)
    both = np.argsort(np.argsort(score, axis=1), axis=1) + np.argsort(np.argsort(golden, axis=1),
                                                                       axis=1)  # fmt: skip
    combined = np.argsort(both, axis=1, kind="stable")  # the sum of the two within-frame ranks
    result = {
        "train_frames": args.train, "test_frames": args.test, "chains": n,
        "epochs": args.epochs,
        "golden_pick_mm": float(err[rows, np.argmin(golden, axis=1)].mean()),
        "verifier_pick_mm": float(err[rows, ranked[:, 0]].mean()),
        "verifier_top_k_mean_mm": {
            k: float(np.linalg.norm(np.take_along_axis(test["chains"], ranked[:, :k, None, None],
                                                       axis=1).mean(axis=1) - test["truth"],
                                    axis=-1).mean()) for k in (5, 10, 20)},
        "golden_top_k_mean_mm": {
            k: float(np.linalg.norm(np.take_along_axis(
                test["chains"], np.argsort(golden, axis=1)[:, :k, None, None], axis=1
            ).mean(axis=1) - test["truth"], axis=-1).mean()) for k in (5, 10, 20)},
        "combined_pick_mm": float(err[rows, combined[:, 0]].mean()),
        "combined_top_k_mean_mm": {
            k: float(np.linalg.norm(np.take_along_axis(test["chains"], combined[:, :k, None, None],
                                                       axis=1).mean(axis=1) - test["truth"],
                                    axis=-1).mean()) for k in (5, 10, 20)},
        "best_chain_mm": float(err.min(axis=1).mean()),
        "median_chain_mm": float(np.median(err, axis=1).mean()),
        "rank_correlation_within_frame": float(np.mean([
            np.corrcoef(np.argsort(np.argsort(score[i])), np.argsort(np.argsort(err[i])))[0, 1]
            for i in rows])),
        "golden_rank_correlation_within_frame": float(np.mean([
            np.corrcoef(np.argsort(np.argsort(golden[i])), np.argsort(np.argsort(err[i])))[0, 1]
            for i in rows])),
        "verifier_us_per_hypothesis": per_hypothesis_us,
        "stage1_seconds": stage1, "train_seconds": train_seconds,
    }  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "verifier.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
