"""Figures drawn without pyplot: no backend is chosen, no global figure state is touched.

Library code builds :class:`matplotlib.figure.Figure` objects with an Agg canvas of
their own, so that importing or calling it leaves a notebook's or an application's
backend (``matplotlib.use``) and pyplot's list of open figures as they were. Such a
figure saves with ``fig.savefig`` and is freed with the last reference to it; it is
shown in a notebook by displaying it (``display(fig)``) rather than by ``plt.show()``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["figure_rgb", "new_figure"]


def new_figure(**options: Any) -> Figure:
    """A figure (``Figure(**options)``: ``figsize``, ``dpi``, ...) on its own Agg canvas."""
    fig = Figure(**options)
    FigureCanvasAgg(fig)
    return fig


def figure_rgb(fig: Figure) -> np.ndarray:
    """The figure drawn as an RGB image ``(H, W, 3)`` uint8."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
