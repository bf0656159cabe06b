"""Hierarchical Sampling Optimization (Chapter 5.2): N chains × per-layer search, golden pick.

For each of N chains and each layer l, the regressor proposes a distribution over the
layer's joints conditioned on the chain's earlier layers; M samples are drawn and the
optimizer searches them against the silver energy with a budget of M evaluations
(eq. 5.1); the N full poses are scored by the golden energy and the best is returned
(eq. 5.2). Everything is batched across chains: one regressor call and one optimizer
call per layer serve all chains of all frames.

Three modes of a layer:

* search (default) — M samples, then the optimizer on the silver energy;
* ``silver=False`` — each chain takes one sample per layer and the N full poses go
  straight to golden selection (what Chapter 5.5 recommends for good proposals);
* ``optimizer=None`` — deterministic: the proposal's mean, one chain (the HierCNN /
  HierForest / holistic baselines of Table 5.1).

The search space is the layer's joint positions in normalised crop coordinates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from handsearch.data.frame import Frame
from handsearch.energy import GoldenEnergy, SilverEnergy
from handsearch.hand.skeleton import LAYERS, NUM_JOINTS
from handsearch.optimizers import BatchProblem, Optimizer, minimize_batch
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.inputs import CropBatch

__all__ = ["HSO", "Estimate"]


@dataclass
class Estimate:
    """The result for one frame: the chosen pose, every chain's pose and their energies.

    ``pose`` ``(21, 3)`` mm (camera frame), ``chains`` ``(N, 21, 3)`` mm, ``silver``
    ``(N, 4)`` the best silver energy each chain reached per layer (NaN where no
    search ran), ``golden`` ``(N,)``, ``best`` the chosen chain, ``seconds`` the time
    per stage for the batch this frame was in, divided by its frame count.
    """

    pose: np.ndarray
    chains: np.ndarray
    silver: np.ndarray
    golden: np.ndarray
    best: int
    seconds: dict[str, float] = field(default_factory=dict)


class HSO:
    """The HSO pipeline around a regressor and an optimizer.

    ``chains`` is N, ``samples`` M (also each layer's silver budget per chain);
    ``optimizer`` a registered name, an instance, or None for the deterministic
    regressor; ``silver=False`` skips the per-layer search.
    """

    def __init__(
        self,
        regressor: Regressor,
        optimizer: str | Optimizer | None = "pso",
        *,
        chains: int = 100,
        samples: int = 150,
        silver: bool = True,
        optimizer_options: dict[str, Any] | None = None,
        energy_space: str = "crop",
    ) -> None:
        if chains < 1 or samples < 1:
            raise ValueError(f"chains and samples must be >= 1, got N={chains}, M={samples}")
        self.regressor = regressor
        self.optimizer = optimizer
        self.deterministic = optimizer is None and silver
        self.chains = 1 if self.deterministic else int(chains)
        self.samples, self.silver = int(samples), bool(silver)
        self.optimizer_options = dict(optimizer_options or {})
        self.energy_space = energy_space

    def estimate(self, frames: list[Frame], rng: np.random.Generator | int) -> list[Estimate]:
        """Estimate the pose of each frame (one batch: one regressor call per layer)."""
        rng = np.random.default_rng(rng)
        times: dict[str, float] = {"crop": 0.0, "propose": 0.0, "search": 0.0, "golden": 0.0}
        t0 = time.perf_counter()
        batch = CropBatch.from_frames(frames)
        silvers = [SilverEnergy(f, space=self.energy_space, crop=c)
                   for f, c in zip(frames, batch.crops)]  # fmt: skip
        times["crop"] += time.perf_counter() - t0
        n, chains = len(frames), self.chains
        fixed = np.zeros((n, chains, NUM_JOINTS, 3))
        best_silver = np.full((n, chains, 4), np.nan)
        for layer, ids in enumerate(LAYERS):
            t0 = time.perf_counter()
            proposal = self.regressor.propose(batch, Context(layer, fixed))
            times["propose"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            if self.deterministic:
                x = proposal.mean
            elif not self.silver:
                x = proposal.sample(1, rng)[:, :, 0]
            else:
                x, f = self._search(batch, silvers, proposal.sample(self.samples, rng), ids, rng)
                best_silver[:, :, layer] = f
            fixed[:, :, list(ids)] = x.reshape(n, chains, len(ids), 3)
            times["search"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        poses = batch.to_xyz(fixed)  # (n, chains, 21, 3) mm
        results = []
        for b, frame in enumerate(frames):
            if chains == 1:
                golden = np.full(1, np.nan)
            else:
                golden = GoldenEnergy(frame, space=self.energy_space, crop=batch.crops[b])(poses[b])
            best = int(np.nanargmin(golden)) if chains > 1 else 0
            results.append(Estimate(poses[b, best], poses[b], best_silver[b], golden, best))
        times["golden"] += time.perf_counter() - t0
        for r in results:
            r.seconds = {k: v / n for k, v in times.items()}
        return results

    def _search(
        self,
        batch: CropBatch,
        silvers: list[SilverEnergy],
        samples: np.ndarray,
        ids: tuple[int, ...],
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The optimizer on every chain's layer problem: best points ``(n, N, d)``, energies."""
        n, chains, m, d = samples.shape
        k = len(ids)

        def energy(x: np.ndarray) -> np.ndarray:  # (n*N, P, d) crop uvd -> (n*N, P)
            p = x.shape[1]
            per_frame = x.reshape(n, chains * p, k, 3)
            out = np.empty((n, chains * p))
            for b in range(n):
                out[b] = silvers[b].from_crop(per_frame[b], ids)
            return out.reshape(n * chains, p)

        flat = samples.reshape(n * chains, m, d)
        scale = np.maximum(flat.std(axis=1), 1e-3)  # the proposal's own spread per coordinate
        problem = BatchProblem(energy=energy, initial=flat, scale=scale)
        results = minimize_batch(self.optimizer, problem, self.samples, rng,
                                 **self.optimizer_options)  # fmt: skip
        x = np.stack([r.x for r in results]).reshape(n, chains, d)
        f = np.array([r.f for r in results]).reshape(n, chains)
        return x, f
