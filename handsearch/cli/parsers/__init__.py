"""The argument parsers of the command groups, built from light modules only.

Each module adds its subcommands to the top-level parser and names, with
``handler="module:function"``, the function that carries a command out; the
dispatcher in :mod:`handsearch.cli.main` imports that module only when the command
runs, so ``--help`` never loads the numerical stack.
"""
