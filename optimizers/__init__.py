"""Optimizers for partial-pose search: one ask/tell protocol, a registry, and the built-ins.

>>> import numpy as np
>>> from handsearch.optimizers import Problem, minimize
>>> rng = np.random.default_rng(0)
>>> problem = Problem(energy=lambda X: (X**2).sum(axis=1),
...                   initial=rng.normal(2.0, 1.0, (30, 3)), scale=1.0)
>>> result = minimize("pso", problem, budget=900, rng=0)
>>> result.evaluations == 900 and result.f < 1e-3
True

Built-ins (registered on import): ``naive``, ``pso``, ``pso-pyswarms``, ``cma``,
``cma-ref``, ``random``, ``random-fixed``, ``rl`` (a trained policy; needs the ``rl``
extra) and the family ``nevergrad:<Name>``. Third-party
optimizers come through the entry-point group ``handsearch.optimizers``; see
:mod:`handsearch.optimizers.registry` and ``examples/sa_plugin``.
"""

from handsearch.optimizers import (  # noqa: F401  (imported to register the built-ins)
    cma_es,
    cma_package,
    naive,
    nevergrad_bridge,
    pso,
    pso_pyswarms,
    random_search,
    rl_policy,
)
from handsearch.optimizers.cma_es import CMAES
from handsearch.optimizers.cma_package import CMAPackage
from handsearch.optimizers.loop import minimize, minimize_batch
from handsearch.optimizers.naive import Naive
from handsearch.optimizers.nevergrad_bridge import NevergradOptimizer
from handsearch.optimizers.protocol import BatchProblem, BatchResult, Optimizer, Problem, Result
from handsearch.optimizers.pso import PSO
from handsearch.optimizers.pso_pyswarms import PyswarmsPSO
from handsearch.optimizers.random_search import RandomSearch
from handsearch.optimizers.registry import (
    ENTRY_POINT_GROUP,
    OptimizerInfo,
    available,
    describe,
    make,
    refresh,
    register,
    unregister,
)
from handsearch.optimizers.rl_policy import RLPolicy

__all__ = [
    "CMAES",
    "ENTRY_POINT_GROUP",
    "PSO",
    "BatchProblem",
    "BatchResult",
    "CMAPackage",
    "Naive",
    "NevergradOptimizer",
    "Optimizer",
    "OptimizerInfo",
    "Problem",
    "PyswarmsPSO",
    "RLPolicy",
    "RandomSearch",
    "Result",
    "available",
    "describe",
    "make",
    "minimize",
    "minimize_batch",
    "refresh",
    "register",
    "unregister",
]
