"""The Chapter 6.6 evaluation of density regressors: sample errors, set distance, eval-dist."""

import json

import numpy as np
import pytest
import torch

from handsearch.cli import main
from handsearch.data.shards import ShardDataset
from handsearch.data.synthetic import SyntheticConfig, generate_frames, synthesize
from handsearch.hand import LAYERS
from handsearch.metrics.distributions import (
    check_sample_counts,
    draw_joint_samples,
    evaluate_distributions,
    joint_errors_of_samples,
    label_sets,
)
from handsearch.regressors.base import Regressor
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.mdn import HMDN, SGN
from handsearch.regressors.proposals import Proposal

torch.set_num_threads(1)

CONTRACT = {"visible_mm", "occluded_mm", "min_of_k_mm", "set_distance_mm", "regressor",
            "frames", "config", "alternatives"}  # fmt: skip


def untrained(cls, **kw):
    model = cls(width=4, hidden=32, **kw)
    torch.manual_seed(0)
    model.net_ = model._build().eval()
    return model


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Five egocentric frames with up to 3 alternatives per occluded finger; tiny models."""
    root = tmp_path_factory.mktemp("eval-dist")
    synthesize(root / "ego-alt", 5, SyntheticConfig(view="ego", alternatives=3), seed=5)
    untrained(SGN).save(root / "sgn.pt")
    untrained(HMDN, components=3).save(root / "hmdn.pt")
    return root


# --- the numbers on hand-made cases --------------------------------------------------
def test_expected_error_min_of_k_and_set_distance_equal_a_direct_computation():
    rng = np.random.default_rng(0)
    n, k = 2, 6
    samples = rng.normal(0, 20, (n, k, 21, 3))
    truth = rng.normal(0, 20, (n, 21, 3))
    visible = np.ones((n, 21), bool)
    visible[0, [8, 11]] = visible[1, 20] = False
    alt = truth[:, None].repeat(2, axis=1)  # two alternatives, moved at the occluded joints
    alt[0, :, [8, 11]] += rng.normal(0, 15, (2, 2, 3)).transpose(1, 0, 2)
    alt[1, 0, 20] += 10.0  # frame 1: only the first alternative moves joint 20
    labels = np.concatenate([truth[:, None], alt], axis=1)
    real = np.concatenate([np.ones((n, 1, 21), bool),
                           np.linalg.norm(alt - truth[:, None], axis=-1) > 0], axis=1)  # fmt: skip
    got = joint_errors_of_samples(samples, labels, real, visible, [1, 3, 6])

    dist = np.linalg.norm(samples - truth[:, None], axis=-1)  # (n, k, 21)
    assert np.allclose(got.expected, dist.mean(axis=1))
    summary = got.summary()
    assert summary["visible_mm"] == pytest.approx(dist.mean(axis=1)[visible].mean())
    assert summary["occluded_mm"] == pytest.approx(dist.mean(axis=1)[~visible].mean())
    for i, kk in enumerate([1, 3, 6]):
        assert np.allclose(got.min_of_k[i], dist[:, :kk].min(axis=1))
    # set distance of joint (f, j): mean over its labels of the nearest of the first K samples
    for kk in (1, 3, 6):
        expected = []
        for f, j in [(0, 8), (0, 11), (1, 20)]:
            ys = labels[f, real[f, :, j], j]
            d = np.linalg.norm(ys[:, None] - samples[f, :kk, j][None], axis=-1)
            expected.append((d.min(axis=1).mean(), d.min()))
        assert summary["set_distance_mm"][str(kk)] == pytest.approx(
            np.mean([e[0] for e in expected]))  # fmt: skip
        assert summary["set_min_pair_mm"][str(kk)] == pytest.approx(
            np.mean([e[1] for e in expected]))  # fmt: skip
    assert summary["joints"] == {"visible": 39, "occluded": 3, "set_distance": 3}
    assert summary["alternatives"] is True


def test_set_distance_is_zero_when_the_samples_are_the_labels():
    rng = np.random.default_rng(1)
    truth = rng.normal(0, 20, (1, 21, 3))
    labels = np.concatenate([truth[:, None], truth[:, None] + rng.normal(0, 10, (1, 3, 21, 3))],
                            axis=1)  # fmt: skip
    real = np.ones((1, 4, 21), bool)
    visible = np.ones((1, 21), bool)
    visible[0, 14:] = False
    samples = np.concatenate([labels[:, ::-1], labels], axis=1)  # 8 samples, every label twice
    got = joint_errors_of_samples(samples, labels, real, visible, [4, 8]).summary()
    assert got["set_distance_mm"] == {"4": 0.0, "8": 0.0}
    assert got["set_min_pair_mm"] == {"4": 0.0, "8": 0.0}
    assert got["joints"]["set_distance"] == 7


def test_without_alternatives_the_set_distance_is_the_min_of_k_of_occluded_joints():
    rng = np.random.default_rng(2)
    samples, truth = rng.normal(0, 20, (3, 10, 21, 3)), rng.normal(0, 20, (3, 21, 3))
    visible = rng.random((3, 21)) < 0.7
    got = joint_errors_of_samples(samples, truth[:, None], np.ones((3, 1, 21), bool), visible,
                                  [1, 10]).summary()  # fmt: skip
    assert got["alternatives"] is False
    for k in ("1", "10"):
        assert got["set_distance_mm"][k] == pytest.approx(got["min_of_k_mm"][k]["occluded"])


def test_label_sets_keep_only_alternatives_that_move_the_joint(files):
    frames = list(ShardDataset(files / "ego-alt"))
    labels, real = label_sets(frames)
    for i, f in enumerate(frames):
        assert np.allclose(labels[i, 0], f.joints) and real[i, 0].all()
        if f.alt_joints is not None and len(f.alt_joints):
            # alternatives differ from the truth only at occluded joints
            assert not real[i, 1:, f.visible].any()
    assert real[:, 1:].any(), "the fixture should have alternatives"


def test_sample_counts_are_checked():
    assert check_sample_counts([100, 1, 10, 10]) == [1, 10, 100]
    for bad in ([], [0], [2, -1], [1.5], [True]):
        with pytest.raises(ValueError, match="K"):
            check_sample_counts(bad)


# --- sampling through a regressor ---------------------------------------------------
class _Fixed(Proposal):
    """A proposal whose samples are given: ``(B, 1, m, dim)``."""

    def __init__(self, samples):
        self.samples, self.batch_shape, self.dim = samples, samples.shape[:2], samples.shape[-1]

    def sample(self, m, rng):
        assert m == self.samples.shape[2]
        return self.samples

    @property
    def mean(self):
        return self.samples.mean(axis=2)

    def log_prob(self, x):
        raise NotImplementedError

    def __getitem__(self, index):
        return _Fixed(self.samples[index])


class _FixedRegressor(Regressor):
    """Proposes known crop-uvd samples ``(B, m, 21, 3)`` for every layer."""

    name = "fixed"

    def __init__(self, uvd):
        self.uvd = uvd

    def fit(self, batch, rng=None):
        return self

    def save(self, path):
        raise NotImplementedError

    def propose(self, batch, context):
        ids = list(LAYERS[context.layer])
        b, m = self.uvd.shape[:2]
        return _Fixed(self.uvd[: len(batch), :, ids].reshape(b, 1, m, 3 * len(ids)))


def test_known_samples_go_through_the_crop_to_millimetres():
    frames = list(generate_frames(3, SyntheticConfig(view="ego"), seed=3))
    uvd = np.random.default_rng(4).uniform(-0.5, 0.5, (3, 5, 21, 3))
    errors, kept = evaluate_distributions(_FixedRegressor(uvd), frames, [2, 5], keep=[1])
    batch = CropBatch.from_frames(frames)
    xyz = batch.to_xyz(uvd)
    truth = np.stack([f.joints for f in frames]).astype(np.float64)
    dist = np.linalg.norm(xyz - truth[:, None], axis=-1)
    visible = np.stack([f.visible for f in frames])
    summary = errors.summary()
    assert summary["visible_mm"] == pytest.approx(dist.mean(axis=1)[visible].mean())
    assert summary["occluded_mm"] == pytest.approx(dist.mean(axis=1)[~visible].mean())
    assert summary["min_of_k_mm"]["2"]["occluded"] == pytest.approx(
        dist[:, :2].min(axis=1)[~visible].mean())  # fmt: skip
    assert np.allclose(kept, xyz[[1]])


def test_hierarchical_regressors_are_refused():
    class Hier(_FixedRegressor):
        hierarchical = True

    batch = CropBatch.from_frames(generate_frames(1, SyntheticConfig(view="ego"), seed=3))
    with pytest.raises(ValueError, match="hierarchical"):
        draw_joint_samples(Hier(np.zeros((1, 2, 21, 3))), batch, 2, np.random.default_rng(0))


@pytest.mark.parametrize("cls", [SGN, HMDN])
def test_min_of_k_never_increases_with_k(cls, files):
    frames = list(ShardDataset(files / "ego-alt"))
    model = untrained(cls, **({"components": 3} if cls is HMDN else {}))
    errors, _ = evaluate_distributions(model, frames, [1, 5, 20, 60], seed=0)
    assert np.all(np.diff(errors.min_of_k, axis=0) <= 0)
    assert np.all(np.diff(errors.set_distance[:, errors.in_set], axis=0) <= 0)
    summary = errors.summary()
    for group in ("visible", "occluded"):
        values = [summary["min_of_k_mm"][k][group] for k in ("1", "5", "20", "60")]
        assert values == sorted(values, reverse=True)
    again, _ = evaluate_distributions(model, frames, [1, 5, 20, 60], seed=0)
    assert again.summary() == summary  # same seed, same numbers


# --- the command ---------------------------------------------------------------------
def test_eval_dist_writes_the_contract(files, tmp_path, capsys):
    out = tmp_path / "hmdn"
    code = main(["eval-dist", "--regressor", "hmdn", "--model", str(files / "hmdn.pt"),
                 "--data", str(files / "ego-alt"), "--frames", "4", "--samples", "10,1,30",
                 "--out", str(out), "--seed", "3"])  # fmt: skip
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert CONTRACT <= set(metrics)
    assert metrics["regressor"] == "hmdn" and metrics["frames"] == 4
    assert metrics["alternatives"] is True
    assert set(metrics["min_of_k_mm"]) == set(metrics["set_distance_mm"]) == {"1", "10", "30"}
    assert set(metrics["min_of_k_mm"]["1"]) == {"visible", "occluded"}
    assert metrics["config"]["samples"] == [1, 10, 30] and metrics["config"]["seed"] == 3
    assert 0 < metrics["visible_mm"] < 1000 and 0 < metrics["occluded_mm"] < 1000
    for name in ("success.png", "samples.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    text = capsys.readouterr().out
    assert "expected error" in text and "min of 30" in text and "set distance" in text


def test_eval_dist_on_the_default_ego_set_says_it_has_no_alternatives(files, tmp_path):
    out = tmp_path / "sgn"
    assert main(["eval-dist", "--regressor", "sgn", "--model", str(files / "sgn.pt"),
                 "--frames", "2", "--samples", "1,4", "--out", str(out)]) == 0  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["data"] == "synthetic:ego:test"
    assert metrics["alternatives"] is False
    for k in ("1", "4"):
        assert metrics["set_distance_mm"][k] == metrics["min_of_k_mm"][k]["occluded"]


SGN_FILE = ["--regressor", "sgn", "--model", "{files}/sgn.pt"]


@pytest.mark.parametrize(
    ("argv", "code", "needle"),
    [
        (["--regressor", "cnn"], 2, "invalid choice"),
        (["--regressor", "hmdn", "--model", "{files}/sgn.pt"], 1, "not 'hmdn'"),
        (["--regressor", "sgn", "--model", "{files}/ego-alt/dataset.json"], 1, "not a readable"),
        (["--regressor", "sgn", "--model", "{files}/missing.pt"], 1, "no sgn model"),
        ([*SGN_FILE, "--samples", "0,10"], 2, "positive"),
        ([*SGN_FILE, "--samples", "a"], 2, "positive"),
        ([*SGN_FILE, "--frames", "0"], 2, "positive"),
        ([*SGN_FILE, "--data", "{files}/ego-alt", "--frames", "9"], 2, "more than the 5"),
    ],
)
def test_bad_eval_dist_arguments(argv, code, needle, files, tmp_path, capsys):
    argv = [a.format(files=files) for a in argv]
    assert main(["eval-dist", *argv, "--out", str(tmp_path / "x")]) == code
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and needle in err
    assert not (tmp_path / "x" / "metrics.json").exists()
