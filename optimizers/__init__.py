"""Optimizer plugins speaking the ask/tell protocol (filled in by the optimizer issue)."""
