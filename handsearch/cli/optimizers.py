"""``handsearch optimizers``: every registered optimizer and where it comes from."""

from __future__ import annotations

import argparse
import json

from handsearch.optimizers import describe

__all__ = ["optimizers_command"]


def optimizers_command(args: argparse.Namespace) -> int:
    """List the registered optimizers (a table, or JSON)."""
    infos = describe()
    if args.json:
        rows = [{"name": i.name, "origin": i.origin, "description": i.description} for i in infos]
        print(json.dumps(rows, indent=2))
        return 0
    name_w = max(len(i.name) for i in infos)
    origin_w = max(len(i.origin) for i in infos)
    for info in infos:
        print(f"{info.name:<{name_w}}  {info.origin:<{origin_w}}  {info.description}")
    return 0
