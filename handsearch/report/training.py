"""Figures of training runs: validation error per layer over the epochs."""

from __future__ import annotations

import os

import numpy as np

from handsearch.report.canvas import new_figure
from handsearch.report.frames import save_figure

__all__ = ["plot_validation"]


def plot_validation(
    val_mm: list[list[float]], path: str | os.PathLike[str], title: str, first_epoch: int = 1
) -> None:
    """Validation mean joint error (mm) of each layer and overall against the epoch, as a PNG.

    ``first_epoch`` numbers the first row (0: a fine-tune's starting model).
    """
    err = np.asarray(val_mm, dtype=float)
    fig = new_figure(figsize=(6, 4))
    ax = fig.subplots()
    epochs = np.arange(first_epoch, first_epoch + len(err))
    for layer in range(err.shape[1]):
        ax.plot(epochs, err[:, layer], marker="o", ms=3, label=f"layer {layer}")
    ax.plot(epochs, err.mean(axis=1), "k--", label="mean")
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation mean joint error (mm)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)
