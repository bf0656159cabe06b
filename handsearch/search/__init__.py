"""The HSO pipeline and the named variants of Table 5.1."""

from handsearch.search.hso import HSO, Estimate

__all__ = ["HSO", "Estimate"]
