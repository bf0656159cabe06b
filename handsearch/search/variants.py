"""The named variants of Table 5.1 and their extensions, as (regressor, optimizer) pairs.

``HolisticForest``, ``HierForest``, ``HolisticCNN`` and ``HierCNN`` are the
deterministic baselines (no sampling: each layer's proposal mean, one chain);
``HS_FO_N`` / ``HS_FO_P`` / ``HS_CO_N`` / ``HS_CO_P`` are HSO with the forest (F) or
CNN (C) regressor and naive (N) or PSO (P) search; ``HS_FO_C`` / ``HS_CO_C`` use CMA-ES
(``cma``, natively batched) and ``HS_FO_R`` / ``HS_CO_R`` the ``rl`` optimizer (the
shipped residual policies ``rl``, imitating the oracle, and ``rl-cnn``, PPO's; one per
regressor);
``HS_MO_N`` / ``HS_MO_P`` take the occlusion-aware proposals of the HMDN (Chapter 6).
``Hybr_Hier_SA`` is Chapter 4's method: the CNN hierarchy with partial PSO in the
bone-rotation space under kinematic constraints (one chain); ``HS_CO_PK`` is the same
search inside HSO with N chains and golden selection. ``HS_CO_P+R`` and ``HS_FO_P+R``
are HS_CO_P and HS_FO_P whose answer is recombined finger by finger from the chains
(:mod:`handsearch.search.recombine`; not in the thesis), drawing at the full spread.
``Holi_Derot`` and ``Holi_SA`` are Chapter 4's other two holistic baselines
(:mod:`handsearch.regressors.holistic_cascade`), deterministic like ``HolisticCNN``:
with ``HierCNN`` (Hier_SA) and ``Hybr_Hier_SA`` they make Chapter 4's comparison.
The CNN's golden-picked variants (``HS_CO_N``, ``HS_CO_P``, ``HS_CO_C``, ``HS_CO_PK``)
draw at :data:`CNN_SPREAD` of the CNN's residual spread, the forest's (``HS_FO_N``,
``HS_FO_P``, ``HS_FO_C``) at :data:`FOREST_SPREAD` of their leaf samples' distance from
the leaf mean: the thesis jitters the CNN's estimate "with manually set variance"
(Chapter 6.1), and these are the settings chosen on held-out training-distribution
frames (``benchmarks/spread_experiment.py``); the ``+R`` rows and the RL policies'
(trained on the full spread) draw at 1.
Any other pair composes through :func:`build` with a regressor and an optimizer name.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

from handsearch.localize.centers import CenterSource
from handsearch.names import DEFAULT_CENTER
from handsearch.regressors.base import Regressor
from handsearch.regressors.zoo import load_regressor
from handsearch.search.hso import HSO
from handsearch.search.recombine import RECOMBINE_AVERAGE

__all__ = ["CMA_OPTIONS", "CNN_SPREAD", "FOREST_SPREAD", "VARIANTS", "Variant", "build"]

#: Draw spread of the CNN variants picked by the golden energy (HSO(spread=)): on 100
#: frames 200,000+ of synthetic:third:train / :ego:train, HS_CO_P at spread 0.125 /
#: 0.25 / 0.5 / 1 gave 9.5 / 9.3 / 9.3 / 10.3 mm third-person, 16.2 / 16.3 / 17.0 /
#: 20.1 egocentric (HierCNN 10.2 / 17.0); recombination is best at 1 third-person.
CNN_SPREAD = 0.25
#: The same for the forest's golden-picked variants: HS_FO_P at 0.25 / 0.375 / 0.5 /
#: 0.75 / 1 gave 15.9 / 15.2 / 15.0 / 15.2 / 16.7 mm (HierForest 20.3), HS_FO_N at
#: 0.5 / 1 17.1 / 18.4; recombination 12.6 at both 0.5 and 1.
FOREST_SPREAD = 0.5
#: CMA-ES's options in HS_FO_C and HS_CO_C: a population of 30, PSO's swarm, so the
#: budget of 150 is 5 generations as it is 5 PSO iterations. Hansen's default λ = 4 +
#: ⌊3 ln d⌋ (12 for the 15-18 dimensions of a layer) spends it in 12 generations of
#: too few samples each: on 100 frames 200,000+ of synthetic:third:train, λ = 12 / 20
#: / 30 / 50 gave HS_CO_C 8.43 / 8.16 / 8.00 / 8.01 mm and HS_FO_C 17.64 / 17.17 /
#: 17.03 / 16.02, and the fewer generations decompose C less often (6.2 -> 8.8 frames/s).
CMA_OPTIONS = (("popsize", 30),)


@dataclass(frozen=True)
class Variant:
    """One row of the grid: which regressor proposes, which optimizer searches."""

    name: str
    regressor: str
    optimizer: str | None
    decomposition: str
    sampling: bool
    space: str = "joints"
    chains: int | None = None  # fixed chain count (None: the caller's N)
    select: str = "golden"  # how the answer is chosen among the chains (HSO(select=))
    options: tuple[tuple[str, Any], ...] = ()  # the optimizer's options (a user's override)
    spread: float = 1.0  # draws' distance from the proposal mean, scaled (HSO(spread=))

    @property
    def regressor_kind(self) -> str:
        """``Random forest``, ``CNN`` (as Table 5.1 writes them) or ``MDN`` (Chapter 6)."""
        if self.regressor in ("sgn", "mdn", "hmdn"):
            return "MDN"
        return "CNN" if self.regressor.startswith("cnn") else "Random forest"


#: Regressors the grid's table calls holistic: all joints at once, no kinematic hierarchy.
HOLISTIC = ("cnn-holistic", "forest-holistic", "cnn-holi-sa", "cnn-holi-derot", "sgn", "mdn",
            "hmdn", "cnn-holistic-ego", "cnn-holi-sa-ego", "cnn-holi-derot-ego")  # fmt: skip


def _variant(name: str, regressor: str, optimizer: str | None, **kwargs: Any) -> Variant:
    holistic = regressor in HOLISTIC
    return Variant(name, regressor, optimizer, "Holistic" if holistic else "Hierarchical",
                   optimizer is not None, **kwargs)  # fmt: skip


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        _variant("HolisticForest", "forest-holistic", None),
        _variant("HierForest", "forest", None),
        _variant("HolisticCNN", "cnn-holistic", None),
        _variant("HierCNN", "cnn", None),
        _variant("HS_FO_N", "forest", "naive", spread=FOREST_SPREAD),
        _variant("HS_FO_P", "forest", "pso", spread=FOREST_SPREAD),
        _variant("HS_CO_N", "cnn", "naive", spread=CNN_SPREAD),
        _variant("HS_CO_P", "cnn", "pso", spread=CNN_SPREAD),
        _variant("HS_FO_C", "forest", "cma", spread=FOREST_SPREAD, options=CMA_OPTIONS),
        _variant("HS_CO_C", "cnn", "cma", spread=CNN_SPREAD, options=CMA_OPTIONS),
        _variant("HS_FO_R", "forest", "rl"),
        _variant("HS_CO_R", "cnn", "rl", options=(("policy", "rl-cnn"),)),
        _variant("HS_MO_N", "hmdn", "naive"),
        _variant("HS_MO_P", "hmdn", "pso"),
        _variant("Hybr_Hier_SA", "cnn", "pso", space="bones", chains=1),
        _variant("HS_CO_PK", "cnn", "pso", space="bones", spread=CNN_SPREAD),
        _variant("HS_CO_P+R", "cnn", "pso", select="recombine"),
        _variant("HS_FO_P+R", "forest", "pso", select="recombine"),
        _variant("Holi_Derot", "cnn-holi-derot", None),
        _variant("Holi_SA", "cnn-holi-sa", None),
    )
}


def build(
    variant: str | None = None,
    *,
    regressor: str | Regressor | None = None,
    optimizer: str | None = None,
    chains: int = 100,
    samples: int = 150,
    silver: bool = True,
    options: dict[str, Any] | None = None,
    space: str = "joints",
    model_path: str | None = None,
    center: str | CenterSource | None = DEFAULT_CENTER,
    silver_options: dict[str, Any] | None = None,
    golden_options: dict[str, Any] | None = None,
    select: str | None = None,
    recombine_average: int = RECOMBINE_AVERAGE,
    spread: float | None = None,
    rotations: int = 1,
    crop_scale: str = "palm",
    verifier: Any = None,
) -> tuple[HSO, Variant]:
    """An HSO pipeline for a named variant, or for any regressor × optimizer pair.

    With a variant name, ``regressor`` and ``optimizer`` must not be given; without
    one, the pair is named ``<regressor>+<optimizer>`` (``optimizer=None``: the
    deterministic regressor) and searches in ``space`` (``joints`` or ``bones``).
    ``model_path`` loads the regressor from that file instead of the shipped model;
    ``center`` is where the crops go (:func:`handsearch.localize.resolve_center`);
    ``silver_options`` and ``golden_options`` go to the energies (:class:`HSO`);
    ``select`` overrides the variant's selection (``golden`` or ``recombine``);
    ``recombine_average`` is the recombination's k (:class:`HSO`; 1: the greedy form);
    ``spread`` overrides the variant's draw spread (:class:`HSO`; None: the variant's);
    ``rotations`` > 1 averages a hierarchical CNN's estimates over that many in-plane
    turns of its input (:class:`~handsearch.regressors.cnn.HierCNN`; others refuse it):
    every layer's for the CNN alone, the palm's only in a search, whose N chains would
    make the fingers' turns cost K times the network's time (for HS_CO_P on 100 test
    frames with the 8-wide CNN, 10.1 mm either way, at 2.4 times the time with the
    fingers turned). ``crop_scale`` sizes the crops for the hand (:class:`HSO`);
    ``verifier`` (a model file or a :class:`~handsearch.verify.Verifier`) is the learned
    verifier of ``select="verifier"`` or ``"verifier+golden"`` (default: the shipped one).
    """
    if variant is not None:
        if regressor is not None or optimizer is not None:
            raise ValueError("give either a variant or a regressor and optimizer, not both")
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; known variants: {', '.join(VARIANTS)}")
        spec = VARIANTS[variant]
    else:
        if regressor is None:
            raise ValueError("give a variant, or a regressor (and an optimizer)")
        name = regressor if isinstance(regressor, str) else regressor.name
        suffix = "+bones" if space == "bones" else ""
        spec = _variant(f"{name}+{optimizer or 'mean'}{suffix}", name, optimizer, space=space)
    if isinstance(regressor, Regressor):
        model = regressor
    else:
        model = load_regressor(spec.regressor, model_path)
    if rotations != 1:
        if not hasattr(model, "rotations"):
            raise ValueError(
                f"rotations = {rotations}: the {model.name} regressor has no test-time "
                "rotations (the hierarchical CNNs have: cnn, cnn-ego, cnn-pg)"
            )
        model = copy.copy(model)  # the loaded model is shared; the network is not copied
        model.rotations = rotations
        model.rotate_fingers = spec.optimizer is None
    options = {**dict(spec.options), **(options or {})} or None
    pipeline = HSO(model, spec.optimizer, chains=spec.chains or chains, samples=samples,
                   silver=silver, optimizer_options=options, space=spec.space,
                   center=center, silver_options=silver_options,
                   golden_options=golden_options,
                   select=select or spec.select,
                   recombine_average=recombine_average,
                   spread=spec.spread if spread is None else spread,
                   crop_scale=crop_scale, verifier=verifier)  # fmt: skip
    return pipeline, spec
