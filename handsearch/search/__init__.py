"""The HSO pipeline and the named variants of Table 5.1."""

from handsearch.search.hso import HSO, Estimate
from handsearch.search.variants import VARIANTS, Variant, build

__all__ = ["HSO", "VARIANTS", "Estimate", "Variant", "build"]
