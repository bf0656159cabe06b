"""``handsearch eval`` reproduces the published mean errors; prediction files read and write."""

import json

import numpy as np
import pytest

from handsearch.camera import Camera
from handsearch.cli import main
from handsearch.data.datasets import DatasetError
from handsearch.data.predictions import (
    FORMATS,
    predictions_to_uvd,
    read_uvd,
    write_predictions,
    write_uvd,
)
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.metrics import evaluate_files, joint_errors

from _realdata import ICVL, NYU


def test_published_icvl_numbers():
    result, _ = evaluate_files(
        "icvl",
        ICVL / "icvl_test_groundtruth_label.txt",
        [ICVL / "CVPR14_LRF_Results.txt", ICVL / "ICIP17_ICVL_REN_4x6x6.txt"],
    )
    assert result["frames"] == 1596 and result["joints"] == 16
    assert [round(p["mean_mm"], 3) for p in result["predictions"]] == [12.578, 7.628]


def test_published_nyu_numbers_and_the_flip_does_not_matter():
    gt = NYU / "nyu_test_groundtruth_label.txt"
    preds = [NYU / "CVWW15_NYU_Prior.txt", NYU / "ICIP17_NYU_REN_4x6x6.txt"]
    result, _ = evaluate_files("nyu", gt, preds)
    assert result["intrinsics"]["fy"] < 0  # NYU's own convention
    assert [round(p["mean_mm"], 3) for p in result["predictions"]] == [20.750, 13.393]
    # the same errors in our convention (fy > 0): a consistent flip changes no distance
    cam = Camera.preset("nyu")
    truth = cam.uvd_to_xyz(read_uvd(gt, 14))
    ours = joint_errors(cam.uvd_to_xyz(read_uvd(preds[1], 14)), truth).mean()
    assert ours == pytest.approx(result["predictions"][1]["mean_mm"], abs=1e-9)


def test_cli_eval_writes_metrics_and_figure(tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["eval", "--dataset", "icvl", "--gt", str(ICVL / "icvl_test_groundtruth_label.txt")]
    argv += [str(ICVL / "CVPR14_LRF_Results.txt"), str(ICVL / "ICIP17_ICVL_REN_4x6x6.txt")]
    assert main([*argv, "--names", "LRF", "REN", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "12.578" in table and "7.628" in table and "LRF" in table
    metrics = json.loads((out / "metrics.json").read_text())
    assert [p["name"] for p in metrics["predictions"]] == ["LRF", "REN"]
    assert metrics["predictions"][1]["per_layer_mm"]["L2 DIP"] is None  # ICVL has no DIPs
    assert (out / "success.png").read_bytes()[:4] == b"\x89PNG"
    assert main([*argv, "--names", "only-one"]) == 2
    assert "2 prediction files but 1 --names" in capsys.readouterr().err


def test_cli_eval_bad_predictions_fail_with_one_line(tmp_path, capsys):
    gt = ICVL / "icvl_test_groundtruth_label.txt"
    short = tmp_path / "short.txt"
    short.write_text("\n".join(gt.read_text().splitlines()[:10]) + "\n")
    assert main(["eval", "--dataset", "icvl", "--gt", str(gt), str(short)]) == 1
    err = capsys.readouterr().err
    assert "short.txt: 10 frames, but the ground truth" in err and "1596" in err
    wrong = tmp_path / "wrong.txt"
    wrong.write_text(" ".join(["1.0"] * 42) + "\n")
    assert main(["eval", "--dataset", "icvl", "--gt", str(gt), str(wrong)]) == 1
    err = capsys.readouterr().err
    assert "wrong.txt line 1: 42 values, expected 48 (16 joints × u v d)" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("dataset", ["icvl", "nyu", "msra", "bighand"])
def test_written_predictions_evaluate_on_the_dataset_joints(tmp_path, dataset):
    fmt = FORMATS[dataset]
    cam = fmt.camera
    frames = list(generate_frames(3, SyntheticConfig(camera=cam), seed=9))
    joints = np.stack([f.joints for f in frames]).astype(np.float64)
    write_predictions(tmp_path / "pred.txt", joints, dataset)
    uvd = read_uvd(tmp_path / "pred.txt", fmt.joints)
    assert uvd.shape == (3, fmt.joints, 3)
    np.testing.assert_allclose(uvd, predictions_to_uvd(joints, dataset), atol=6e-4)
    mapped = fmt.joint_map.dataset_ids
    back = cam.uvd_to_xyz(uvd)[:, mapped]
    np.testing.assert_allclose(back, joints[:, fmt.joint_map.our_ids], atol=0.01)
    # a perfect prediction evaluates to zero error
    write_uvd(tmp_path / "gt.txt", uvd)
    result, _ = evaluate_files(dataset, tmp_path / "gt.txt", [tmp_path / "pred.txt"])
    assert result["predictions"][0]["mean_mm"] == pytest.approx(0.0, abs=1e-9)


def test_read_uvd_errors(tmp_path):
    with pytest.raises(DatasetError, match="label file not found"):
        read_uvd(tmp_path / "none.txt", 14)
    with pytest.raises(ValueError, match="NaN or inf"):
        write_uvd(tmp_path / "x.txt", np.full((1, 2, 3), np.nan))
    with pytest.raises(ValueError, match="unknown data set"):
        predictions_to_uvd(np.zeros((1, 21, 3)), "hands2019")
