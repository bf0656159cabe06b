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
def labelled_crops():
    """30 labelled third-person crops (seed 21): enough to train and check a tiny CNN."""
    from handsearch.regressors import CropBatch

    return CropBatch.from_frames(generate_frames(30, SyntheticConfig(view="third"), seed=21))


@pytest.fixture(scope="session")
def tiny_hiercnn(labelled_crops, tmp_path_factory):
    """The file of a 4-wide HierCNN trained 2 epochs on the first 24 of labelled_crops."""
    import torch

    from handsearch.regressors.cnn import HierCNN
    from handsearch.regressors.training import TrainConfig, train_cnn

    torch.set_num_threads(2)
    model = HierCNN(width=4, seed=0)
    train_cnn(model, labelled_crops.subset(range(24)), val=labelled_crops.subset(range(24, 30)),
              config=TrainConfig(epochs=2, batch_size=8), seed=0)  # fmt: skip
    path = tmp_path_factory.mktemp("tiny-cnn") / "tiny-cnn.pt"
    model.save(path)
    return path


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(0)
