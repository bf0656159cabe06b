"""Parser of ``handsearch optimizers``."""

from __future__ import annotations

import argparse

__all__ = ["add_parsers"]


def add_parsers(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    """Add ``optimizers``."""
    optimizers = jobs.add_parser(
        "optimizers",
        help="list the registered optimizers",
        formatter_class=fmt,
        description="Every registered optimizer with a one-line description and where it "
        "comes from: built-in, an installed distribution's entry point (group "
        "handsearch.optimizers) or registered at runtime.",
    )
    optimizers.add_argument("--json", action="store_true", help="print JSON instead of a table")
    optimizers.set_defaults(handler="handsearch.cli.optimizers:optimizers_command")
