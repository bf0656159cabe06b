"""A training job as the ``handsearch train`` command runs it: data, fit, figure, model card.

The model file is written atomically (CNNs after every improvement on the
validation frames; Holi_Derot's after the rotation classifier is trained); next to it
go ``FILE.val.png`` (validation error per layer per
epoch) and ``FILE.card.json`` (training data, options, the command, validation
error per layer) — the model card the README quotes; its options are the training
run's (CNNs) or the regressor's (forests: with ``augment`` copies, their transform
ranges too). ``center`` chooses where the training crops go
(:func:`handsearch.localize.resolve_center`; default ``refined``, where inference puts
them, so training sees the refiner's residuals), and the card records it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict
from itertools import islice
from pathlib import Path

import numpy as np
from tqdm import tqdm

from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.data.sources import load_frames, open_source
from handsearch.localize.blob import NoHandError
from handsearch.localize.centers import CenterSource, DepthCenters, center_name, resolve_center
from handsearch.names import WARM_STARTED, training_view
from handsearch.regressors.augment import ROTATE_DEG, SCALE, TRANSLATE
from handsearch.regressors.derot_training import train_holi_derot
from handsearch.regressors.holistic_cascade import HoliDerot
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.mdn_training import MDNTrainConfig, crops_and_visibility, train_mdn
from handsearch.regressors.reinforce import ReinforceConfig, finetune_reinforce
from handsearch.regressors.training import TrainConfig, layer_errors_mm, train_cnn
from handsearch.regressors.zoo import default_model_path, load_regressor, make_regressor
from handsearch.report.training import plot_validation

__all__ = ["DENSITY", "FINETUNED", "run_training", "training_data", "training_data_with_visibility"]

#: Regressors trained by maximum likelihood, on frames with visibility labels (Chapter 6).
DENSITY = ("sgn", "mdn", "hmdn")
#: Regressors fine-tuned from a trained model rather than trained from scratch: the
#: HierCNN fine-tuned through its sampling by policy gradient (Chapter 7.2.1).
FINETUNED = {"cnn-pg": "cnn"}


#: Frames whose centres are found in one call (the refiner runs batched).
CENTER_CHUNK = 256


def _frames(data: str | None, frames: int, view: str):
    """The frames to train on, how many, and the card's record of where they come from.

    Without ``data``, the built-in training split of ``view``; ``frames`` <= 0 means
    all of ``data``, and a count the data does not have is refused.
    """
    spec = data or f"synthetic:{view}:train"
    source = load_frames(spec, None if frames <= 0 else frames)
    return iter(source), len(source), {"data": str(spec), "frames": len(source)}


def _center_source(center, data: str | None, view: str) -> CenterSource:
    """The centres of the training crops; a centre file must have a line per frame of the data."""
    return resolve_center(center, count=lambda: len(open_source(data or f"synthetic:{view}:train")))


def _chunks(frames: Iterable[Frame]) -> Iterator[tuple[int, list[Frame]]]:
    """Consecutive chunks of frames with the index of their first frame."""
    iterator, start = iter(frames), 0
    while chunk := list(islice(iterator, CENTER_CHUNK)):
        yield start, chunk
        start += len(chunk)


def _centred(
    frames: Iterable[Frame], centers: CenterSource, source: dict
) -> Iterator[tuple[list[Frame], np.ndarray]]:
    """Chunks of frames with their crop centres, leaving out frames with no hand at theirs.

    A training frame whose centre has no hand-sized blob of depth (a background nearer
    than the hand, say) is left out, as inference skips it; ``source["skipped_frames"]``
    counts them for the card.
    """
    source.setdefault("skipped_frames", 0)
    for start, chunk in _chunks(frames):
        try:
            yield chunk, centers.centers(chunk, range(start, start + len(chunk)))
            continue
        except NoHandError:
            pass  # one frame spoils the chunk: centre its frames one by one below
        kept, found = [], []
        for k, frame in enumerate(chunk):
            try:
                found.append(centers.centers([frame], [start + k])[0])
                kept.append(frame)
            except NoHandError:
                source["skipped_frames"] += 1
        if kept:
            yield kept, np.stack(found)


def _is_depth(center: CenterSource) -> bool:
    return type(center) is DepthCenters


def training_data(
    data: str | None, frames: int, quiet: bool = False, view: str = "third", center=None
) -> tuple[CropBatch, dict]:
    """Labelled crops from a data spec (a bare path: shards), or training frames of ``view``.

    ``center`` (None: ``refined``) is where the crops go; see the module docstring.
    """
    source_centers = _center_source(center, data, view)
    iterator, n, source = _frames(data, frames, view)
    frames_iter = tqdm(iterator, total=n, desc="crops", unit="frame", disable=quiet)
    if _is_depth(source_centers):
        return CropBatch.from_frames(frames_iter), source
    parts = []
    for chunk, centers in _centred(frames_iter, source_centers, source):
        parts.append(CropBatch.from_frames(chunk, centers=centers))
    return CropBatch.concat(parts), source


def training_data_with_visibility(
    data: str | None, frames: int, quiet: bool = False, view: str = "ego", center=None
) -> tuple[CropBatch, np.ndarray, dict]:
    """:func:`training_data` plus the frames' visibility labels ``(B, 21)`` (for HMDN)."""
    source_centers = _center_source(center, data, view)
    iterator, n, source = _frames(data, frames, view)
    frames_iter = tqdm(iterator, total=n, desc="crops", unit="frame", disable=quiet)
    if _is_depth(source_centers):
        batch, visible = crops_and_visibility(frames_iter)
        return batch, visible, source
    parts, seen = [], []
    for chunk, centers in _centred(frames_iter, source_centers, source):
        batch, visible = crops_and_visibility(chunk, centers=centers)
        parts.append(batch)
        seen.append(visible)
    return CropBatch.concat(parts), np.concatenate(seen), source


def run_training(
    name: str,
    out: str | Path,
    *,
    data: str | None = None,
    frames: int = 10000,
    epochs: int = 30,
    seed: int = 0,
    command: str = "",
    quiet: bool = False,
    regressor_options: dict | None = None,
    center: str | None = None,
    init: str | Path | None = None,
    reinforce: dict | None = None,
    learning_rate: float | None = None,
    own_parents: float | None = None,
) -> dict:
    """Train regressor ``name`` and write the model, its validation figure and card.

    ``regressor_options`` go to the regressor's constructor (``components``, ``loss``);
    ``center`` is where the training crops go (None: :data:`~handsearch.names.DEFAULT_CENTER`).
    A :data:`FINETUNED` regressor starts from the model in ``init`` (None: the shipped
    model it is fine-tuned from); ``reinforce`` holds its :class:`ReinforceConfig`
    options (``samples``, ``anchor``). Any other CNN given ``init`` goes on training
    that model (a warm start: its network, width and output ranges). ``learning_rate``
    (None: :class:`TrainConfig`'s) is a CNN's Adam step size; ``own_parents`` (None: 0) the
    fraction of a HierCNN's fingers trained from its own estimates of their parents.
    """
    out = Path(out)
    density = name in DENSITY
    view = training_view(name)  # default synthetic data; Chapter 6 is egocentric
    visible = None
    if name == "hmdn":
        batch, visible, source = training_data_with_visibility(data, frames, quiet, view, center)
    else:
        batch, source = training_data(data, frames, quiet, view, center)
    source["center"] = center_name(center)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(batch))
    n_val = max(1, len(batch) // 10)
    val, train = batch.subset(order[:n_val]), batch.subset(order[n_val:])
    warm = init is not None and name not in FINETUNED
    if name in FINETUNED:
        init = Path(init) if init is not None else default_model_path(FINETUNED[name])
        model = load_regressor(FINETUNED[name], init)
    elif warm:
        if name not in WARM_STARTED:
            raise ValueError(f"{name}: a warm start (init) is for {', '.join(WARM_STARTED)}")
        model = load_regressor(name, init)
    else:
        model = make_regressor(name, seed=seed, **(regressor_options or {}))
    started = time.perf_counter()
    figure = out.with_name(out.name + ".val.png")
    options: dict = {}
    if name.startswith("cnn") or density:
        if density:
            config = MDNTrainConfig(epochs=epochs)
        elif name in FINETUNED:
            config = ReinforceConfig(epochs=epochs, **(reinforce or {}))
        else:
            given = {} if learning_rate is None else {"lr": float(learning_rate)}
            if own_parents is not None:
                given["own_parents"] = float(own_parents)
            config = TrainConfig(epochs=epochs, **given)
        options = {**asdict(config), **(model.get_params() if density else {})}
        if getattr(model, "norm", False):  # HierCNN's batch norm (off: the thesis' network)
            options["norm"] = True
        if getattr(model, "width", 8) != 8:  # the CNNs' width (8: the thesis' size)
            options["width"] = int(model.width)
        bar = tqdm(total=epochs, desc=f"train {name}", unit="epoch", disable=quiet)
        history: list[list[float]] = []

        def progress(epoch: int, loss: float, val_mm: np.ndarray) -> None:
            history.append(val_mm.tolist())
            if name in FINETUNED:  # its start is epoch 0; it scores drawn chains
                plot_validation(history, figure, f"{name}: validation error of drawn chains "
                                "per epoch (0: the start)", first_epoch=0)  # fmt: skip
            else:
                plot_validation(history, figure, f"{name}: validation error per epoch")
            bar.set_postfix(loss=f"{loss:.4f}", val_mm=f"{val_mm.mean():.1f}")
            bar.update(int(epoch >= 0))  # a fine-tune reports its start as epoch -1

        if name in FINETUNED or warm:
            options["init"] = str(init)
        if name in FINETUNED:
            log = finetune_reinforce(model, train, val=val, config=config, seed=rng,
                                     progress=progress, checkpoint=out)  # fmt: skip
            chains = {"start": [round(x, 2) for x in log.start_mm],
                      "epochs": [[round(x, 2) for x in row] for row in log.val_mm]}  # fmt: skip
        elif density:
            split = {} if visible is None else {"visible": visible[order[n_val:]],
                                                "val_visible": visible[order[:n_val]]}  # fmt: skip
            log = train_mdn(model, train, val=val, config=config, seed=rng, progress=progress,
                            checkpoint=out, **split)  # fmt: skip
        elif isinstance(model, HoliDerot):  # the rotation classifier first, then the net
            angle_bar = tqdm(total=epochs, desc=f"train {name} rotation classifier",
                             unit="epoch", disable=quiet)  # fmt: skip

            def angle_progress(epoch: int, loss: float, error_deg: np.ndarray) -> None:
                angle_bar.set_postfix(loss=f"{loss:.4f}", val_deg=f"{error_deg[0]:.1f}")
                angle_bar.update(1)

            log = train_holi_derot(model, train, val=val, config=config, seed=rng,
                                   progress=progress, angle_progress=angle_progress,
                                   checkpoint=out)  # fmt: skip
            angle_bar.close()
            options["angle_error_deg"] = round(model.angle_error_deg, 2)
        else:
            log = train_cnn(model, train, val=val, config=config, seed=rng, progress=progress,
                            checkpoint=out, warm_start=warm)  # fmt: skip
        bar.close()
        best_epoch = log.best_epoch + 1
        # The card describes the file: its float16 weights, not the float32 ones in hand.
        model = type(model).load(out)
    else:
        model.fit(train, rng)
        model.save(out)
        options = model.get_params()
        if options.get("augment"):  # a forest's copies: the CNNs' default ranges
            options.update(rotate_deg=ROTATE_DEG, translate=TRANSLATE, scale=list(SCALE))
        best_epoch = None
    val_mm = layer_errors_mm(model.predict(val), val)
    card = {
        "regressor": name,
        "file": out.name,
        "training_data": {**source, "train_frames": len(train), "validation_frames": len(val)},
        "options": options,
        "command": command,
        "best_epoch": best_epoch,
        "validation_mm_per_layer": [round(float(x), 2) for x in val_mm],
        "validation_mm_mean": round(float(val_mm.mean()), 2),
        "train_seconds": round(time.perf_counter() - started, 1),
        "size_bytes": out.stat().st_size,
    }
    if name in FINETUNED:  # what the fine-tune optimised: the held-out drawn chains' error
        card["chain_validation_mm_per_layer"] = chains
    atomic_write_bytes(out.with_name(out.name + ".card.json"),
                       (json.dumps(card, indent=2) + "\n").encode())  # fmt: skip
    return card
