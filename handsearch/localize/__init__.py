"""Hand localisation: the reference point of the hand, the learned centre refiner, centre choice.

Every regressor sees the cube crop around a hand centre. This package is the one home
of where that centre comes from: :func:`reference_point` (the point of the hand a
centre should hit), :class:`CenterRefiner` (a small CNN that moves the depth-only
estimate there, iterated, with an optional fine stage that takes over near the hand),
:func:`train_localizer`, the ``center=`` protocol
(:func:`resolve_center`: ``depth``, ``refined``, ``gt`` or a centre file) and the check
that a centre has a hand at it (:func:`check_hand_near`).
"""

from handsearch.energy.observation import hand_problem_at
from handsearch.localize.blob import NoHandError, check_hand_near, has_hand_near
from handsearch.localize.centers import (
    CENTER_CHOICES,
    CENTER_HELP,
    DEFAULT_CENTER,
    CenterFileError,
    CenterSource,
    DepthCenters,
    FileCenters,
    RefinedCenters,
    TruthCenters,
    center_name,
    read_center_file,
    resolve_center,
    write_center_file,
)
from handsearch.localize.reference import REFERENCE_JOINTS, frame_label, reference_point
from handsearch.localize.refiner import DEFAULT_LOCALIZER, CenterRefiner, load_localizer
from handsearch.localize.training import (
    LocalizerConfig,
    RealisticFrames,
    center_errors,
    run_localizer_training,
    train_localizer,
)

__all__ = [
    "CENTER_CHOICES",
    "CENTER_HELP",
    "DEFAULT_CENTER",
    "DEFAULT_LOCALIZER",
    "REFERENCE_JOINTS",
    "CenterFileError",
    "CenterRefiner",
    "CenterSource",
    "DepthCenters",
    "FileCenters",
    "LocalizerConfig",
    "NoHandError",
    "RealisticFrames",
    "RefinedCenters",
    "TruthCenters",
    "center_errors",
    "center_name",
    "check_hand_near",
    "frame_label",
    "hand_problem_at",
    "has_hand_near",
    "load_localizer",
    "read_center_file",
    "reference_point",
    "resolve_center",
    "run_localizer_training",
    "train_localizer",
    "write_center_file",
]
