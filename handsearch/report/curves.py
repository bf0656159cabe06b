"""The success-curve figure: the three success rates over a threshold, a curve per method."""

from __future__ import annotations

from collections.abc import Sequence

from matplotlib.figure import Figure

from handsearch.metrics import SuccessCurves
from handsearch.report.canvas import new_figure
from handsearch.report.styles import line_style

__all__ = ["plot_success_curves"]

_PANELS = (
    ("joints", "joints within D"),
    ("frames_mean", "frames with mean error within D"),
    ("frames_max", "frames with max error within D"),
)


def plot_success_curves(
    curves: Sequence[tuple[str, SuccessCurves]], *, title: str | None = None
) -> Figure:
    """Three panels (joints, frames by mean error, frames by max error) with a curve per method.

    Every method has its own colour, line style and marker (:func:`line_style`), also
    beyond ten methods.
    """
    if not curves:
        raise ValueError("no success curves to plot")
    fig = new_figure(figsize=(15, 4.6))
    axes = fig.subplots(1, 3, sharey=True)
    for ax, (attr, label) in zip(axes, _PANELS):
        for i, (name, c) in enumerate(curves):
            ax.plot(c.thresholds, 100 * getattr(c, attr), lw=2, ms=4, label=name,
                    **line_style(i, len(c.thresholds)))  # fmt: skip
        ax.set_xlabel("error threshold D (mm)")
        ax.set_title(label, fontsize=10)
        ax.set_xlim(float(curves[0][1].thresholds[0]), float(curves[0][1].thresholds[-1]))
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("proportion (%)")
    axes[-1].legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
