"""Gymnasium environments for hand pose search (filled in by the environments issue)."""
