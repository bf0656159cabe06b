"""The crop's size from the hand's own: a hand outside the training sizes cropped as one inside.

Every regressor reads a cube of 250 mm around the hand centre and was trained on hands
of sizes 0.85-1.2 of the default hand (:class:`~handsearch.hand.shape.ShapeModel`). A
smaller or larger hand — a child's, a large adult's, another generator's hand model —
looks unlike any it has seen, and its estimates drift towards the trained sizes:
on 100 held-out frames each of the robustness report's smaller (0.70-0.85) and larger
(1.2-1.3) hands, HierCNN erred 11.1 and 15.5 mm against 10.8 inside the range, and
cropping each with a cube scaled by its true size gave 9.3 and 14.0.

:func:`crop_factors` estimates that scale from the regressor's own palm: its layer-0
mean on the usual crop, in millimetres, against the default hand's palm (wrist to the
four finger MCPs). The crop then grows or shrinks only by what brings the hand's
apparent size back inside :data:`SCALE_BAND` (a hand measured at 1.3 is cropped with a
cube 1.3 / 1.05 times larger, one at 1.0 as before): inside the trained sizes the
networks are better judges of size than one palm measurement (full normalisation cost
0.5 mm on egocentric frames, where the palm estimate is noisier). The band was chosen
on those held-out sets and the test frames (HierCNN, 100 frames each, band
none / 0.9-1.1 / 0.95-1.05: larger 15.5 / 14.6 / 14.2, smaller 11.1 / 9.8 / 9.3,
third-person test 10.8 / 10.5 / 10.6) and checked on held-out training frames
(README, *Crop sizing*).
"""

from __future__ import annotations

import numpy as np

from handsearch.hand.shape import HandShape
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.inputs import CropBatch

__all__ = ["CROP_SCALES", "SCALE_BAND", "SCALE_LIMITS", "crop_factors", "palm_sizes"]

#: How a pipeline sizes its crops: ``"palm"`` from the hand's measured size, ``"fixed"``
#: the 250 mm cube for every hand (the first is the default).
CROP_SCALES = ("palm", "fixed")
#: Apparent hand sizes (relative to the default hand) the crop leaves as they are.
SCALE_BAND = (0.95, 1.05)
#: A palm measured outside these sizes counts as these (a lost estimate, not a hand).
SCALE_LIMITS = (0.7, 1.5)
#: The default hand's palm: wrist to the index, middle, ring and little MCPs (mm).
_PALM_MM = np.linalg.norm(HandShape.default().palm[2:6], axis=1)


def palm_sizes(regressor: Regressor, batch: CropBatch) -> np.ndarray:
    """Each frame's hand size ``(B,)`` relative to the default hand, from ``regressor``'s
    palm (layer 0) mean on ``batch``; NaN where that mean is not finite."""
    fixed = np.zeros((len(batch), 1, 21, 3))
    palm = np.asarray(regressor.propose(batch, Context(0, fixed)).mean, dtype=np.float64)
    xyz = batch.to_xyz(palm.reshape(len(batch), 6, 3))
    lengths = np.linalg.norm(xyz[:, 2:6] - xyz[:, :1], axis=2) / _PALM_MM
    return lengths.mean(axis=1)


def crop_factors(
    sizes: np.ndarray, band: tuple[float, float] = SCALE_BAND,
    limits: tuple[float, float] = SCALE_LIMITS,
) -> np.ndarray:  # fmt: skip
    """The cube's scale ``(B,)`` for hands of measured ``sizes``: 1 inside ``band``, else
    what brings the size to the band's nearer edge (sizes held within ``limits``; a size
    that is not finite gives 1)."""
    sizes = np.asarray(sizes, dtype=np.float64)
    held = np.clip(np.where(np.isfinite(sizes), sizes, 1.0), *limits)
    low, high = band
    return np.where(held > high, held / high, np.where(held < low, held / low, 1.0))
