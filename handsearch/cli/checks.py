"""Usage checks that need the library: data specs and optimizer names and options.

A spec or an optimizer the command line names wrongly is a usage error (exit 2)
naming the flag, not a failure of the work.
"""

from __future__ import annotations

from typing import Any

from handsearch.cli.common import UsageError
from handsearch.data.sources import DataSpec, parse_spec
from handsearch.optimizers import make

__all__ = ["check_optimizer", "data_spec"]


def data_spec(command: str, text: str, flag: str = "--data") -> DataSpec:
    """The parsed data spec, or a usage error naming ``flag``."""
    try:
        return parse_spec(text)
    except ValueError as exc:
        raise UsageError(f"handsearch {command}: {flag}: {exc}") from None


def check_optimizer(
    command: str, name: str, options: dict[str, Any] | None = None, flag: str = "--optimizer"
) -> None:
    """Refuse an unknown optimizer (naming ``flag``) or options it does not take (``--option``)."""
    try:
        make(name)
    except (ValueError, TypeError) as exc:
        raise UsageError(f"handsearch {command}: {flag} {name}: {exc}") from None
    if options:
        try:
            make(name, **options)
        except (ValueError, TypeError) as exc:
            raise UsageError(f"handsearch {command}: --option: {exc}") from None
