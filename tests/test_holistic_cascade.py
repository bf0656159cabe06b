"""Chapter 4's baselines Holi_SA and Holi_Derot: training, files, the rotation, the variants."""

import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand import LAYERS
from handsearch.regressors import Context, CropBatch
from handsearch.regressors.augment import warp
from handsearch.regressors.cnn import HolisticCNN, theta_of
from handsearch.regressors.derot_training import angle_errors, train_holi_derot
from handsearch.regressors.holistic_cascade import (
    ANGLE_BINS,
    DerotNet,
    HoliDerot,
    HoliSA,
    angle_bin,
    bin_angle,
    wrap_angle,
)
from handsearch.regressors.inputs import in_plane_angle
from handsearch.regressors.train_job import run_training
from handsearch.regressors.training import TrainConfig, train_cnn
from handsearch.regressors.zoo import load_model_file, load_regressor, make_regressor
from handsearch.search.hso import HSO
from handsearch.search.variants import VARIANTS, build

torch.set_num_threads(1)

#: Two epochs, no augmentation, a constant rate: a tiny run whose loss must fall.
TINY = TrainConfig(epochs=2, batch_size=6, lr=3e-3, patience=5, rotate_deg=0, translate=0,
                   scale=(1.0, 1.0), lr_schedule="constant")  # fmt: skip


@pytest.fixture(scope="module")
def crops():
    return CropBatch.from_frames(generate_frames(40, SyntheticConfig(view="third"), seed=9))


@pytest.fixture(scope="module")
def trained(crops):
    """A tiny HoliSA and HoliDerot, each trained on 30 crops and validated on 6."""
    train, val = crops.subset(range(30)), crops.subset(range(30, 36))
    sa = HoliSA(width=4, seed=0)
    sa_log = train_cnn(sa, train, val=val, config=TINY, seed=0)
    derot = HoliDerot(width=4, seed=0)
    angle_log = []
    derot_log = train_holi_derot(
        derot, train, val=val, config=TINY, seed=0,
        angle_progress=lambda epoch, loss, error_deg: angle_log.append(loss),
    )  # fmt: skip
    return {"cnn-holi-sa": (sa, sa_log), "cnn-holi-derot": (derot, derot_log),
            "angle_loss": angle_log}  # fmt: skip


@pytest.mark.parametrize("name", ["cnn-holi-sa", "cnn-holi-derot"])
def test_a_tiny_model_learns_and_proposes_every_layer(name, trained, crops):
    model, log = trained[name]
    assert len(log.loss) == 2 and log.loss[1] < log.loss[0]  # the training loss falls
    assert np.all(np.isfinite(log.val_mm)) and model.std_.shape == (21, 3)
    assert np.all(model.std_ > 0)
    test = crops.subset(range(36, 40))
    fixed = np.repeat(test.joints[:, None].astype(np.float64), 3, axis=1)
    pose = model.predict(test)
    assert pose.shape == (4, 21, 3) and np.all(np.isfinite(pose))
    for layer in range(4):
        p = model.propose(test, Context(layer, fixed))
        assert p.batch_shape == (4, 3) and p.dim == 3 * len(LAYERS[layer])
        # holistic: every chain gets the one estimate, whatever was fixed before
        np.testing.assert_array_equal(p.mean[:, 0], p.mean[:, 2])
        np.testing.assert_allclose(p.mean[:, 0].reshape(4, -1, 3), pose[:, list(LAYERS[layer])])
        assert np.all(np.isfinite(p.sample(5, 0)))


def test_holi_sa_refines_the_initial_stage(trained, crops):
    model, _ = trained["cnn-holi-sa"]
    x = torch.from_numpy(crops.images[36:40, None])
    with torch.no_grad():
        initial, refined = model.net_(x)
    assert initial.shape == refined.shape == (4, 21, 3)
    step = (refined - initial).abs().amax(dim=(1, 2))
    assert torch.all(step > 0) and torch.all(step < model.net_.b0 * 10)


def test_holi_derot_trains_its_classifier_first(trained, crops):
    model, _ = trained["cnn-holi-derot"]
    assert len(trained["angle_loss"]) == 2 and trained["angle_loss"][1] < trained["angle_loss"][0]
    assert 0 <= model.angle_error_deg < 180
    errors = angle_errors(model, crops.subset(range(30, 36)))
    assert errors.shape == (6,) and torch.all(errors.abs() <= math.pi)
    # the predicted angle is a bin centre
    theta = torch.from_numpy(model.predict_angle(crops.subset(range(4)))).float()
    np.testing.assert_allclose(bin_angle(angle_bin(theta)), theta, atol=1e-5)


def test_train_cnn_refuses_holi_derot(crops):
    with pytest.raises(TypeError, match="train_holi_derot"):
        train_cnn(HoliDerot(width=4), crops.subset(range(8)), config=TINY)


@pytest.mark.parametrize("name", ["cnn-holi-sa", "cnn-holi-derot"])
def test_a_loaded_model_predicts_as_its_file_and_refuses_other_kinds(name, trained, crops,
                                                                      tmp_path):  # fmt: skip
    model, _ = trained[name]
    model.save(tmp_path / "m.pt")
    loaded = load_regressor(name, tmp_path / "m.pt")
    loaded.save(tmp_path / "again.pt")
    again = load_model_file(tmp_path / "again.pt")  # the kind from the header
    assert type(again) is type(model)
    test = crops.subset(range(36, 40))
    np.testing.assert_array_equal(loaded.predict(test), again.predict(test))
    np.testing.assert_array_equal(loaded.std_, again.std_)
    # the model in hand keeps float32 weights: within float16 rounding of its file (a
    # rotation bin may flip, so Holi_Derot compares its upright network's angle-free part)
    if name == "cnn-holi-sa":
        np.testing.assert_allclose(model.predict(test), loaded.predict(test), atol=5e-3)
        assert loaded.b0 == model.b0
    else:
        assert loaded.angle_error_deg == pytest.approx(model.angle_error_deg)
        assert loaded.bins == ANGLE_BINS
    others = [c for c in (HolisticCNN, HoliSA, HoliDerot) if c.kind != name]
    for other in others:
        with pytest.raises(ValueError, match=f"holds a '{name}' model, not '{other.kind}'"):
            other.load(tmp_path / "m.pt")


class _Known(nn.Module):
    """A "network" that answers given joints whatever it is shown."""

    def __init__(self, joints):
        super().__init__()
        self.joints = joints

    def forward(self, images):
        return self.joints, None


def test_rotating_a_crop_upright_and_its_joints_back_is_exact(crops):
    x = torch.from_numpy(crops.images[:8, None])
    y = torch.from_numpy(crops.joints[:8])
    theta = theta_of(y)
    upright_x, upright_y = warp(x, y, -theta)
    np.testing.assert_allclose(in_plane_angle(upright_y.numpy()), 0.0, atol=1e-5)
    np.testing.assert_array_equal(DerotNet.upright(x, theta), upright_x)
    np.testing.assert_allclose(DerotNet.rotate_back(upright_y, theta), y, atol=1e-6)
    assert torch.equal(DerotNet.rotate_back(upright_y, theta)[..., 2], y[..., 2])  # depth kept
    # the whole pipeline: a classifier that knows θ and a network that knows the upright
    # pose give back the crop's joints
    net = DerotNet(width=4)
    net.angle.predict = lambda images: theta
    net.pose = _Known(upright_y)
    pose, predicted = net(x)
    np.testing.assert_allclose(pose, y, atol=1e-6)
    assert torch.equal(predicted, theta)


def test_angle_bins_and_their_centres_round_trip():
    bins = torch.arange(ANGLE_BINS)
    assert torch.equal(angle_bin(bin_angle(bins)), bins)
    theta = torch.linspace(-3 * math.pi, 3 * math.pi, 2001) + 1e-3  # off the bin edges
    centre = bin_angle(angle_bin(theta))
    half = math.pi / ANGLE_BINS
    assert torch.all(wrap_angle(centre - theta).abs() <= half + 1e-5)
    assert torch.equal(angle_bin(theta), angle_bin(theta + 2 * math.pi))
    assert angle_bin(torch.tensor([math.pi])) == angle_bin(torch.tensor([-math.pi])) == 0
    assert angle_bin(torch.tensor([0.0])) == ANGLE_BINS // 2


@pytest.mark.parametrize(
    ("variant", "name"), [("Holi_SA", "cnn-holi-sa"), ("Holi_Derot", "cnn-holi-derot")]
)
def test_the_named_variants_are_deterministic_and_run_in_hso(variant, name, trained, tmp_path):
    spec = VARIANTS[variant]
    assert spec.regressor == name and spec.optimizer is None and not spec.sampling
    assert spec.decomposition == "Holistic" and spec.regressor_kind == "CNN"
    model, _ = trained[name]
    model.save(tmp_path / "m.pt")
    pipeline, _ = build(
        variant, model_path=str(tmp_path / "m.pt"), center="depth", crop_scale="fixed"
    )  # the 250 mm crops predict() reads
    frames = list(generate_frames(2, SyntheticConfig(view="third"), seed=5))
    a = pipeline.estimate(frames, rng=0)
    b = pipeline.estimate(frames, rng=1)
    poses = np.stack([e.pose for e in a])
    np.testing.assert_array_equal(poses, np.stack([e.pose for e in b]))
    batch = CropBatch.from_frames(frames)
    np.testing.assert_allclose(poses, batch.to_xyz(pipeline.regressor.predict(batch)))
    # and as the proposals of a sampling search
    est = HSO(model, "pso", chains=3, samples=6, center="depth").estimate(frames[:1], rng=0)
    assert est[0].chains.shape == (3, 21, 3) and np.all(np.isfinite(est[0].pose))


@pytest.mark.parametrize("name", ["cnn-holi-sa", "cnn-holi-derot"])
def test_the_train_command_trains_the_new_regressors(name, tmp_path):
    out = tmp_path / f"{name}.pt"
    card = run_training(name, out, frames=12, epochs=1, quiet=True, center="depth",
                        regressor_options={"width": 4})  # fmt: skip
    assert type(load_model_file(out)) is type(make_regressor(name))
    saved = json.loads((tmp_path / f"{name}.pt.card.json").read_text())
    assert saved["regressor"] == name and len(saved["validation_mm_per_layer"]) == 4
    assert ("angle_error_deg" in card["options"]) == (name == "cnn-holi-derot")
