"""The names the command line offers as choices, in a module that imports nothing.

``handsearch --help`` must answer without importing torch, Numba or SciPy, so the
names its parser lists live here rather than in the modules that give them meaning.
``VIEWS``, ``SENSOR_PRESETS``, ``SPEC_HELP`` and ``WARM_STARTED`` are defined here only
(:mod:`handsearch.data.synthetic`, :mod:`handsearch.data.sensor` and
:mod:`handsearch.data.sources` import them); the other tuples name the keys of heavier
registries — :data:`handsearch.data.predictions.FORMATS`,
:data:`handsearch.regressors.zoo.REGRESSORS`, :data:`handsearch.search.variants.VARIANTS`
and :data:`handsearch.rl.train.ENVS` — and a test holds each equal to its registry.
"""

from __future__ import annotations

__all__ = [
    "BACKENDS",
    "DEFAULT_CENTER",
    "EGO_REGRESSORS",
    "EVAL_DATASETS",
    "RECIPES",
    "REGRESSOR_NAMES",
    "RL_ACTIONS",
    "RL_ALGOS",
    "RL_ENVS",
    "RL_REFINE_ACTIONS",
    "SENSOR_PRESETS",
    "SPEC_HELP",
    "VARIANT_NAMES",
    "VIEWS",
    "WARM_STARTED",
    "training_view",
]

#: Viewpoints of the synthetic data (third person, egocentric, any rotation).
VIEWS: tuple[str, ...] = ("third", "ego", "full")

#: Sensor models of the synthetic generator (:mod:`handsearch.data.sensor` defines them).
SENSOR_PRESETS: tuple[str, ...] = (
    "legacy",
    "clean",
    "structured-light",
    "time-of-flight",
    "coded-light",
)

#: Recipes of the built-in synthetic sets: ``realistic`` (the default: forearm, hand
#: shape, real-sensor presets, background), ``plain`` (the segmented hand of wave 1)
#: and ``free-arm`` (realistic before 2026-12-25: a forearm that may hide the hand).
RECIPES: tuple[str, ...] = ("realistic", "plain", "free-arm")

#: Where crops go unless told (``--center``): the shipped refiner's centre, which every
#: shipped regressor is trained on (a forearm pulls the depth-only estimate off the hand).
DEFAULT_CENTER = "refined"

#: What a ``--data`` spec may be, as the help and the errors say it.
SPEC_HELP = (
    "synthetic:third|ego|full:test|train[:plain], shards:DIR (or a shard DIR), "
    "icvl:DIR[:test|train], nyu:DIR[:test|train], msra:DIR[:subject], bighand:DIR"
)

#: Data sets whose published uvd prediction format ``handsearch eval`` reads.
EVAL_DATASETS: tuple[str, ...] = ("icvl", "nyu", "msra", "bighand")

#: Registered regressor names, in registry order.
REGRESSOR_NAMES: tuple[str, ...] = (
    "cnn", "cnn-holistic", "forest", "forest-holistic", "sgn", "mdn", "hmdn", "cnn-ego",
    "cnn-holi-sa", "cnn-holi-derot", "cnn-holistic-ego", "cnn-holi-sa-ego", "cnn-holi-derot-ego",
    "cnn-pg",
)  # fmt: skip

#: Regressors with test-time rotations (the hierarchical CNNs: ``HierCNN.rotations``).
ROTATED_REGRESSORS: tuple[str, ...] = ("cnn", "cnn-ego", "cnn-pg")

#: Regressors whose shipped model is egocentric: trained on ``synthetic:ego:train`` by
#: default (Chapter 6's density networks, the egocentric HierCNN and Chapter 4's three
#: egocentric baselines); the rest third-person.
EGO_REGRESSORS: tuple[str, ...] = (
    "sgn", "mdn", "hmdn", "cnn-ego", "cnn-holistic-ego", "cnn-holi-sa-ego", "cnn-holi-derot-ego",
)  # fmt: skip


#: The CNNs ``train --init`` warm-starts (:func:`~handsearch.regressors.training.train_cnn`
#: going on from a model file of the same network); defined here only.
WARM_STARTED: tuple[str, ...] = (
    "cnn", "cnn-ego", "cnn-holistic", "cnn-holistic-ego", "cnn-holi-sa", "cnn-holi-sa-ego",
)  # fmt: skip


def training_view(regressor: str) -> str:
    """The view of a regressor's default training data: ``ego`` or ``third``."""
    return "ego" if regressor in EGO_REGRESSORS else "third"


#: The named variants of Table 5.1 and the extensions, in table order.
VARIANT_NAMES: tuple[str, ...] = (
    "HolisticForest", "HierForest", "HolisticCNN", "HierCNN", "HS_FO_N", "HS_FO_P",
    "HS_CO_N", "HS_CO_P", "HS_FO_C", "HS_CO_C", "HS_FO_R", "HS_CO_R", "HS_MO_N", "HS_MO_P",
    "Hybr_Hier_SA", "HS_CO_PK", "HS_CO_P+R", "HS_FO_P+R", "Holi_Derot", "Holi_SA",
)  # fmt: skip

#: Environments ``handsearch train rl`` trains on.
RL_ENVS: tuple[str, ...] = ("HierarchicalPose-v0", "PoseRefine-v0")
#: Algorithms ``handsearch train rl --algo`` knows (:data:`handsearch.rl.train.ALGOS`; bc:
#: behaviour cloning of the oracle's actions, :mod:`handsearch.rl.imitate`).
RL_ALGOS: tuple[str, ...] = ("ppo", "a2c", "sac", "bc")
#: Action forms of HierarchicalPose-v0 (:data:`handsearch.rl.actions.ACTIONS`).
RL_ACTIONS: tuple[str, ...] = ("absolute", "residual", "search")
#: Action forms of PoseRefine-v0 (:data:`handsearch.rl.actions.REFINE_ACTIONS`).
RL_REFINE_ACTIONS: tuple[str, ...] = ("params", "joints", "search", "parts")

#: Where ``--backend`` runs a command's tasks (:data:`handsearch.scale.BACKENDS`).
BACKENDS: tuple[str, ...] = ("local", "ray")
