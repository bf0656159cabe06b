"""Numba's on-disk cache: a second process that estimates a pose compiles nothing.

Every kernel is ``cache=True``; a fresh process should load them all from the cache
that the first process wrote, which is what makes a warm start fast (issue 15). Each
process is a real ``python`` subprocess with its own ``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

# One small HSO estimate (forest proposals, PSO, silver and golden energies, refined
# centre), then every handsearch kernel's cache hits and misses in this process.
SCRIPT = """
import json, sys
import numpy as np
from numba.core.registry import CPUDispatcher
from handsearch.data.sources import load_frames
from handsearch.search import build

pipeline, _ = build("HS_FO_P", chains=2, samples=6)
pipeline.estimate(load_frames("synthetic:third:test", 1), np.random.default_rng(0))
stats = {}
for name, module in list(sys.modules.items()):
    if name.startswith(("handsearch", "envs")):
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.signatures:
                s = value.stats
                stats[f"{name}.{attr}"] = [sum(s.cache_hits.values()), sum(s.cache_misses.values())]
print(json.dumps(stats))
"""


def _kernels(cache: str) -> dict[str, list[int]]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         env=env, timeout=600, check=True).stdout  # fmt: skip
    return json.loads(out.splitlines()[-1])


def test_a_second_process_loads_every_kernel_from_the_cache(tmp_path):
    cache = str(tmp_path / "numba")
    first = _kernels(cache)
    assert first and any(misses for _, misses in first.values())  # it compiled and wrote
    second = _kernels(cache)
    # the same kernels ran (a kernel only called from another compiles with it in the
    # first process, and is not loaded on its own in the second)
    assert second and second.keys() <= first.keys()
    compiled = sorted(name for name, (_, misses) in second.items() if misses)
    assert not compiled, f"compiled again in a second process: {compiled}"
    assert all(hits for hits, _ in second.values())
