"""Training the centre refiner: crops at depth-only and jittered centres, offsets to the hand.

For every labelled frame the examples are crops at several start centres: the
depth-only estimate (what the first refinement step sees at inference) and one start
per ``jitter_mm`` value drawn around the reference point with that standard
deviation per axis (what the later steps see, and what a poor start looks like), so
the network learns to converge from both. The widest (120 mm) puts many starts on
the forearm or beside the hand with little of it in the crop: without it, a network
precise near the hand walked away from such a start, step after step (a 25,000-frame
run ended 674 mm off on one egocentric test frame whose depth start was 224 mm off).
The target of each is the reference point in the crop's normalised uvd
(= reference point − current centre, in units of the cube half-size).
Augmentation: in-plane rotation and scale of the crop about its centre, applied to
the target's u, v alike. Held-out frames are refined as at
inference — from the depth-only centre, ``iterations`` steps, re-cropping each time —
and the mean distance of the result from the reference point is the early-stopping
score (:func:`handsearch.regressors.fit_loop.fit_epochs`, the loop every network
trainer shares).

A **fine stage** (``base=`` a trained refiner; ``LocalizerConfig.fine_stage()``) is
trained the same way on other starts: where the base leaves each frame (its full
refinement from the depth estimate: what the fine stage sees at inference) and the
reference point jittered by a few millimetres; it reads a smaller cube, and the
result is the base with this stage as its ``fine`` (one model file; held-out frames
are scored through both).

:func:`run_localizer_training` is ``handsearch train localizer``: the data (by default
realistic synthetic frames, third-person and egocentric alternating, seed 1),
the training run, the model file and its card.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from handsearch.camera import Camera, Crop, estimate_hand_center
from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.data.sources import load_frames
from handsearch.data.synthetic import SyntheticConfig, generate_frame
from handsearch.localize.reference import frame_label, reference_point
from handsearch.localize.refiner import CenterRefiner
from handsearch.regressors.fit_loop import TrainLog, fit_epochs
from handsearch.regressors.transforms import rotation

__all__ = [
    "LocalizerConfig",
    "LocalizerTraining",
    "RealisticFrames",
    "center_errors",
    "run_localizer_training",
    "train_localizer",
]

#: The training seed of the synthetic sets (never 7, the test seed).
TRAIN_SEED = 1
#: The seed of a fine stage's frames: frames the first stage never trained on, so that
#: its starts are placed as on new frames.
FINE_SEED = 2


@dataclass
class LocalizerConfig:
    """Options of a refiner training run (defaults sized for a 2-core CPU)."""

    epochs: int = 30
    batch_size: int = 128
    lr: float = 1e-3
    patience: int = 5
    jitter_mm: tuple[float, ...] = (8.0, 25.0, 60.0, 120.0)
    rotate_deg: float = 45.0
    scale: tuple[float, float] = (0.9, 1.1)
    val_fraction: float = 0.1
    max_val_frames: int = 300
    width: int = 16
    hidden: int = 128
    cube_mm: float = 250.0
    iterations: int = 6
    huber_mm: float = 5.0
    lr_schedule: str = "cosine"
    blocks: int = 2
    norm: bool = True
    max_shift_mm: float | None = None
    #: a frame stops once a step moved it less than this (after ``min_iterations``)
    stop_mm: float | None = 10.0
    min_iterations: int = 2

    @classmethod
    def fine_stage(cls, **overrides: object) -> LocalizerConfig:
        """A fine stage's options: starts a few mm off, a 160 mm cube, 2 steps within 30 mm."""
        options: dict = dict(
            jitter_mm=(3.0, 8.0, 16.0), cube_mm=160.0, iterations=2, max_shift_mm=30.0,
            stop_mm=None,
        )  # fmt: skip
        return cls(**{**options, **overrides})


@dataclass
class LocalizerTraining:
    """A finished run: the refiner, the per-epoch log, the held-out frames' centre errors."""

    refiner: CenterRefiner
    log: TrainLog
    train_frames: int
    val_frames: int
    depth_errors: np.ndarray  # (V,) mm, the depth-only centre of each held-out frame
    refined_errors: np.ndarray  # (V,) mm, after the refinement
    val_views: list[str | None] = field(default_factory=list)
    val_depths: list[np.ndarray] = field(default_factory=list, repr=False)
    val_cameras: list[Camera] = field(default_factory=list, repr=False)
    val_references: np.ndarray | None = field(default=None, repr=False)


class RealisticFrames(Sequence[Frame]):
    """Realistic synthetic frames, views alternating: frame ``i`` has view ``views[i % k]``.

    Frame ``i`` is drawn from ``default_rng([seed, i])`` with
    ``SyntheticConfig.realistic(views[i % k])`` — a forearm of 0-300 mm, per-bone hand
    shape, a real-sensor preset and a background plane in 30 % of the frames, the
    built-in data's recipe — so every frame has its own random stream (no two views
    share a pose) and the first frames are the same for any length.
    """

    def __init__(
        self, frames: int, views: Sequence[str] = ("third", "ego"), seed: int = TRAIN_SEED
    ) -> None:
        if frames < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        self.frames, self.views, self.seed = int(frames), tuple(views), int(seed)
        self.configs = [SyntheticConfig.realistic(v) for v in self.views]
        self.camera: Camera = self.configs[0].camera

    def __len__(self) -> int:
        return self.frames

    def __getitem__(self, index: int) -> Frame:  # type: ignore[override]
        if not -self.frames <= index < self.frames:
            raise IndexError(f"frame {index} is out of range: {self.frames} frames")
        index %= self.frames
        frame = generate_frame(
            self.configs[index % len(self.configs)], np.random.default_rng([self.seed, index])
        )
        frame.meta.update(seed=self.seed, index=index)
        return frame

    def __iter__(self) -> Iterator[Frame]:
        return (self[i] for i in range(self.frames))

    def describe(self) -> str:
        """The card's words for this data."""
        views = ", ".join(f"{v} for i % {len(self.views)} == {k}" for k, v in enumerate(self.views))
        return (
            f"realistic synthetic (forearm, hand shape, sensor presets, background): frame i "
            f"is SyntheticConfig.realistic(V) drawn from default_rng([{self.seed}, i]), "
            f"V = {views}"
        )


def _starts(
    depth: np.ndarray,
    camera: Camera,
    ref: np.ndarray,
    cfg: LocalizerConfig,
    rng: np.random.Generator,
    base: CenterRefiner | None = None,
) -> np.ndarray:
    """The start centres of one frame: the depth-only estimate (or where ``base``
    leaves the frame), then one per jitter."""
    first = estimate_hand_center(depth, camera)
    starts = [first if base is None else base.refine(depth, camera, start=first[None])]
    for sigma in cfg.jitter_mm:
        start = ref + rng.normal(0.0, sigma, 3)
        start[2] = max(start[2], 1.0)  # in front of the camera
        starts.append(start)
    return np.stack(starts)


def center_errors(
    refiner: CenterRefiner,
    depths: Sequence[np.ndarray],
    cameras: Sequence[Camera],
    references: np.ndarray,
    *,
    iterations: int | None = None,
    chunk: int = 256,
) -> np.ndarray:
    """Distance (mm) from the reference point of each frame's refined centre (depth start)."""
    out = []
    for lo in range(0, len(depths), chunk):
        centers = refiner.refine(
            np.stack(depths[lo : lo + chunk]), cameras[lo : lo + chunk], iterations=iterations
        )
        out.append(np.linalg.norm(centers - references[lo : lo + chunk], axis=1))
    return np.concatenate(out)


def _augment(
    images: torch.Tensor, targets: torch.Tensor, cfg: LocalizerConfig, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotate and scale crops ``(B, 1, S, S)`` about their centre, and the targets' u, v alike."""
    n = images.shape[0]
    angle = (torch.rand(n, generator=gen) * 2 - 1) * math.radians(cfg.rotate_deg)
    lo, hi = cfg.scale
    scale = lo + torch.rand(n, generator=gen) * (hi - lo)
    rot = rotation(angle)  # x' = s R x
    inv = rot.transpose(1, 2) / scale[:, None, None]
    affine = torch.cat([inv, torch.zeros(n, 2, 1)], dim=2)
    grid = F.affine_grid(affine, list(images.shape), align_corners=False)
    warped = (
        F.grid_sample(images - 1, grid, mode="nearest", padding_mode="zeros", align_corners=False)
        + 1
    )
    uv = scale[:, None] * torch.einsum("nij,nj->ni", rot, targets[:, :2])
    return warped, torch.cat([uv, targets[:, 2:]], dim=1)


def train_localizer(
    frames: Sequence[Frame],
    *,
    config: LocalizerConfig | None = None,
    seed: int | np.random.Generator = 0,
    checkpoint: str | Path | None = None,
    on_frame: Callable[[], None] | None = None,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
    base: CenterRefiner | None = None,
) -> LocalizerTraining:
    """Train a :class:`CenterRefiner` on labelled frames; see the module docstring.

    With ``base``, the network trained is a fine stage and the result is ``base`` with
    it as ``fine`` (``base`` itself is left as it is). Holds out ``val_fraction`` of
    the frames (at most ``max_val_frames``, at least one); writes the best model so far
    to ``checkpoint`` after each improvement. ``on_frame()`` is called after each frame
    is cropped, ``progress(epoch, loss, [median, p90] mm)`` after each epoch. Frames
    without joint labels are refused by name.
    """
    cfg = config or LocalizerConfig()
    rng = np.random.default_rng(seed)
    torch_seed = int(rng.integers(2**31))
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    n = len(frames)
    if n < 2:
        raise ValueError(f"training the localizer needs at least 2 labelled frames, got {n}")
    n_val = min(cfg.max_val_frames, max(1, round(cfg.val_fraction * n)))
    held_out = set(rng.permutation(n)[:n_val].tolist())
    refiner = CenterRefiner(
        width=cfg.width,
        hidden=cfg.hidden,
        cube_mm=cfg.cube_mm,
        iterations=cfg.iterations,
        seed=torch_seed,
        blocks=cfg.blocks,
        norm=cfg.norm,
        max_shift_mm=cfg.max_shift_mm,
        stop_mm=cfg.stop_mm,
        min_iterations=cfg.min_iterations,
    )
    if base is not None:
        if base.fine is not None:
            raise ValueError("the base refiner already has a fine stage")
        stage, refiner = refiner, copy.copy(base)
        refiner.fine = stage
    else:
        stage = refiner
    size = stage.size
    per = 1 + len(cfg.jitter_mm)
    images = np.empty(((n - n_val) * per, size, size), dtype=np.float16)
    targets = np.empty(((n - n_val) * per, 3), dtype=np.float32)
    val_depths, val_cameras, val_refs, val_views = [], [], [], []
    row = 0
    for i, frame in enumerate(frames):
        if frame.joints is None:
            raise ValueError(
                f"{frame_label(frame, i)}: no joint labels (the localizer "
                "trains on labelled frames)"
            )
        ref = reference_point(frame.joints)
        if i in held_out:
            val_depths.append(frame.depth)
            val_cameras.append(frame.camera)
            val_refs.append(ref)
            val_views.append(frame.meta.get("view"))
        else:
            for start in _starts(frame.depth, frame.camera, ref, cfg, rng, base):
                crop = Crop(frame.camera, start, cfg.cube_mm, size)
                images[row] = crop.image(frame.depth)
                targets[row] = crop.xyz_to_crop(ref)
                row += 1
        if on_frame:
            on_frame()
    refs = np.stack(val_refs)
    torch.manual_seed(torch_seed)
    net = stage.net_ = stage.build()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    x_all = torch.from_numpy(images)
    y_all = torch.from_numpy(targets)
    beta = cfg.huber_mm / (cfg.cube_mm / 2)

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        x, y = _augment(x_all[idx].float()[:, None], y_all[idx], cfg, gen)
        return F.smooth_l1_loss(net(x), y, beta=beta)

    def validate() -> tuple[float, np.ndarray]:
        errors = center_errors(refiner, val_depths, val_cameras, refs)
        if not np.all(np.isfinite(errors)):
            return math.nan, np.array([math.nan, math.nan])
        return float(errors.mean()), np.percentile(errors, [50, 90])

    log = fit_epochs(
        net,
        opt,
        batch_loss,
        validate,
        frames=row,
        epochs=cfg.epochs,
        batch_size=cfg.batch_size,
        patience=cfg.patience,
        generator=gen,
        log=TrainLog(),
        on_improvement=None if checkpoint is None else (lambda: refiner.save(checkpoint)),
        progress=progress,
        lr_schedule=cfg.lr_schedule,
    )
    depth_centers = np.stack([estimate_hand_center(d, c) for d, c in zip(val_depths, val_cameras)])
    return LocalizerTraining(
        refiner=refiner,
        log=log,
        train_frames=n - n_val,
        val_frames=n_val,
        depth_errors=np.linalg.norm(depth_centers - refs, axis=1),
        refined_errors=center_errors(refiner, val_depths, val_cameras, refs),
        val_views=val_views,
        val_depths=val_depths,
        val_cameras=val_cameras,
        val_references=refs,
    )


def _summary(errors: np.ndarray) -> dict[str, float]:
    return {
        "median_mm": round(float(np.median(errors)), 2),
        "p90_mm": round(float(np.percentile(errors, 90)), 2),
    }


def run_localizer_training(
    out: str | Path,
    *,
    data: str | None = None,
    frames: int = 8000,
    epochs: int = 30,
    seed: int = 0,
    command: str = "",
    config: LocalizerConfig | None = None,
    on_frame: Callable[[], None] | None = None,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
    fine_of: str | Path | None = None,
) -> dict:
    """Train the refiner on ``data`` (default :class:`RealisticFrames`), write it and its card.

    ``fine_of``: a refiner's model file; a fine stage is trained on top of it (default
    data: frames of seed ``FINE_SEED``) and written with it. ``frames`` <= 0 means all
    of ``data``. The model is checkpointed after every
    improvement and, at the end, reloaded from its file so that the card describes
    the float16 weights the file holds. Returns the card (also ``OUT.card.json``).
    """
    out = Path(out)
    base = None if fine_of is None else CenterRefiner.load(fine_of)
    default = LocalizerConfig if base is None else LocalizerConfig.fine_stage
    cfg = config or default(epochs=epochs)
    if data is None:
        seed_of_data = TRAIN_SEED if base is None else FINE_SEED
        source = RealisticFrames(max(frames, 0) or 8000, seed=seed_of_data)
        described = {"data": source.describe(), "frames": len(source)}
    else:
        source = load_frames(data, None if frames <= 0 else frames)
        described = {"data": str(data), "frames": len(source)}
    started = time.perf_counter()
    result = train_localizer(
        source, config=cfg, seed=seed, checkpoint=out, on_frame=on_frame, progress=progress,
        base=base,
    )  # fmt: skip
    seconds = time.perf_counter() - started
    result.refiner.save(out)
    # The card describes the file: its float16 weights, not the float32 ones in hand.
    refiner = CenterRefiner.load(out)
    trained = refiner if base is None else refiner.fine  # the stage this run trained
    # the same held-out frames, scored again with the file's weights
    refined = center_errors(refiner, result.val_depths, result.val_cameras, result.val_references)
    validation: dict = {
        "frames": result.val_frames,
        "iterations": refiner.iterations,
        "depth": _summary(result.depth_errors),
        "refined": _summary(refined),
    }
    first_only = None
    if base is not None:  # what the fine stage adds, on the same frames
        first_only = center_errors(
            base, result.val_depths, result.val_cameras, result.val_references
        )
        validation["first_stage_only"] = _summary(first_only)
    views = np.array([str(v) for v in result.val_views])
    if len(set(views)) > 1:
        validation["per_view"] = {
            v: {
                "frames": int((views == v).sum()),
                "depth": _summary(result.depth_errors[views == v]),
                "refined": _summary(refined[views == v]),
                **(
                    {}
                    if first_only is None
                    else {"first_stage_only": _summary(first_only[views == v])}
                ),
            }
            for v in sorted(set(views))
        }
    card = {
        "model": "localizer",
        "file": out.name,
        "reference_point": "centroid of joints 0-5 (wrist and the five MCPs)",
        "training_data": {
            **described,
            "train_frames": result.train_frames,
            "validation_frames": result.val_frames,
            "examples_per_frame": 1 + len(cfg.jitter_mm),
        },
        "options": {
            **asdict(cfg),
            **trained.stage_options(),
            "seed": seed,
            "init_seed": trained.seed,  # the network's initialisation, drawn from seed
        },
        **(
            {}
            if fine_of is None
            else {"fine_stage_of": {"file": str(fine_of), "options": refiner.stage_options()}}
        ),
        "command": command,
        "best_epoch": result.log.best_epoch + 1,
        "epochs_run": len(result.log.loss),
        "validation_center_error": validation,
        "train_seconds": round(seconds, 1),
        "size_bytes": out.stat().st_size,
    }
    atomic_write_bytes(
        out.with_name(out.name + ".card.json"), (json.dumps(card, indent=2) + "\n").encode()
    )
    return card
