"""Line and bar styles that keep every method of a figure distinguishable.

Matplotlib's default cycle has ten colours, so an eleventh line repeats the first
(Fig. 5.1 had two blues and two oranges). Here a method's line takes a colour of
``tab10`` (the first ten are the default cycle's), a line style per group of ten and
a marker that moves on with each group: every (colour, line style, marker) triple is
unique for up to 200 lines, and the first ten look as they always did but for markers.
Bars take the same colours and a hatch per group of ten, so a method has the same
colour in the line and the bar figures of one report.
"""

from __future__ import annotations

import matplotlib

__all__ = ["HATCHES", "LINESTYLES", "MARKERS", "bar_style", "line_style"]

COLOURS = tuple(matplotlib.colormaps["tab10"].colors)
LINESTYLES = ("-", "--", ":", "-.")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
HATCHES = ("", "//", "..", "xx", "\\\\", "oo", "--", "++")


def line_style(i: int, points: int | None = None) -> dict[str, object]:
    """``Axes.plot`` keywords of the ``i``-th line: colour, line style and marker.

    With ``points`` (the line's length) markers are spaced to about eight per line,
    each line's offset by its index so that markers of lines that coincide do not
    hide one another.
    """
    group = i // len(COLOURS)
    style: dict[str, object] = {
        "color": COLOURS[i % len(COLOURS)],
        "linestyle": LINESTYLES[group % len(LINESTYLES)],
        "marker": MARKERS[(i + group) % len(MARKERS)],
    }
    if points is not None and points > 8:
        step = points // 8
        style["markevery"] = (i % step, step)
    return style


def bar_style(i: int) -> dict[str, object]:
    """``Axes.bar`` keywords of the ``i``-th series: the line's colour and a hatch per ten."""
    group = i // len(COLOURS)
    return {"color": COLOURS[i % len(COLOURS)], "hatch": HATCHES[group % len(HATCHES)],
            "edgecolor": "white" if group else None}  # fmt: skip
