"""The ``handsearch`` command line, one module per command group.

:mod:`~handsearch.cli.main` holds :func:`main` (the console script), the top-level
parser and the mapping of errors to exit codes; :mod:`~handsearch.cli.parsers`
the parsers of each group, built from light modules; :mod:`~handsearch.cli.data`,
:mod:`~handsearch.cli.evaluate`, :mod:`~handsearch.cli.run`,
:mod:`~handsearch.cli.train` and :mod:`~handsearch.cli.optimizers` carry the
commands out and are imported only when their command runs.
"""

from handsearch.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
