"""Warm starts (``train cnn --init``): training goes on from a model file's network."""

import json

import numpy as np
import pytest
import torch

from handsearch.cli import main
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.regressors import CropBatch
from handsearch.regressors.cnn import HierCNN, HolisticCNN
from handsearch.regressors.training import TrainConfig, train_cnn

torch.set_num_threads(2)


def test_a_warm_start_goes_on_from_the_loaded_network(tiny_hiercnn, labelled_crops):
    """With a vanishing step the warm start keeps the file's predictions and output
    ranges; a fresh start on the same frames predicts something else."""
    other = labelled_crops.subset(range(6, 30))  # not the start's frames only
    start = HierCNN.load(tiny_hiercnn)
    before = start.predict(labelled_crops)
    warm = HierCNN.load(tiny_hiercnn)
    train_cnn(warm, other, config=TrainConfig(epochs=1, batch_size=8, lr=1e-12), seed=1,
              warm_start=True)  # fmt: skip
    assert warm.b == start.b and warm.width == start.width
    np.testing.assert_allclose(warm.predict(labelled_crops), before, atol=1e-4)
    fresh = HierCNN(width=4, seed=3)
    train_cnn(fresh, other, config=TrainConfig(epochs=1, batch_size=8, lr=1e-12), seed=1)
    assert np.abs(fresh.predict(labelled_crops) - before).max() > 1e-2
    with pytest.raises(ValueError, match="needs a trained model"):
        train_cnn(HierCNN(width=4), other, config=TrainConfig(epochs=1), warm_start=True)


def test_cli_warm_start_records_its_init_and_refuses_what_the_file_sets(
    tiny_hiercnn, tmp_path, capsys
):
    data = tmp_path / "data"
    assert main(["data", "synth", "--frames", "24", "--out", str(data), "--quiet"]) == 0
    out = tmp_path / "warm.pt"
    args = ["train", "cnn", "--data", str(data), "--frames", "0", "--epochs", "1",
            "--init", str(tiny_hiercnn), "--center", "depth", "--quiet"]  # fmt: skip
    assert main([*args, "--learning-rate", "0.0003", "--out", str(out)]) == 0
    model = HierCNN.load(out)
    assert model.width == 4 and model.b == HierCNN.load(tiny_hiercnn).b
    card = json.loads((tmp_path / "warm.pt.card.json").read_text())
    assert card["options"]["init"] == str(tiny_hiercnn) and card["options"]["lr"] == 0.0003
    capsys.readouterr()
    holistic = tmp_path / "holistic.pt"
    small = HolisticCNN(width=4, seed=0)
    batch = CropBatch.from_frames(generate_frames(12, SyntheticConfig(view="third"), seed=6))
    train_cnn(small, batch, config=TrainConfig(epochs=1, batch_size=8), seed=0)
    small.save(holistic)
    bad = {("--width", "8"): "--width comes from the --init model",
           ("--init", str(holistic)): "goes on from a cnn model",
           ("--learning-rate", "2"): "--learning-rate must be in (0, 1]"}  # fmt: skip
    for extra, message in bad.items():
        assert main([*args, *extra, "--out", str(tmp_path / "x.pt")]) == 2
        assert message in capsys.readouterr().err
    assert main(["train", "forest", "--learning-rate", "0.1", "--out", str(tmp_path / "x.pt")]) == 2
    assert "--learning-rate is an option of" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()
