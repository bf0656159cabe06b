"""benchmarks/fig4_12_rotation.py: the residual rotation after each stage, and its files."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "fig4_12_rotation.py"


def _load():
    spec = importlib.util.spec_from_file_location("fig4_12_rotation", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_residuals_wrap_across_the_half_turn():
    fig = _load()
    truth = np.radians([179.0, -179.0, 10.0])
    estimate = np.radians([-179.0, 179.0, -20.0])
    np.testing.assert_allclose(fig._residual_deg(truth, estimate), [-2.0, 2.0, 30.0], atol=1e-9)


def test_the_shipped_hierarchy_removes_most_of_the_rotation(tmp_path):
    fig = _load()
    assert fig.main(["--frames", "12", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "fig4_12_rotation.json").read_text())
    assert report["frames"] == 12
    stages = report["stages"]
    assert {"HierCNN initial", "HierCNN refined"} <= set(stages)
    # the palm stages leave a small fraction of the labels' own rotation
    for name in ("HierCNN initial", "HierCNN refined"):
        assert stages[name]["mean_abs_deg"] < 0.5 * report["ground_truth_abs_deg_mean"]
    assert (tmp_path / "fig4_12_rotation.png").stat().st_size > 1000
    assert "Fig. 4.12" in (tmp_path / "fig4_12_rotation.md").read_text()


def test_the_egocentric_view_reads_egocentric_frames_and_models(tmp_path):
    from handsearch.regressors.zoo import default_model_path

    twins = ("cnn-ego", "cnn-holi-sa-ego", "cnn-holi-derot-ego")
    if not all(default_model_path(name).is_file() for name in twins):
        pytest.skip("the egocentric Chapter 4 models are not shipped")
    fig = _load()
    assert fig.main(["--view", "ego", "--frames", "8", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "fig4_12_rotation.json").read_text())
    assert report["view"] == "ego" and report["data"] == "synthetic:ego:test"
    assert report["notes"] == []  # every twin was found and read
    assert {"HierCNN refined", "Holi_SA refined", "Holi_Derot classifier"} <= set(report["stages"])
