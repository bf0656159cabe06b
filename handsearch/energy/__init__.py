"""Energies that score pose hypotheses against a depth image: silver, golden, kinematic."""

from handsearch.energy.golden import GoldenEnergy
from handsearch.energy.kinematic import KinematicEnergy, default_sigma
from handsearch.energy.observation import SPACES, Observation
from handsearch.energy.silver import SilverEnergy

__all__ = [
    "SPACES",
    "GoldenEnergy",
    "KinematicEnergy",
    "Observation",
    "SilverEnergy",
    "default_sigma",
]
