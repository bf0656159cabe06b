"""Depth and part-label rendering of the sphere hand model (fast kernel + reference)."""

from __future__ import annotations

from handsearch.render.poses import render_poses
from handsearch.render.rasterize import render_spheres
from handsearch.render.visibility import (
    VISIBILITY_THRESHOLD,
    part_pixel_counts,
    reference_part_counts,
    visibility_from_parts,
)

__all__ = [
    "VISIBILITY_THRESHOLD",
    "part_pixel_counts",
    "reference_part_counts",
    "render_poses",
    "render_spheres",
    "visibility_from_parts",
]
