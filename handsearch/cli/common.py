"""What every command shares: usage errors, the parser class, argument types and limits.

This module imports the standard library only, so that the parser, which is built
from it, answers ``--help`` without loading torch, Numba or SciPy.

Every numeric flag is an integer in a documented range (its ``--help`` says the
maximum), and the sizes that multiply — chains × samples × frames per call — are
checked against :data:`MEMORY_LIMIT_BYTES` before anything is allocated.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from handsearch.names import BACKENDS, DEFAULT_CENTER

__all__ = [
    "MAX_FRAMES",
    "MAX_SEED",
    "MEMORY_LIMIT_BYTES",
    "CliParser",
    "UsageError",
    "add_backend",
    "add_center",
    "add_int",
    "bounded_int",
    "check_memory",
    "check_out_dir",
    "check_out_file",
    "float64_bytes",
    "fraction",
    "int_list",
    "mm_range",
    "name_list",
]

#: Working memory a command may plan for; larger sizes are refused before allocating.
MEMORY_LIMIT_BYTES = 4 * 1024**3
#: Frames any command reads, generates or estimates at most.
MAX_FRAMES = 1_000_000
#: Seeds are 32-bit: every generator the commands seed (NumPy, torch, SB3) takes them.
MAX_SEED = 2**32 - 1


class UsageError(Exception):
    """A command line that cannot be carried out as written (exit code 2)."""


class CliParser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line and exit with code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message} (see --help)")


def bounded_int(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in ``low..high`` (the message says which bound failed)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            what = "a positive integer" if low == 1 else f"an integer >= {low}"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < low:
            what = "a positive integer" if low == 1 else f"an integer >= {low}"
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        if value > high:
            raise argparse.ArgumentTypeError(f"{value} is larger than the maximum {high}")
        return value

    parse.__name__ = f"int in {low}..{high}"
    return parse


def add_int(
    parser: argparse.ArgumentParser | Any,
    flag: str,
    *,
    default: int | None,
    high: int,
    low: int = 1,
    help: str,
    metavar: str | None = None,
) -> None:
    """Add an integer flag in ``low..high``; its help ends with the range."""
    parser.add_argument(flag, type=bounded_int(low, high), default=default, metavar=metavar,
                        help=f"{help}; {low} to {high}")  # fmt: skip


def add_backend(parser: argparse.ArgumentParser | Any, what: str = "tasks") -> None:
    """Add ``--backend local|ray`` and ``--address``: where a command's ``what`` run."""
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local",
        help=f"where the {what} run: local (this machine, --jobs processes) or ray (a Ray "
             "cluster; pip install 'handsearch[ray]')",
    )  # fmt: skip
    parser.add_argument(
        "--address", default=None, metavar="HOST:PORT|auto",
        help="with --backend ray: the cluster's head (HOST:PORT, ray://HOST:PORT, or auto "
             "for the cluster this machine is in); default: start a local Ray with --jobs "
             "CPUs (all cores when --jobs is 1)",
    )  # fmt: skip


def add_center(parser: argparse.ArgumentParser | Any, default: str | None = DEFAULT_CENTER) -> None:
    """Add ``--center``: where each frame's crop goes (checked when the command runs).

    ``default=None`` lets a command tell an explicit ``--center`` from none given.
    """
    parser.add_argument(
        "--center", default=default, metavar="refined|depth|gt|FILE",
        help="hand centre of each crop: refined (default: the shipped localizer, from the "
             "depth estimate, where the shipped regressors were trained; refined:MODEL.pt "
             "another), depth (the depth-only estimate: the nearest surface), gt (the labels' "
             "centroid of wrist and MCPs, for ablations) or a centre FILE (one 'u v d' line "
             "per frame of --data)",
    )  # fmt: skip


def fraction(text: str) -> float:
    """An argparse type: a number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:  # NaN fails too
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text}")
    return value


def mm_range(text: str) -> tuple[float, float]:
    """``MIN,MAX`` in mm with 0 <= MIN <= MAX (``--arm-length``)."""
    try:
        low, high = (float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX in mm, got {text!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
        raise argparse.ArgumentTypeError(f"expected MIN,MAX with 0 <= MIN <= MAX, got {text!r}")
    return (low, high)


def int_list(high: int) -> Callable[[str], list[int]]:
    """An argparse type: comma-separated integers in ``1..high`` (``1,30,150``)."""

    def parse(text: str) -> list[int]:
        try:
            values = [int(v) for v in text.split(",") if v]
        except ValueError:
            values = []
        if not values or min(values) < 1:
            raise argparse.ArgumentTypeError(
                f"expected positive integers like 1,30,150, got {text!r}"
            )
        if max(values) > high:
            raise argparse.ArgumentTypeError(f"{max(values)} is larger than the maximum {high}")
        return values

    parse.__name__ = "integer list"
    return parse


def name_list(known: Sequence[str], what: str) -> Callable[[str], list[str]]:
    """An argparse type: comma-separated names out of ``known``, or ``all``."""

    def parse(text: str) -> list[str]:
        if text == "all":
            return list(known)
        names = [v for v in text.split(",") if v]
        unknown = [v for v in names if v not in known]
        if unknown or not names:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {(unknown or [text])[0]!r}; known {what}s: {', '.join(known)}"
            )
        return names

    parse.__name__ = f"{what} list"
    return parse


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError  # pragma: no cover


def check_memory(
    command: str, needed: int, formula: str, sizes: dict[str, int], lower: Sequence[str]
) -> None:
    """Refuse a size above :data:`MEMORY_LIMIT_BYTES`, naming the flags and what to lower.

    ``sizes`` are the flags with their values, ``formula`` how they make ``needed`` bytes.
    """
    if needed > MEMORY_LIMIT_BYTES:
        given = ", ".join(f"{flag} {value}" for flag, value in sizes.items())
        raise UsageError(
            f"handsearch {command}: {given} need {_size(needed)} of memory ({formula}), more "
            f"than the {_size(MEMORY_LIMIT_BYTES)} limit: lower {' or '.join(lower)}"
        )


def _writable(command: str, flag: str, out: Path, directory: Path) -> None:
    """``directory`` (where ``out`` goes) exists or can be made, and can be written."""
    base = next((p for p in (directory, *directory.parents) if os.path.lexists(p)), Path("."))
    if not base.is_dir():
        raise UsageError(f"handsearch {command}: {flag} {out}: {base} is a file, not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UsageError(f"handsearch {command}: {flag} {out}: {base} is not writable")


def check_out_dir(
    command: str,
    path: str | os.PathLike[str],
    *,
    flag: str = "--out",
    earlier: Sequence[str] = (),
    force: bool = False,
) -> Path:
    """Check an output directory before the work: a directory (or creatable), writable.

    If it holds any of the files named in ``earlier`` (an earlier result), it is
    refused unless ``force``. Nothing is created.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"handsearch {command}: {flag} {out} is a file; give a directory")
    _writable(command, flag, out, out)
    found = [name for name in earlier if (out / name).exists()]
    if found and not force:
        raise UsageError(
            f"handsearch {command}: {flag} {out} holds an earlier result ({found[0]}); "
            f"give --force to replace it, or another {flag}"
        )
    return out


def check_out_file(command: str, path: str | os.PathLike[str], *, flag: str = "--out") -> Path:
    """Check an output file before the work: not a directory, its directory writable."""
    out = Path(path)
    if out.is_dir():
        raise UsageError(f"handsearch {command}: {flag} {out} is a directory; give a file name")
    _writable(command, flag, out, out.parent)
    return out


def float64_bytes(*sizes: int) -> int:
    """Bytes of a float64 array of these sizes (exact for any size: no overflow)."""
    return 8 * math.prod(sizes)
