"""Regressors that propose distributions over partial poses, and the proposals themselves."""

from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.forest import HierForest, HolisticForest
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.mdn import HMDN, MDN, SGN
from handsearch.regressors.occlusion_proposal import OcclusionProposal
from handsearch.regressors.proposals import (
    Empirical,
    Gaussian,
    GaussianMixture,
    Independent,
    Proposal,
)

__all__ = [
    "HMDN",
    "MDN",
    "SGN",
    "Context",
    "CropBatch",
    "Empirical",
    "Gaussian",
    "GaussianMixture",
    "HierForest",
    "HolisticForest",
    "Independent",
    "OcclusionProposal",
    "Proposal",
    "Regressor",
]
