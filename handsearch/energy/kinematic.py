"""The partial energy with kinematic constraints E_p = P·Q (Chapter 4.6, eq. 4.7).

A layer's partial pose is searched in the bone-rotation space of
:class:`handsearch.hand.LayerParameterization` (layer 0: palm quaternion and
translation, placed by Kabsch; layers 1-3: one bone rotation per finger, bone lengths
kept), so every hypothesis is a kinematically valid partial pose. ``P`` is the
Gaussian prior of a sample around the regressor's estimate (diagonal covariance,
set by hand as in the thesis) and ``Q`` the silver likelihood of the joints it
produces, ``Q ∝ exp(-E_Ag / temperature)``. Optimizers minimise, so the energy
returned is ``-log(P·Q)`` up to a constant:
``½ Σ ((φ' - φ) / σ)² + E_Ag(joints(φ')) / temperature``.
"""

from __future__ import annotations

import numpy as np

from handsearch.energy.silver import SilverEnergy
from handsearch.hand.layer_params import LAYER_DIMS, LayerParameterization
from handsearch.hand.skeleton import LAYERS, NUM_JOINTS

__all__ = ["KinematicEnergy", "default_sigma"]


def default_sigma(layer: int) -> np.ndarray:
    """Prior spread of each parameter of a layer: 0.05 per quaternion component and
    10 mm for the palm; 0.25 rad per bone-rotation component for the fingers."""
    if layer == 0:
        return np.array([0.05] * 4 + [10.0] * 3)
    if layer in (1, 2, 3):
        return np.full(15, 0.25)
    raise ValueError(f"layer must be 0, 1, 2 or 3, got {layer}")


class KinematicEnergy:
    """``energy(params (P, d)) -> (P,)`` for one layer of one frame, around an estimate.

    ``estimate`` is a full pose ``(21, 3)`` mm whose earlier layers are the joints
    already fixed and whose layer ``layer`` is the regressor's estimate; the prior
    mean is that estimate's parameters.
    """

    def __init__(
        self,
        silver: SilverEnergy,
        layer: int,
        estimate: np.ndarray,
        *,
        sigma: np.ndarray | None = None,
        temperature_mm: float = 10.0,
        codec: LayerParameterization | None = None,
    ) -> None:
        self.silver = silver
        self.layer = int(layer)
        self.codec = codec or LayerParameterization(silver.shape)
        estimate = np.asarray(estimate, dtype=np.float64)
        if estimate.shape != (NUM_JOINTS, 3) or not np.all(np.isfinite(estimate)):
            raise ValueError(f"estimate must be a finite (21, 3) pose, got {estimate.shape}")
        self.fixed = estimate
        self.mean = self.codec.encode(estimate[None], self.layer)[0]
        self.sigma = default_sigma(self.layer) if sigma is None else np.asarray(sigma, float)
        if self.sigma.shape != (LAYER_DIMS[self.layer],) or np.any(self.sigma <= 0):
            raise ValueError(
                f"sigma must be {LAYER_DIMS[self.layer]} positive values for layer {self.layer}"
            )
        if not temperature_mm > 0:
            raise ValueError(f"temperature_mm must be positive, got {temperature_mm}")
        self.temperature_mm = float(temperature_mm)
        self.joint_ids = list(LAYERS[self.layer])

    @property
    def dim(self) -> int:
        """Number of parameters of the layer."""
        return LAYER_DIMS[self.layer]

    def joints(self, params: np.ndarray) -> np.ndarray:
        """The layer's joints ``(P, K, 3)`` mm produced by parameters ``(P, d)``."""
        return self.codec.decode(np.atleast_2d(params), self.fixed, self.layer)

    def sample(self, m: int, rng: np.random.Generator) -> np.ndarray:
        """``m`` parameter samples ``(m, d)`` from the prior (the thesis draws 100 per layer)."""
        rng = np.random.default_rng(rng)
        return self.mean + rng.normal(size=(m, self.dim)) * self.sigma

    def __call__(self, params: np.ndarray) -> np.ndarray:
        """``-log P - log Q`` ``(P,)`` of parameter hypotheses ``(P, d)``."""
        params = np.atleast_2d(np.asarray(params, dtype=np.float64))
        prior = 0.5 * np.sum(((params - self.mean) / self.sigma) ** 2, axis=1)
        return prior + self.silver(self.joints(params), self.joint_ids) / self.temperature_mm
