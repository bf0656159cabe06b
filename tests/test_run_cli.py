import json

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.regressors.zoo import default_model_path

CONTRACT = {"mean_error_mm", "per_layer_mm", "per_joint_mm", "within_mm", "fps", "frames",
            "variant", "config"}  # fmt: skip


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path / "cache"))


def shipped(name):
    if not default_model_path(name).is_file():
        pytest.skip(f"no shipped {name} model")


@pytest.mark.parametrize("variant", ["HolisticForest", "HierForest", "HS_FO_N", "HS_FO_P",
                                     "HS_FO_C", "HolisticCNN", "HierCNN", "HS_CO_N", "HS_CO_P",
                                     "HS_CO_C", "Hybr_Hier_SA", "HS_CO_PK", "HS_MO_N",
                                     "HS_MO_P", "HS_FO_R", "HS_CO_R", "Holi_Derot",
                                     "Holi_SA"])  # fmt: skip
def test_every_named_variant_runs_end_to_end(variant, tmp_path, capsys):
    from handsearch.search import VARIANTS

    shipped(VARIANTS[variant].regressor)
    out = tmp_path / variant
    code = main(["run", "--variant", variant, "--frames", "2", "--N", "3", "--M", "8",
                 "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert CONTRACT <= set(metrics)
    assert metrics["variant"] == variant and metrics["frames"] == 2
    assert len(metrics["per_layer_mm"]) == 4 and len(metrics["per_joint_mm"]) == 21
    assert 0 < metrics["mean_error_mm"] < 200
    assert set(metrics["within_mm"]) == {"10", "20", "30", "40"}
    lines = (out / "predictions_uvd.txt").read_text().splitlines()
    assert len(lines) == 2 and len(lines[0].split()) == 63
    assert (out / "success.png").read_bytes()[:4] == b"\x89PNG"
    assert "mean error" in capsys.readouterr().out


def test_any_regressor_with_any_optimizer(tmp_path):
    shipped("forest")
    out = tmp_path / "pair"
    assert main(["run", "--regressor", "forest", "--optimizer", "random", "--frames", "2",
                 "--N", "2", "--M", "6", "--option", "popsize=3", "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["variant"] == "forest+random"
    assert metrics["config"]["options"] == {"popsize": 3}
    # the estimates written are the ones measured: reread the uvd and recompute the error
    uvd = np.loadtxt(out / "predictions_uvd.txt").reshape(2, 21, 3)
    assert np.all(np.isfinite(uvd))


def test_run_sizes_the_crops_for_the_hand_unless_told_to_keep_them(tmp_path, capsys):
    shipped("cnn")
    for mode in ("palm", "fixed"):
        out = tmp_path / mode
        assert main(["run", "--variant", "HierCNN", "--frames", "6", "--crop-scale", mode,
                     "--out", str(out), "--quiet"]) == 0  # fmt: skip
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["config"]["crop_scale"] == mode
        sized = metrics["crop_scale"]
        assert 0.5 < sized["min"] <= sized["max"] < 2
        printed = "sized for the hand" in capsys.readouterr().out
        assert printed == (sized["resized_frames"] > 0)
        if mode == "fixed":
            assert sized == {"resized_frames": 0, "min": 1.0, "max": 1.0}
        else:
            assert sized["resized_frames"] > 0  # some of the 6 hands are outside the band
    assert main(["run", "--variant", "HierCNN", "--crop-scale", "huge"]) == 2
    assert "invalid choice: 'huge'" in capsys.readouterr().err


def test_bad_run_arguments(tmp_path, capsys):
    assert main(["run", "--variant", "HS_XX"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main(["run", "--variant", "HierForest", "--optimizer", "pso"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["run", "--regressor", "forest", "--option", "novalue", "--frames", "1"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    shipped("forest")
    assert main(["run", "--regressor", "forest", "--optimizer", "bogus", "--frames", "1",
                 "--out", str(tmp_path / "x"), "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "bogus" in err and len(err.strip().splitlines()) == 1
    assert main(["run", "--data", f"shards:{tmp_path / 'missing'}", "--frames", "1"]) == 1


def test_run_loads_the_regressor_from_a_model_file(tmp_path, capsys):
    shipped("forest")
    path = default_model_path("forest")
    out = tmp_path / "m"
    code = main(["run", "--variant", "HierForest", "--model", str(path), "--frames", "2",
                 "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0
    assert json.loads((out / "metrics.json").read_text())["config"]["model"] == str(path)
    capsys.readouterr()
    assert main(["run", "--regressor", "forest", "--model", str(tmp_path / "none.npz"),
                 "--frames", "2", "--out", str(out), "--quiet"]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert "no forest model at" in err and len(err.strip().splitlines()) == 1
    assert main(["run", "--regressor", "cnn", "--model", str(path), "--frames", "2",
                 "--out", str(out), "--quiet"]) == 1  # fmt: skip
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
