"""Figures of single frames: the depth image with the skeleton drawn on it."""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.skeleton import BONES, FINGERS
from handsearch.report.canvas import new_figure

__all__ = ["plot_frame", "save_figure"]

_FINGER_COLOURS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4")
VISIBLE_COLOUR = "#ffe119"
OCCLUDED_COLOUR = "#00e5ff"


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> None:
    """Save a figure as PNG atomically and close it.

    The figures of :mod:`handsearch.report` belong to no pyplot window and need no
    closing; one made with pyplot is closed (pyplot is not imported for this).
    """
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    pyplot = sys.modules.get("matplotlib.pyplot")
    if pyplot is not None:
        pyplot.close(fig)
    atomic_write_bytes(Path(path), buffer.getvalue())


def _view_box(frame: Frame, margin: int = 12) -> tuple[float, float, float, float]:
    """Pixel box (u0, u1, v0, v1) around the hand pixels and joints, kept inside the image."""
    h, w = frame.depth.shape
    v, u = np.nonzero(frame.depth > 0)
    if frame.joints is not None:
        uv = frame.joints_uvd()[:, :2]
        u, v = np.concatenate([u, uv[:, 0]]), np.concatenate([v, uv[:, 1]])
    if u.size == 0:
        return -0.5, w - 0.5, -0.5, h - 0.5
    side = max(u.max() - u.min(), v.max() - v.min()) / 2 + margin
    cu, cv = (u.max() + u.min()) / 2, (v.max() + v.min()) / 2
    return cu - side, cu + side, cv - side, cv + side


def plot_frame(frame: Frame, *, title: str | None = None, full: bool = False) -> Figure:
    """The depth image (near = light) with bones coloured by finger and joints marked.

    Visible joints are yellow dots, occluded joints cyan crosses (when the frame has
    visibility labels); frames without joints show the depth alone. The view is
    zoomed to the hand unless ``full``.
    """
    depth = frame.depth
    fg = depth > 0
    fig = new_figure(figsize=(6, 6.3))
    ax = fig.subplots()
    ax.set_facecolor("black")
    if fg.any():
        lo, hi = np.percentile(depth[fg], [1, 99])
        ax.imshow(
            np.where(fg, depth, np.nan),
            cmap="gray_r",
            vmin=lo - 0.1 * (hi - lo),
            vmax=hi + 0.6 * (hi - lo) + 1e-3,
            interpolation="nearest",
        )
    if frame.joints is not None:
        uv = frame.joints_uvd()[:, :2]
        finger_of_bone = {}
        for f, chain in enumerate(FINGERS):
            for j in chain:
                finger_of_bone[j] = f
        for parent, child in BONES:
            colour = _FINGER_COLOURS[finger_of_bone[child]]
            ax.plot(*uv[[parent, child]].T, "-", color=colour, lw=2)
        visible = frame.visible if frame.visible is not None else np.ones(len(uv), bool)
        ax.scatter(
            *uv[visible].T,
            s=22,
            c=VISIBLE_COLOUR,
            edgecolors="k",
            linewidths=0.5,
            zorder=3,
            label="visible",
        )
        if (~visible).any():
            ax.scatter(
                *uv[~visible].T,
                s=40,
                c=OCCLUDED_COLOUR,
                marker="X",
                edgecolors="k",
                linewidths=0.5,
                zorder=3,
                label="occluded",
            )
        ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    u0, u1, v0, v1 = (
        (-0.5, depth.shape[1] - 0.5, -0.5, depth.shape[0] - 0.5) if full else (_view_box(frame))
    )
    ax.set_xlim(u0, u1)
    ax.set_ylim(v1, v0)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title or frame.meta.get("source", ""), fontsize=9)
    return fig
