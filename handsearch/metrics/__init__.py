"""How good a pose estimate is: joint errors and success curves, file evaluation, distributions.

* :mod:`handsearch.metrics.joints` — per-joint 3D errors, means per joint and layer,
  the three success-rate curves (re-exported here);
* :mod:`handsearch.metrics.files` — ``handsearch eval``: published prediction files
  against ground truth (:func:`evaluate_files`, re-exported here);
* :mod:`handsearch.metrics.distributions` — the sample-based metrics of Chapter 6.6
  for density regressors (import it from there: it sits above the regressors).
"""

from handsearch.metrics.files import evaluate_files
from handsearch.metrics.joints import (
    DEFAULT_THRESHOLDS_MM,
    LAYER_NAMES,
    SuccessCurves,
    joint_errors,
    layer_errors,
    success_curves,
    summarize,
)

__all__ = [
    "DEFAULT_THRESHOLDS_MM",
    "LAYER_NAMES",
    "SuccessCurves",
    "evaluate_files",
    "joint_errors",
    "layer_errors",
    "success_curves",
    "summarize",
]
