import csv
import json

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.regressors.zoo import default_model_path
from handsearch.search.grid import Cell, grid_cells, run_grid

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

DATA = "synthetic:third:test"


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def small(sweep=True):
    return grid_cells(["HierForest", "HS_FO_N", "HS_FO_P"], chains=3, samples=6, sweep=sweep,
                      sweep_m=(1, 4), sweep_n=(1, 3))  # fmt: skip


def test_cells_are_the_variants_then_the_sweep():
    cells = small()
    assert [c.key for c in cells[:3]] == ["HierForest", "HS_FO_N", "HS_FO_P"]
    assert "HS_CO_N@N3,M4" in [c.key for c in cells]
    assert len(cells) == 3 + 2 * 2 * 2
    with pytest.raises(ValueError, match="unknown variant 'HS_XX'"):
        grid_cells(["HS_XX"])


def test_grid_writes_table_report_and_figures_and_resumes(tmp_path):
    cells = [c for c in small() if not c.variant.startswith("HS_CO")]
    seen = []
    results = run_grid(cells, DATA, 5, tmp_path, on_cell=lambda r, k: seen.append(k))
    assert seen == [False] * len(cells)
    for r in results:
        assert r.errors.shape == (5, 21) and np.all(np.isfinite(r.errors))
        assert r.metrics["frames"] == 5 and r.metrics["key"] == r.cell.key
    # each frame's crop scale comes back from the workers (some of the 5 are resized)
    assert any(r.metrics["crop_scale"]["resized_frames"] for r in results)
    from handsearch.report.grid import write_grid_report

    files = write_grid_report(results, tmp_path, DATA)
    names = {f.name for f in files}
    assert {"grid.csv", "report.md", "fig5_1_success.png", "fig5_2_layers.png",
            "fig5_9_time.png", "fig5_10_mn.png"} <= names  # fmt: skip
    rows = list(csv.DictReader((tmp_path / "grid.csv").open()))
    assert [r["method"] for r in rows] == [c.key for c in cells]
    hier = rows[0]
    assert hier["sampling"] == "no" and hier["optimizer"] == "-"
    expected = float(results[0].errors.mean())
    assert float(hier["mean_mm"]) == pytest.approx(expected, abs=0.01)
    report = (tmp_path / "report.md").read_text()
    assert "| HS_FO_P |" in report and "HS_FO_N " in report  # the table and a checked claim
    assert "mm, paired s.e. over frames)" in report  # each claim with its noise
    # the selection gap of every cell with chains: the oracles bound the golden pick
    assert "selection_mm" not in results[0].metrics  # HierForest: one chain
    for r in results[1:3]:
        gap = r.metrics["selection_mm"]
        assert gap["best_joints"] <= gap["best_fingers"] <= gap["pick"] + 1e-9
        assert gap["best_chain"] <= gap["pick"] + 1e-9 and gap["answer"] == pytest.approx(
            gap["pick"])  # fmt: skip
    assert "## Proposals or selection?" in report and "| HS_FO_P | " in report

    # a second run keeps every finished cell; a corrupt cell runs again
    (tmp_path / "cells" / "HS_FO_N.json").write_text("{ truncated")
    seen.clear()
    with pytest.warns(RuntimeWarning, match=r"HS_FO_N\.json: corrupt grid cell"):
        again = run_grid(cells, DATA, 5, tmp_path, on_cell=lambda r, k: seen.append(k))
    assert seen == [True, False] + [True] * (len(cells) - 2)
    np.testing.assert_array_equal(again[1].errors, results[1].errors)  # seeded per batch
    # another frame count is another experiment: nothing is kept
    seen.clear()
    run_grid(cells[:1], DATA, 4, tmp_path, on_cell=lambda r, k: seen.append(k))
    assert seen == [False]


def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    cell = [Cell("HS_FO_P", chains=3, samples=6)]
    one = run_grid(cell, DATA, 8, tmp_path / "one")[0]
    two = run_grid(cell, DATA, 8, tmp_path / "two", jobs=2)[0]
    np.testing.assert_allclose(two.errors, one.errors, atol=1e-9)
    assert two.metrics["jobs"] == 2


def test_cli_grid_runs_and_rejects_bad_input(tmp_path, capsys):
    out = tmp_path / "grid"
    code = main(["grid", "--variants", "HierForest,HS_FO_N", "--frames", "4", "--N", "2",
                 "--M", "4", "--no-sweep", "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0
    assert "| HierForest |" in capsys.readouterr().out
    metrics = json.loads((out / "cells" / "HS_FO_N.json").read_text())
    assert metrics["config"]["N"] == 2 and metrics["config"]["M"] == 4

    assert main(["grid", "--variants", "HS_NOPE", "--out", str(out)]) == 2
    assert "unknown variant 'HS_NOPE'" in capsys.readouterr().err
    assert main(["grid", "--sweep-M", "0,3", "--out", str(out)]) == 2
    data = tmp_path / "tiny"
    assert main(["data", "synth", "--frames", "3", "--out", str(data), "--quiet"]) == 0
    capsys.readouterr()
    code = main(["grid", "--data", str(data), "--frames", "5", "--no-sweep", "--out", str(out)])
    assert code == 2
    assert "more than the 3 frames" in capsys.readouterr().err


def test_a_cells_configuration_names_the_optimizer_class_behind_its_name():
    """A cached cell is not reused once a name means another algorithm (cma was the
    package's, now the batched one): the class is part of the configuration."""
    from handsearch.search.grid import Cell, _config

    config = _config(Cell("HS_CO_C", 100, 150), "synthetic:third:test", 4, 0)
    assert config["optimizer_class"] == "handsearch.optimizers.cma_es.CMAES"
    assert "optimizer_class" not in _config(Cell("HierCNN", 1, 1), "synthetic:third:test", 4, 0)


def test_a_cells_configuration_holds_the_selection_energy(monkeypatch):
    """Cells selected with another golden energy (wave 1's) are run again, not reused."""
    import handsearch.search.grid as grid

    cell = grid.Cell("HS_CO_P", 100, 150)
    now = grid._config(cell, "synthetic:third:test", 4, 0)
    assert now["golden"] == {"tau_mm": 25.0, "background_mm": 15.0, "thickness": "fit"}
    assert "golden" not in grid._config(grid.Cell("HierCNN", 1, 1), "synthetic:third:test", 4, 0)
    monkeypatch.setattr(grid, "SELECTION_GOLDEN", {"tau_mm": 50.0, "background_mm": 50.0,
                                                   "thickness": "default"})  # fmt: skip
    assert grid._config(cell, "synthetic:third:test", 4, 0) != now


def test_a_cells_configuration_holds_how_its_crops_were_sized(monkeypatch):
    """Cells run before the crops were sized for the hand (or with another band) run again."""
    import handsearch.search.grid as grid

    cell = grid.Cell("HierCNN", 1, 1)
    now = grid._config(cell, "synthetic:third:test", 4, 0)
    assert now["crop_scale"] == {"mode": "palm", "band": [0.95, 1.05], "limits": [0.7, 1.5]}
    monkeypatch.setattr(grid, "SCALE_BAND", (0.9, 1.1))
    assert grid._config(cell, "synthetic:third:test", 4, 0) != now


@pytest.fixture(scope="module")
def tiny_forest(tmp_path_factory):
    """A two-tree holistic forest on 20 frames: a model file other than the shipped one."""
    from handsearch.data.synthetic import SyntheticConfig, generate_frames
    from handsearch.regressors import CropBatch, HolisticForest

    crops = CropBatch.from_frames(generate_frames(20, SyntheticConfig(view="third"), seed=5))
    path = tmp_path_factory.mktemp("model") / "tiny-holistic.npz"
    HolisticForest(trees=2, depth=4, features=20).fit(crops).save(path)
    return path


def test_a_model_file_replaces_the_shipped_one_in_its_variants_cells(tmp_path, tiny_forest):
    from handsearch.data.sources import load_frames
    from handsearch.search.variants import build

    cells = [Cell("HolisticForest", 1, 1), Cell("HierForest", 1, 1)]
    shipped = run_grid(cells, DATA, 4, tmp_path / "shipped")
    other = run_grid(cells, DATA, 4, tmp_path / "other",
                     models={"forest-holistic": tiny_forest})  # fmt: skip
    # the replaced regressor's variant: the tiny model's numbers, and a configuration that
    # names the file and its digest; the other variant is untouched, configuration and all
    pipeline, _ = build("HolisticForest", model_path=str(tiny_forest))
    frames = load_frames(DATA, 4)
    poses = np.stack([e.pose for e in pipeline.estimate(frames, np.random.default_rng(0))])
    truth = np.stack([f.joints for f in frames])
    np.testing.assert_allclose(other[0].errors, np.linalg.norm(poses - truth, axis=-1),
                               atol=1e-6)  # fmt: skip
    assert not np.allclose(other[0].errors, shipped[0].errors)
    config, base = other[0].metrics["config"], shipped[0].metrics["config"]
    assert config["model"] == str(tiny_forest) and "model" not in base
    assert config["inputs"]["model"] != base["inputs"]["model"]
    np.testing.assert_array_equal(other[1].errors, shipped[1].errors)
    assert other[1].metrics["config"] == shipped[1].metrics["config"]
    from handsearch.report.grid import write_grid_report

    write_grid_report(other, tmp_path / "other", DATA)  # the report names the file it used
    assert f"`forest-holistic` ← `{tiny_forest}`" in (tmp_path / "other" / "report.md").read_text()
    # a grid with the shipped model into the other's OUT runs the replaced cell again
    seen = []
    run_grid(cells, DATA, 4, tmp_path / "other", on_cell=lambda r, k: seen.append(k))
    assert seen == [False, True]


def test_cli_grid_model_files_are_checked_before_any_cell(tmp_path, tiny_forest, capsys):
    out = tmp_path / "grid"
    base = ["grid", "--variants", "HolisticForest", "--frames", "4", "--no-sweep",
            "--out", str(out), "--quiet"]  # fmt: skip
    assert main([*base, "--model", f"forest-holistic={tiny_forest}"]) == 0
    metrics = json.loads((out / "cells" / "HolisticForest.json").read_text())
    assert metrics["config"]["model"] == str(tiny_forest)
    capsys.readouterr()
    bad = {
        "nope=x.npz": "unknown regressor 'nope'",
        "forest-holistic": "expected REGRESSOR=FILE",
        f"forest-holistic={tmp_path / 'missing.npz'}": "no forest-holistic model at",
        f"forest={tiny_forest}": "holds a forest-holistic model; regressor 'forest' loads",
        "cnn=cnn-ego": "no variant of the grid uses regressor 'cnn'",
    }
    for value, message in bad.items():
        assert main([*base, "--model", value]) == 2, value
        assert message in capsys.readouterr().err, value
    twice = [*base, "--model", f"forest-holistic={tiny_forest}", "--model",
             "forest-holistic=forest-holistic"]  # fmt: skip
    assert main(twice) == 2
    assert "--model forest-holistic=... is given twice" in capsys.readouterr().err
    assert len(list((out / "cells").glob("*.json"))) == 1  # nothing ran, nothing was lost


def test_a_claim_carries_the_paired_standard_error_of_its_difference(tmp_path):
    from handsearch.report.grid import check_claims
    from handsearch.search.grid import GridResult

    base = np.linspace(10.0, 20.0, 8)[:, None].repeat(21, axis=1)
    shift = np.array([1.0, -1.0, 2.0, 0.0, 1.0, 1.0, 3.0, -1.0])  # per-frame differences
    cells = [GridResult(Cell(v, 1, 1), {"mean_error_mm": float(e.mean()), "frames": 8,
                                        "ms_per_frame": 1.0, "config": {}}, e, np.ones(8))
             for v, e in (("HierCNN", base), ("HolisticCNN", base + shift[:, None]))]  # fmt: skip
    ((_, a, b, ea, eb, holds, se),) = check_claims(cells)
    assert (a, b, holds) == ("HierCNN", "HolisticCNN", True)
    assert ea - eb == pytest.approx(-shift.mean())
    assert se == pytest.approx(shift.std(ddof=1) / np.sqrt(8))
