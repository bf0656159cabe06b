"""Shared fixtures: small synthetic frames and data sets made once per session."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import settings

from handsearch.data.synthetic import SyntheticConfig, generate_frames

settings.register_profile("handsearch", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("handsearch")


@pytest.fixture(autouse=True)
def _work_in_a_fresh_folder(tmp_path_factory, monkeypatch):
    """Run every test in an empty folder: a command's default output (runs/run) or any
    relative path then never touches, or depends on, the checkout or an earlier make run."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


@pytest.fixture(scope="session")
def third_frames():
    return list(generate_frames(8, SyntheticConfig(view="third"), seed=123))


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(0)
