"""Shared fixtures: small synthetic frames and data sets made once per session."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import settings

from handsearch.data.synthetic import SyntheticConfig, generate_frames

settings.register_profile("handsearch", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("handsearch")


@pytest.fixture(scope="session")
def third_frames():
    return list(generate_frames(8, SyntheticConfig(view="third"), seed=123))


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(0)
