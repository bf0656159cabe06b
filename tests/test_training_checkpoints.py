"""Model files that round only what they write: checkpoints leave the training run unchanged."""

import numpy as np
import pytest
import torch

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.regressors.derot_training import train_holi_derot
from handsearch.regressors.mdn_training import MDNTrainConfig, crops_and_visibility, train_mdn
from handsearch.regressors.training import TrainConfig, train_cnn
from handsearch.regressors.weights import rounded_state
from handsearch.regressors.zoo import load_regressor, make_regressor

torch.set_num_threads(1)

TINY = {"width": 4, "hidden": 32}
OPTIONS = {
    "cnn": {"width": 4},
    "cnn-holistic": {"width": 4},
    "cnn-holi-sa": {"width": 4},
    "cnn-holi-derot": {"width": 4},
    "sgn": TINY,
    "mdn": {**TINY, "components": 2},
    "hmdn": {**TINY, "components": 2},
}
NAMES = list(OPTIONS)


@pytest.fixture(scope="module")
def ego():
    """Eight labelled egocentric crops and their visibility: six to train on, two to validate."""
    return crops_and_visibility(generate_frames(8, SyntheticConfig(view="ego"), seed=2))


def _train(name, ego, checkpoint=None):
    """Two epochs of ``name`` on six frames, validated on two."""
    crops, visible = ego
    model = make_regressor(name, **OPTIONS[name])
    train, val = crops.subset(range(6)), crops.subset(range(6, 8))
    if name.startswith("cnn"):
        cfg = TrainConfig(epochs=2, batch_size=3, patience=5)
        trainer = train_holi_derot if name == "cnn-holi-derot" else train_cnn
        log = trainer(model, train, val=val, config=cfg, seed=4, checkpoint=checkpoint)
    else:
        labels = {"visible": visible[:6], "val_visible": visible[6:]} if name == "hmdn" else {}
        cfg = MDNTrainConfig(epochs=2, batch_size=3, patience=5)
        log = train_mdn(model, train, val=val, config=cfg, seed=4, checkpoint=checkpoint, **labels)
    return model, log


def _state(model):
    return {k: v.clone() for k, v in model.net_.state_dict().items()}


def _assert_same_state(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def _untrained(name, seed=0):
    model = make_regressor(name, **OPTIONS[name])
    torch.manual_seed(seed)
    model.net_ = model._build().eval()
    if name.startswith("cnn"):
        model.std_ = np.random.default_rng(seed).uniform(0.01, 0.1, (21, 3))
    return model


# --- model files ------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_saving_rounds_only_the_written_copy(name, tmp_path):
    model = _untrained(name)
    before = _state(model)
    std = None if getattr(model, "std_", None) is None else model.std_.copy()
    model.save(tmp_path / "m.pt")
    _assert_same_state(_state(model), before)  # the network in hand, bitwise
    if std is not None:
        np.testing.assert_array_equal(model.std_, std)
    loaded = load_regressor(name, tmp_path / "m.pt")
    _assert_same_state(_state(loaded), rounded_state(model.net_))  # the rounded copy, exactly
    # the file is float16: its weights are not the float32 ones in hand
    assert any(not torch.equal(before[k], v) for k, v in _state(loaded).items())
    loaded.save(tmp_path / "again.pt")  # a loaded model is its file: saving it again is exact
    _assert_same_state(_state(load_regressor(name, tmp_path / "again.pt")), _state(loaded))


@pytest.mark.parametrize("name", NAMES)
def test_checkpoints_leave_the_training_run_unchanged(name, ego, tmp_path):
    plain, plain_log = _train(name, ego)
    path = tmp_path / "best.pt"
    saved, saved_log = _train(name, ego, checkpoint=path)
    # epoch 0 is always an improvement, so epoch 1 trains after a checkpoint was written
    assert saved_log.best_epoch >= 0 and len(saved_log.loss) == 2
    assert saved_log.loss == plain_log.loss
    assert saved_log.val_mm == plain_log.val_mm
    assert saved_log.best_epoch == plain_log.best_epoch
    _assert_same_state(_state(saved), _state(plain))
    stored = load_regressor(name, path)
    _assert_same_state(_state(stored), rounded_state(saved.net_))
    if name.startswith("cnn"):
        np.testing.assert_array_equal(stored.std_, saved.std_.astype(np.float32))
