"""``--center``: the centre source a command line names, or a usage error naming the flag."""

from __future__ import annotations

from pathlib import Path

from handsearch.cli.common import UsageError
from handsearch.data.sources import open_source
from handsearch.localize.centers import CENTER_CHOICES, CenterSource, resolve_center

__all__ = ["center_source"]


def center_source(command: str, text: str, data: str) -> CenterSource:
    """The :class:`~handsearch.localize.CenterSource` of ``--center`` for the frames of ``data``.

    A name that is neither a choice nor an existing file is a usage error; a centre
    file of another length than ``data``, or with a bad line, is refused naming the file
    (and line); a missing refiner model names its path.
    """
    known = text in CENTER_CHOICES or text.startswith("refined:") or Path(text).is_file()
    if not known:
        raise UsageError(
            f"handsearch {command}: --center {text!r}: expected depth, refined, "
            f"refined:MODEL.pt, gt or a centre file (no file {text!r})"
        )
    return resolve_center(text, count=lambda: len(open_source(data)))
