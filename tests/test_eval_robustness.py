"""benchmarks/eval_robustness.py: its files, its levels (one factor at a time) and its errors."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from handsearch.data.synthetic import SyntheticConfig
from handsearch.hand.shape import ShapeModel
from handsearch.names import SENSOR_PRESETS

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "eval_robustness.py"


def _load():
    spec = importlib.util.spec_from_file_location("eval_robustness", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while it loads
    spec.loader.exec_module(module)
    return module


rob = _load()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The script on 2 frames, HierCNN, the background and plain factors (3 levels)."""
    out = tmp_path_factory.mktemp("robustness")
    argv = ["--frames", "2", "--variants", "HierCNN", "--factors", "background,plain",
            "--out", str(out), "--json"]  # fmt: skip
    report = rob.main(argv)
    return out, report


def test_writes_every_file(small_run, capsys):
    out, _ = small_run
    for name in rob.FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob("*.tmp*")), "a temporary file was left behind"


def test_csv_rows_columns_and_finite_errors(small_run):
    out, _ = small_run
    with open(out / "robustness.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert tuple(reader.fieldnames) == rob.COLUMNS
    assert [(r["factor"], r["level"], r["variant"]) for r in rows] == [
        ("background", "none", "HierCNN"),
        ("background", "always", "HierCNN"),
        ("plain", "plain", "HierCNN"),
    ]
    for r in rows:
        assert int(r["frames"]) + int(r["skipped"]) == 2
        error = float(r["mean_error_mm"])
        assert math.isfinite(error) and error > 0
        assert all(math.isfinite(float(r[f"L{i}_mm"])) for i in range(4))


def test_json_and_markdown_agree_with_the_csv(small_run):
    out, report = small_run
    stored = json.loads((out / "robustness.json").read_text())
    assert stored["rows"] == report["rows"]
    assert stored["frames"] == 2 and stored["seed"] == 7 and stored["center"] == "refined"
    assert set(stored["recipes"]) == {"background/none", "background/always", "plain/plain"}
    assert "background" in stored["recipes"]["background/always"]
    assert "arm" not in stored["recipes"]["plain/plain"]  # the segmented hand
    table = (out / "robustness.md").read_text().splitlines()
    header = next(line for line in table if line.startswith("| factor"))
    assert header.rstrip(" |").endswith("HierCNN")
    body = [line for line in table if line.startswith("| ") and line != header]
    assert len(body) == 3
    for line, row in zip(body, report["rows"]):
        assert f"| {row['factor']} | {row['level']} |" in line
        assert f"{row['mean_error_mm']:.1f}" in line


def test_seeded_and_deterministic(small_run):
    _, report = small_run
    again = rob.evaluate(["plain"], ["HierCNN"], 2, progress=False)

    def untimed(rows):
        return [{k: v for k, v in r.items() if k != "ms_per_frame"} for r in rows]

    assert untimed(again["rows"]) == untimed(r for r in report["rows"] if r["factor"] == "plain")


def test_each_level_changes_one_field_of_the_realistic_recipe():
    base = SyntheticConfig.realistic("third")
    levels = rob.factor_levels()
    assert tuple(levels) == rob.FACTORS
    assert [lv.level for lv in levels["sensor"]] == list(SENSOR_PRESETS)
    for factor, entries in levels.items():
        if factor == "plain":
            continue
        for level in entries:
            changed = {f.name for f in dataclasses.fields(SyntheticConfig)
                       if getattr(level.config, f.name) != getattr(base, f.name)}  # fmt: skip
            assert len(changed) <= 1, (factor, level.level, changed)
    assert levels["plain"][0].config == SyntheticConfig(view="third")
    assert levels["view"][1].config == SyntheticConfig.realistic("ego")


@pytest.mark.parametrize("factor", ["forearm", "background"])
def test_levels_of_a_factor_show_the_same_hands(factor):
    from handsearch.data.synthetic import generate_frames

    sets = [list(generate_frames(2, lv.config, 7)) for lv in rob.factor_levels()[factor]]
    for frames in sets[1:]:
        for a, b in zip(sets[0], frames):
            np.testing.assert_array_equal(a.params, b.params)
            np.testing.assert_array_equal(a.joints, b.joints)
    assert not np.array_equal(sets[0][0].depth, sets[-1][0].depth)  # the factor shows


def test_outside_shapes_lie_outside_the_training_range():
    train = ShapeModel()
    levels = {lv.level: lv.config.shape for lv in rob.factor_levels()["shape"]}
    assert levels["inside"] == train
    assert levels["smaller"].size[1] <= train.size[0]
    assert levels["larger"].size[0] >= train.size[1]
    for name in ("smaller", "larger"):
        shape = levels[name]
        for field in ("palm_aspect", "thickness"):  # ranges that contain training's
            lo, hi = getattr(shape, field)
            assert lo < getattr(train, field)[0] and hi > getattr(train, field)[1]
        for field in ("finger", "bone", "joint_thickness"):
            assert getattr(shape, field) > getattr(train, field)


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--factors", "forearm,nope"], ["--factors", "'nope'"]),
        (["--variants", "HierCNN,NoSuchVariant"], ["--variants", "'NoSuchVariant'"]),
        (["--factors", "plain,plain"], ["--factors", "'plain'", "twice"]),
        (["--factors", ""], ["--factors"]),
        (["--frames", "0"], ["--frames", "0"]),
        (["--seed", "-1"], ["--seed", "-1"]),
        (["--center", "middle"], ["--center", "'middle'"]),
    ],
)
def test_bad_arguments_exit_2_naming_them(argv, named, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        rob.main([*argv, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    for text in named:
        assert text in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("factors", "variants", "named"),
    [(["shape", "colour"], ["HierCNN"], "'colour'"), (["plain"], ["HS_XX_P"], "'HS_XX_P'")],
)
def test_library_refuses_unknown_names(factors, variants, named):
    with pytest.raises(ValueError, match=named):
        rob.evaluate(factors, variants, 2, progress=False)


def test_a_level_with_every_frame_skipped_is_nan_in_csv_and_null_in_json():
    level = rob.factor_levels()["plain"][0]
    row = rob._row(level, "HierCNN", None, 5)
    assert row["frames"] == 0 and row["skipped"] == 5 and math.isnan(row["mean_error_mm"])
    report = {"rows": [row]}
    assert json.loads(rob.to_json(report))["rows"][0]["mean_error_mm"] is None
    assert "(5 skipped)" in rob.markdown({**report, "frames": 5, "seed": 7, "center": "depth",
                                          "search_seed": 0, "view": "third",
                                          "variants": ["HierCNN"]})  # fmt: skip
