"""The ``handsearch`` command: the top-level parser, the dispatcher and the error mapping.

Usage errors exit with code 2, failures (``ValueError``, ``OSError``, ``RuntimeError``,
``IndexError``, ``KeyError``, and the ``ImportError`` of a missing extra) with code 1,
each with one line on stderr; ``--debug`` shows the traceback instead. The parser is
built from light modules (:mod:`handsearch.cli.parsers`); each command names its
handler as ``"module:function"``, and that module, with the numerical stack it needs,
is imported only when the command runs — so ``handsearch --help`` answers at once.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import io
import os
import sys
from collections.abc import Sequence

from handsearch import __version__
from handsearch.cli.common import CliParser, UsageError
from handsearch.cli.parsers import data, evaluate, optimizers, run, train
from handsearch.data.counts import FrameCountError

__all__ = ["build_parser", "main"]

_GROUPS = (data, evaluate, optimizers, train, run)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser of the ``handsearch`` command."""
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = CliParser(
        prog="handsearch",
        description="3D hand pose estimation from depth images, framed as search.",
        formatter_class=fmt,
    )
    parser.add_argument("--version", action="version", version=f"handsearch {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    jobs = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=CliParser)
    jobs.required = True
    for group in _GROUPS:
        group.add_parsers(jobs, fmt)
    return parser


def _handler(name: str):
    """The function ``"package.module:function"`` names, imported now.

    The cyclic garbage collector is off while the numerical stack is imported and the
    objects it made are then frozen (kept out of later collections): importing torch
    made the collector walk its objects again and again, 0.2-0.3 s of a 1.8 s import.
    """
    module, _, function = name.partition(":")
    if module in sys.modules:  # imported before (a second call in one process): as it is
        return getattr(sys.modules[module], function)
    enabled = gc.isenabled()
    gc.disable()
    try:
        return getattr(importlib.import_module(module), function)
    finally:
        gc.freeze()
        if enabled:
            gc.enable()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (2 usage error, 1 failure)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        return int(_handler(args.handler)(args) or 0)
    except UsageError as exc:
        if debug:
            raise
        print(exc, file=sys.stderr)
        return 2
    except FrameCountError as exc:  # a frame count the data cannot give is a usage error
        if debug:
            raise
        print(f"handsearch: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("handsearch: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout left (| head): not an error of ours
        _silence_stdout()
        return 141  # 128 + SIGPIPE, as a shell reports it
    except (ValueError, OSError, RuntimeError, IndexError, KeyError, ImportError) as exc:
        if debug:
            raise
        print(f"handsearch: error: {_one_line(exc)}", file=sys.stderr)
        return 1


def _silence_stdout() -> None:
    """Point stdout at the null device, so the interpreter's last flush does not fail too."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        pass  # stdout is not a file descriptor (captured): nothing left to flush there


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return " ".join(text.split())
