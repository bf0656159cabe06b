"""The Chapter 6.6 evaluation of a density regressor: metrics.json, Fig. 6.9a, Fig. 6.6, a table.

:func:`evaluate_and_write` is what ``handsearch eval-dist`` runs: it samples the
regressor's distributions on the frames (:mod:`handsearch.metrics.distributions` defines every
number) and writes

* ``OUT/metrics.json`` — ``visible_mm``, ``occluded_mm`` (expected sample error,
  Table 6.1), ``min_of_k_mm`` (K → ``{"visible", "occluded"}``, Fig. 6.9b),
  ``set_distance_mm`` (K → mm, the last row of Table 6.1), ``regressor``,
  ``frames``, ``config``, plus ``alternatives`` (whether the frames carry alternative
  labels), ``set_min_pair_mm``, joint counts and the success curves;
* ``OUT/success.png`` — Fig. 6.9a: the proportion of visible and of occluded joints
  within D, for one sample and for the minimum of each K;
* ``OUT/samples.png`` — Fig. 6.6: up to 100 samples of each finger tip drawn on the
  depth image of a few frames, with the true tips and their alternative labels.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.skeleton import BONES, LAYERS
from handsearch.metrics.distributions import DistributionErrors, evaluate_distributions
from handsearch.regressors.base import Regressor
from handsearch.report.canvas import new_figure
from handsearch.report.frames import _FINGER_COLOURS, _view_box, save_figure
from handsearch.scale import Backend

__all__ = [
    "evaluate_and_write",
    "figure_frames",
    "format_table",
    "plot_dist_success",
    "plot_tip_samples",
]

#: Samples of each tip drawn in Fig. 6.6 (the thesis draws 100).
TIP_SAMPLES = 100
_TIPS = LAYERS[3]


def figure_frames(frames: Sequence[Frame], count: int = 3) -> list[int]:
    """Indices of up to ``count`` frames for Fig. 6.6, those with an occluded tip first."""
    occluded = [i for i, f in enumerate(frames)
                if f.visible is not None and not np.all(f.visible[list(_TIPS)])]  # fmt: skip
    chosen = set(occluded)
    rest = [i for i in range(len(frames)) if i not in chosen]
    return (occluded + rest)[:count]


def plot_dist_success(
    success: dict[str, Any], *, title: str | None = None
) -> Figure:  # fmt: skip
    """Fig. 6.9a: proportion of joints within D, visible and occluded, per sample count."""
    t = np.asarray(success["thresholds_mm"])
    fig = new_figure(figsize=(11, 4.4))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, group in zip(axes, ("visible", "occluded")):
        curves = success[group]
        names = list(curves)
        colours = matplotlib.colormaps["viridis"](np.linspace(0, 0.85, max(1, len(names) - 1)))
        for i, name in enumerate(names):
            values = curves[name]
            if values is None:
                continue
            if name == "sample":
                ax.plot(t, 100 * np.asarray(values), "k--", lw=2, label="one sample")
            else:
                k = name.removeprefix("min_of_")
                ax.plot(t, 100 * np.asarray(values), lw=2, color=colours[i - 1],
                        label=f"min of {k}")  # fmt: skip
        if all(v is None for v in curves.values()):
            ax.text(0.5, 0.5, f"no {group} joints", ha="center", transform=ax.transAxes)
        ax.set_title(f"{group} joints", fontsize=10)
        ax.set_xlabel("error threshold D (mm)")
        ax.set_xlim(float(t[0]), float(t[-1]))
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    axes[0].set_ylabel("proportion of joints within D (%)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def _draw_depth(ax: Axes, frame: Frame) -> None:
    depth = frame.depth
    fg = depth > 0
    ax.set_facecolor("black")
    if fg.any():
        lo, hi = np.percentile(depth[fg], [1, 99])
        ax.imshow(np.where(fg, depth, np.nan), cmap="gray_r", vmin=lo - 0.1 * (hi - lo),
                  vmax=hi + 0.6 * (hi - lo) + 1e-3, interpolation="nearest")  # fmt: skip


def _uv(frame: Frame, xyz: np.ndarray) -> np.ndarray:
    """Pixel coordinates of points ``(..., 3)`` mm; NaN for points not in front of the camera."""
    xyz = np.asarray(xyz, dtype=np.float64)
    ahead = xyz[..., 2] > 1.0
    safe = np.where(ahead[..., None], xyz, [0.0, 0.0, 1.0])
    uv = frame.camera.xyz_to_uvd(safe)[..., :2]
    return np.where(ahead[..., None], uv, np.nan)


def plot_tip_samples(
    frames: Sequence[Frame],
    samples: Sequence[tuple[str, np.ndarray]],
    *,
    per_tip: int = TIP_SAMPLES,
) -> Figure:
    """Fig. 6.6: samples of the five finger tips on the depth image, a row per method.

    ``samples`` pairs a method's name with its samples ``(F, K, 21, 3)`` mm of the
    ``F`` frames (the first ``per_tip`` of each tip are drawn, coloured by finger).
    True tips are white-edged stars (visible) or crosses (occluded), the alternative
    labels of a tip small open circles; the skeleton of the truth is drawn thin.
    """
    if not samples or not frames:
        raise ValueError("no frames or no samples to draw")
    for name, s in samples:
        if s.shape[0] != len(frames) or s.shape[2:] != (21, 3):
            raise ValueError(f"{name}: samples {s.shape} do not fit {len(frames)} frames")
    rows, cols = len(samples), len(frames)
    fig = new_figure(figsize=(4.2 * cols, 4.4 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for r, (name, s) in enumerate(samples):
        for c, frame in enumerate(frames):
            ax = axes[r, c]
            _draw_depth(ax, frame)
            truth = frame.camera.xyz_to_uvd(frame.joints)[:, :2]
            for parent, child in BONES:
                ax.plot(*truth[[parent, child]].T, "-", color="w", lw=0.8, alpha=0.6)
            visible = frame.visible if frame.visible is not None else np.ones(21, bool)
            for f, tip in enumerate(_TIPS):
                colour = _FINGER_COLOURS[f]
                uv = _uv(frame, s[c, :per_tip, tip])
                ax.scatter(*uv.T, s=5, color=colour, alpha=0.45, linewidths=0, zorder=2)
                if frame.alt_joints is not None and len(frame.alt_joints):
                    alt = _uv(frame, frame.alt_joints[:, tip])
                    moved = np.linalg.norm(frame.alt_joints[:, tip] - frame.joints[tip], axis=-1)
                    alt = alt[moved > 1e-3]
                    ax.scatter(*alt.T, s=18, facecolors="none", edgecolors=colour, lw=0.9,
                               zorder=3)  # fmt: skip
                marker, size = ("*", 130) if visible[tip] else ("X", 80)
                ax.scatter(*truth[tip], s=size, marker=marker, color=colour, edgecolors="w",
                           linewidths=1.0, zorder=4)  # fmt: skip
            u0, u1, v0, v1 = _view_box(frame)
            ax.set_xlim(u0, u1)
            ax.set_ylim(v1, v0)
            ax.set_xticks([])
            ax.set_yticks([])
            hidden = sum(not visible[t] for t in _TIPS)
            source = Path(str(frame.meta.get("source", f"frame {c}"))).name
            ax.set_title(f"{name}: {source} ({hidden} occluded tips)", fontsize=8)
    fig.suptitle(f"{min(per_tip, samples[0][1].shape[1])} samples per finger tip; "
                 "star: visible tip, cross: occluded tip, circles: alternative labels",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    return fig


def _fmt(value: float | None) -> str:
    return f"{value:9.1f}" if value is not None else f"{'-':>9}"


def format_table(metrics: dict[str, Any]) -> str:
    """The small text table ``handsearch eval-dist`` prints."""
    joints = metrics["joints"]
    lines = [
        f"{metrics['regressor']}: {metrics['frames']} frames of {metrics['config']['data']}, "
        f"{joints['visible']} visible and {joints['occluded']} occluded joints, "
        f"{metrics['samples']} samples per joint",
        f"{'mm':<24}{'visible':>9}{'occluded':>9}",
        f"{'expected error':<24}{_fmt(metrics['visible_mm'])}{_fmt(metrics['occluded_mm'])}",
    ]
    for k, v in metrics["min_of_k_mm"].items():
        lines.append(f"{f'min of {k}':<24}{_fmt(v['visible'])}{_fmt(v['occluded'])}")
    labels = ("truth and alternatives" if metrics["alternatives"]
              else "truth only: no alternative labels")  # fmt: skip
    for k, v in metrics["set_distance_mm"].items():
        lines.append(f"{f'set distance, K={k}':<24}{'':>9}{_fmt(v)}")
    lines.append(f"(set distance: {joints['set_distance']} occluded joints, labels: {labels})")
    return "\n".join(lines)


def evaluate_and_write(
    regressor: Regressor,
    frames: Sequence[Frame],
    ks: Sequence[int],
    out: str | Path,
    *,
    seed: int = 0,
    config: dict[str, Any] | None = None,
    name: str | None = None,
    centers: np.ndarray | None = None,
    backend: Backend | None = None,
    load_regressor: Callable[[], Regressor] | None = None,
    load_frames: Callable[[], Sequence[Frame]] | None = None,
) -> dict[str, Any]:
    """Evaluate ``regressor`` on ``frames`` and write metrics.json, success.png, samples.png.

    ``centers`` ``(frames, 3)`` mm are the crops' centres (None: the depth-only estimate);
    ``backend`` draws the samples there (see
    :func:`~handsearch.metrics.distributions.evaluate_distributions`).
    """
    frames = list(frames)
    name = name or regressor.name or type(regressor).__name__
    shown = figure_frames(frames)
    errors: DistributionErrors
    errors, kept = evaluate_distributions(regressor, frames, ks, seed, keep=shown,
                                          centers=centers, backend=backend,
                                          load_regressor=load_regressor,
                                          load_frames=load_frames)  # fmt: skip
    metrics: dict[str, Any] = {
        "regressor": name,
        "frames": len(frames),
        "config": {**(config or {}), "samples": list(errors.ks), "seed": seed},
        **errors.summary(),
        "success": errors.success(),
    }
    out = Path(out)
    atomic_write_bytes(out / "metrics.json", (json.dumps(metrics, indent=2) + "\n").encode())
    title = (f"{name}: {len(frames)} frames, "
             f"{metrics['joints']['visible']} visible / {metrics['joints']['occluded']} "
             "occluded joints")  # fmt: skip
    save_figure(plot_dist_success(metrics["success"], title=title), out / "success.png")
    save_figure(plot_tip_samples([frames[i] for i in shown], [(name, kept)]), out / "samples.png")
    return metrics
