"""How many frames a command works on: a default adapts, an explicit count is honoured or refused.

Light on purpose (NumPy only): the command line maps :class:`FrameCountError` to a
usage error without importing the data readers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FrameCountError", "frame_count"]


class FrameCountError(ValueError):
    """A command asked for more frames than its data has, or for a count that is no count."""


def frame_count(requested: int | None, available: int, *, default: int | None = None,
                flag: str = "--frames", data: str = "the data") -> int:  # fmt: skip
    """How many frames a command works on: ``requested`` if the data has them, else an error.

    ``requested=None`` means the command's ``default``, adapted to what the data has
    (all frames, up to the default; all frames when there is no default). An
    explicit request for more frames than the data holds is refused, never cut.
    """
    if requested is None:
        return available if default is None else min(default, available)
    if isinstance(requested, bool) or not isinstance(requested, (int, np.integer)):
        raise FrameCountError(f"{flag} must be a whole number of frames, got {requested!r}")
    if requested < 1:
        raise FrameCountError(f"{flag} must be >= 1, got {requested}")
    if requested > available:
        raise FrameCountError(f"{flag} {requested} is more than the {available} frames of {data}")
    return int(requested)
