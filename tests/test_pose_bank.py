"""Fitting the hand model to labels, the pose bank file, real articulations in synthesis."""

import json
import zipfile

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.data.bank_fitting import optimizer_refiner
from handsearch.data.datasets import BIGHAND_JOINTS, ICVL_JOINTS, NYU_EVAL_JOINTS
from handsearch.data.pose_bank import (
    BUNDLED_BANK,
    BankError,
    PoseBank,
    load_bank,
    nearest_pose_distance,
)
from handsearch.data.shards import ShardError
from handsearch.data.synthetic import SyntheticConfig, generate_frames, synthesize
from handsearch.hand import HandShape, forward_kinematics, joint_limits, sample_articulations
from handsearch.hand.fitting import calibrate_skeleton, fit_labels

from _realdata import ICVL_GT


def poses(n, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    params = np.zeros((n, 26))
    params[:, :3] = rng.normal(0, 0.5, (n, 3))
    params[:, 3:6] = [10.0, -20.0, 400.0]
    params[:, 6:] = sample_articulations(n, rng)
    return params, forward_kinematics(params, HandShape.default().scaled(scale))


def test_fit_recovers_a_fully_labelled_pose():
    _, joints = poses(4, seed=1, scale=1.1)
    fit = fit_labels(joints, BIGHAND_JOINTS, skeleton=HandShape.default())
    assert fit.residual.max() < 0.5
    np.testing.assert_allclose(fit.scale, 1.1, atol=0.01)
    np.testing.assert_allclose(fit.joints, joints, atol=1.5)
    lower, upper = joint_limits()
    assert np.all(fit.params[:, 6:] >= lower[6:] - 1e-9)
    assert np.all(fit.params[:, 6:] <= upper[6:] + 1e-9)


def test_fit_of_a_partial_mirrored_map_completes_the_missing_joints():
    _, joints = poses(4, seed=2)
    left = joints * [-1.0, 1.0, 1.0]  # ICVL labels left hands
    labels = ICVL_JOINTS.from_ours(left)
    fit = fit_labels(labels, ICVL_JOINTS, skeleton=HandShape.default())
    assert fit.residual.max() < 1.0
    missing = ~ICVL_JOINTS.labelled  # the wrist and the DIPs
    err = np.linalg.norm(fit.joints[:, missing] - left[:, missing], axis=-1)
    assert err.mean() < 4.0
    assert np.isnan(fit.per_joint[:, 0]).all()  # the palm centre has no counterpart
    # the same labels, not mirrored, fit a right hand badly
    unmirrored = type(ICVL_JOINTS)(
        "icvl-right", ICVL_JOINTS.names, ICVL_JOINTS.ours, ICVL_JOINTS.proxies, False
    )
    assert fit_labels(labels, unmirrored, skeleton=HandShape.default()).residual.mean() > 3.0


def test_calibrated_skeleton_matches_the_labels():
    _, joints = poses(30, seed=3, scale=1.2)
    shape = calibrate_skeleton(joints, BIGHAND_JOINTS)
    np.testing.assert_allclose(
        shape.bone_lengths, 1.2 * HandShape.default().bone_lengths, rtol=1e-6
    )
    assert shape.scale == pytest.approx(1.2)
    partial = calibrate_skeleton(NYU_EVAL_JOINTS.from_ours(joints), NYU_EVAL_JOINTS)
    # PIP -> TIP spans the DIP: its 95th percentile is close to the straight finger
    ratio = partial.bone_lengths[1:, 1:].sum(axis=1) / HandShape.default().bone_lengths[1:, 1:].sum(
        1
    )
    assert np.all((ratio > 1.05) & (ratio <= 1.2 + 1e-9))


def test_fit_of_real_icvl_labels_is_close(tmp_path):
    from handsearch.data.sources import open_labels

    labels = open_labels(f"icvl:{ICVL_GT}")
    skeleton = calibrate_skeleton(labels.xyz, labels.joint_map)
    assert skeleton.bone_lengths[1, 0] < 35  # ICVL's short fingers: index MCP -> PIP
    fit = fit_labels(labels.xyz[::200], labels.joint_map, skeleton=skeleton)
    assert fit.residual.mean() < 6.0  # the whole set: 4.6 mm (see the README)


def make_bank(n=5, seed=0):
    angles = sample_articulations(n, seed)
    return PoseBank(
        angles,
        np.ones(n),
        np.zeros((n, 3)),
        np.full(n, 2.5),
        np.array(["icvl"] * (n - 2) + ["nyu"] * 2),
        np.arange(n),
        {"made_by": "test"},
    )


def test_bank_round_trip_and_validation(tmp_path):
    bank = make_bank()
    path = tmp_path / "bank.npz"
    bank.save(path)
    loaded = PoseBank.load(path)
    assert loaded == bank and len(loaded) == 5 and loaded.meta == {"made_by": "test"}
    np.testing.assert_array_equal(loaded.sources, bank.sources)
    assert loaded.summary()["nyu"]["rows"] == 2
    assert loaded.describe()["digest"] == bank.digest()
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    assert arrays["angles"].dtype == np.float32 and arrays["sources"].dtype.kind == "U"

    def broken(**changes):
        bad = dict(arrays, **changes)
        for key in [k for k, v in changes.items() if v is None]:
            bad.pop(key)
        np.savez(path, **bad)
        return path

    with pytest.raises(BankError, match=r"missing key\(s\) scales"):
        PoseBank.load(broken(scales=None))
    with pytest.raises(BankError, match=r"key 'angles' has shape \(5, 19\), expected \(5, 20\)"):
        PoseBank.load(broken(angles=np.zeros((5, 19), np.float32)))
    with pytest.raises(BankError, match="outside the joint limits"):
        PoseBank.load(broken(angles=np.full((5, 20), 9.0, np.float32)))
    with pytest.raises(BankError, match="not a readable"):
        PoseBank.load(broken(angles=np.array([object()] * 5, dtype=object)))
    path.write_bytes(b"junk")
    with pytest.raises(BankError, match="not a readable"):
        PoseBank.load(path)
    with pytest.raises(BankError, match="not found"):
        PoseBank.load(tmp_path / "none.npz")


def test_bank_sampling_select_and_concatenate():
    bank = make_bank(6)
    a, b = bank.sample(10, 3), bank.sample(10, 3)
    np.testing.assert_array_equal(a, b)
    assert all(any(np.allclose(row, r) for r in bank.angles) for row in a)
    nyu = bank.select(bank.sources == "nyu")
    assert len(nyu) == 2
    both = PoseBank.concatenate([bank.select([0, 1]), nyu])
    assert len(both) == 4 and list(both.sources) == ["icvl", "icvl", "nyu", "nyu"]


def test_nearest_pose_distance():
    angles = sample_articulations(20, 5)
    np.testing.assert_allclose(nearest_pose_distance(angles, angles), 0.0, atol=1e-9)
    d = nearest_pose_distance(angles[:10], angles[10:], chunk=3)
    assert d.shape == (10,) and np.all(d > 0)
    np.testing.assert_allclose(d, nearest_pose_distance(angles[:10], angles[10:]))


def test_bundled_bank():
    assert BUNDLED_BANK.stat().st_size < 400_000
    assert zipfile.is_zipfile(BUNDLED_BANK)
    bank = load_bank("bundled")
    summary = bank.summary()
    assert summary["icvl"]["rows"] == 1596 and summary["nyu"]["rows"] == 2063
    assert summary["icvl"]["mean_residual_mm"] < 5.0
    assert summary["nyu"]["mean_residual_mm"] < 3.5
    assert set(bank.meta["report"]) == {"icvl", "nyu"}


def test_synthetic_frames_use_the_bank(tmp_path):
    bank = make_bank(4)
    config = SyntheticConfig(poses=bank)
    for frame in generate_frames(3, config, seed=1):
        assert np.any(np.all(np.isclose(bank.angles, frame.params[6:], atol=1e-6), axis=1))
    bank.save(tmp_path / "bank.npz")
    from_path = SyntheticConfig(poses=str(tmp_path / "bank.npz"))
    assert from_path.poses == bank
    a = next(generate_frames(1, from_path, seed=1))
    b = next(generate_frames(1, config, seed=1))
    np.testing.assert_array_equal(a.depth, b.depth)
    out = tmp_path / "set"
    synthesize(out, 2, config, seed=0)
    assert json.loads((out / "synth.json").read_text())["poses"]["digest"] == bank.digest()
    with pytest.raises(ShardError, match="other settings"):
        synthesize(out, 2, SyntheticConfig(poses=make_bank(4, seed=9)), seed=0)
    with pytest.raises(ValueError, match="non-empty pose bank"):
        SyntheticConfig(poses=bank.select([]))
    half = SyntheticConfig(poses=bank, poses_fraction=0.5)
    from_bank = [
        np.any(np.all(np.isclose(bank.angles, f.params[6:], atol=1e-6), axis=1))
        for f in generate_frames(12, half, seed=2)
    ]
    assert 0 < sum(from_bank) < 12
    with pytest.raises(ValueError, match=r"poses_fraction must be in \[0, 1\]"):
        SyntheticConfig(poses=bank, poses_fraction=1.5)


def test_cli_fit_poses_and_synth_with_poses(tmp_path, capsys):
    bank_path = tmp_path / "bank.npz"
    argv = ["data", "fit-poses", "--labels", f"icvl:{ICVL_GT}", "--max-frames", "8"]
    assert main([*argv, "--out", str(bank_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "icvl" in out and "8/1596" in out and f"wrote 8 articulations to {bank_path}" in out
    bank = PoseBank.load(bank_path)
    assert list(bank.frames) == list(range(0, 1596, 200))
    assert main(["data", "synth", "--frames", "2", "--poses", str(bank_path), "--quiet",
                 "--out", str(tmp_path / "s")]) == 0  # fmt: skip
    assert "real articulations from" in capsys.readouterr().out
    assert main(["data", "synth", "--frames", "1", "--poses", str(tmp_path / "no.npz"),
                 "--out", str(tmp_path / "t")]) == 1  # fmt: skip
    assert "pose bank not found" in capsys.readouterr().err


def test_optimizer_refinement_never_makes_the_fit_worse():
    pytest.importorskip("handsearch.optimizers")
    _, joints = poses(2, seed=4)
    labels = NYU_EVAL_JOINTS.from_ours(joints)
    plain = fit_labels(labels, NYU_EVAL_JOINTS, skeleton=HandShape.default())
    refined = fit_labels(
        labels,
        NYU_EVAL_JOINTS,
        skeleton=HandShape.default(),
        refine=optimizer_refiner("random", budget=40),
    )
    assert np.all(refined.residual <= plain.residual + 1e-9)
