"""Training a verifier on HSO's hypotheses, and ``handsearch train verifier``.

The frames are split (by frame, seeded) into training and validation frames. Each
minibatch is hypotheses of training frames; the loss is the smooth-L1 distance of the
predicted from the true relative error (a hypothesis' mean joint error minus its
frame's median). The validation score is what the verifier is for: the mean joint
error of the hypothesis it picks in each validation frame (the golden energy's pick
on the same frames is reported beside it). The epoch loop, early stop and cosine
schedule are the regressors' (:func:`handsearch.regressors.fit_loop.fit_epochs`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from handsearch.data.shards import atomic_write_bytes
from handsearch.data.sources import load_frames
from handsearch.regressors.fit_loop import TrainLog, fit_epochs
from handsearch.verify.hypotheses import Hypotheses, collect_hypotheses
from handsearch.verify.verifier import Verifier

__all__ = ["VerifierConfig", "pick_errors", "run_verifier_training", "train_verifier"]

#: The training frames of ``handsearch train verifier`` without ``--data``.
DEFAULT_DATA = "synthetic:third:train"


@dataclass
class VerifierConfig:
    """Options of a verifier training run (defaults sized for a 2-core CPU)."""

    epochs: int = 16
    batch_size: int = 256
    lr: float = 1e-3
    val_fraction: float = 0.1
    patience: int = 5
    width: int = 16
    lr_schedule: str = "cosine"

    def __post_init__(self) -> None:
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")


def pick_errors(verifier: Verifier, hypotheses: Hypotheses) -> dict[str, float]:
    """Mean joint error (mm) of the verifier's pick, the golden energy's pick, the best and
    the median hypothesis, over the frames of ``hypotheses``."""
    picks = np.array([
        int(np.argmin(verifier.score(obs, ren.astype(np.float32))))
        for obs, ren in zip(hypotheses.observed, hypotheses.rendered)
    ])  # fmt: skip
    rows = np.arange(len(hypotheses))
    errors = hypotheses.errors
    return {"verifier_pick_mm": float(errors[rows, picks].mean()),
            "golden_pick_mm": float(errors[rows, np.nanargmin(hypotheses.golden, axis=1)].mean()),
            "best_mm": float(errors.min(axis=1).mean()),
            "median_mm": float(np.median(errors, axis=1).mean())}  # fmt: skip


def train_verifier(
    hypotheses: Hypotheses,
    config: VerifierConfig | None = None,
    *,
    seed: int = 0,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
) -> tuple[Verifier, TrainLog, dict[str, float]]:
    """A verifier trained on ``hypotheses``; its log and its validation frames' picks.

    Needs at least two frames (one to validate on) and two hypotheses per frame.
    """
    config = config or VerifierConfig()
    frames, chains = hypotheses.errors.shape
    if frames < 2 or chains < 2:
        raise ValueError(f"a verifier needs >= 2 frames of >= 2 hypotheses, got {frames} x "
                         f"{chains}")  # fmt: skip
    order = np.random.default_rng(seed).permutation(frames)
    n_val = min(frames - 1, max(1, round(config.val_fraction * frames)))
    val = hypotheses.subset(np.sort(order[:n_val]))
    train = hypotheses.subset(np.sort(order[n_val:]))
    target = torch.from_numpy(train.errors - np.median(train.errors, axis=1, keepdims=True))
    observed = torch.from_numpy(train.observed)
    rendered = torch.from_numpy(train.rendered)
    verifier = Verifier(width=config.width, seed=seed)
    net = verifier.build()
    verifier.net_ = net

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        frame, chain = idx // chains, idx % chains
        pred = net(observed[frame], rendered[frame, chain].float())
        return F.smooth_l1_loss(pred, target[frame, chain])

    def validate() -> tuple[float, np.ndarray]:
        picked = pick_errors(verifier, val)["verifier_pick_mm"]
        return picked, np.array([picked])

    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    log = fit_epochs(net, optimizer, batch_loss, validate, frames=len(train) * chains,
                     epochs=config.epochs, batch_size=config.batch_size,
                     patience=config.patience, generator=torch.Generator().manual_seed(seed),
                     log=TrainLog(), progress=progress, lr_schedule=config.lr_schedule)  # fmt: skip
    return verifier, log, {**pick_errors(verifier, val), "frames": len(val)}


def run_verifier_training(
    out: str | Path,
    *,
    data: str | None = None,
    frames: int = 1000,
    config: VerifierConfig | None = None,
    variant: str = "HS_CO_P+R",
    seed: int = 0,
    command: str = "",
    on_frame: Callable[[], None] | None = None,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
) -> dict:
    """``handsearch train verifier``: hypotheses of ``frames`` frames of ``data`` (default
    the built-in training frames), a verifier trained on them, written to ``out`` with
    ``out.card.json``; returns the card.

    The hypotheses are ``variant``'s chains: by default HS_CO_P+R's, drawn at the
    proposals' full spread, diverse enough to learn from. HS_CO_P's (drawn at 0.25 of
    it) lie so near one another (best 7.86, median 9.47 mm on 100 held-out frames) that
    a verifier trained on them learned nothing: its held-out pick 9.51 mm.
    """
    config = config or VerifierConfig()
    spec = data or DEFAULT_DATA
    t0 = time.perf_counter()
    loaded = list(load_frames(spec, frames or None))
    hypotheses = collect_hypotheses(loaded, variant=variant, seed=seed, on_frame=on_frame)
    collect_seconds = time.perf_counter() - t0
    t1 = time.perf_counter()
    verifier, log, held_out = train_verifier(hypotheses, config, seed=seed, progress=progress)
    train_seconds = time.perf_counter() - t1
    verifier.save(out)
    card = {
        "name": "verifier",
        "file": Path(out).name,
        "kind": "learned verifier (Krull et al., 2015): relative joint error of a rendered "
                "hypothesis",
        "command": command,
        "training_data": {"data": spec, "frames": len(loaded), "hypotheses_of": variant,
                          "chains_per_frame": int(hypotheses.errors.shape[1])},
        "options": asdict(config),
        "seed": seed,
        "best_epoch": log.best_epoch + 1,
        "validation_pick_mm_per_epoch": [round(v[0], 3) for v in log.val_mm],
        "validation": {k: round(v, 3) if isinstance(v, float) else v
                       for k, v in held_out.items()},
        "collect_seconds": round(collect_seconds, 1),
        "train_seconds": round(train_seconds, 1),
        "size_bytes": Path(out).stat().st_size,
    }  # fmt: skip
    atomic_write_bytes(f"{out}.card.json", (json.dumps(card, indent=1) + "\n").encode())
    return card
