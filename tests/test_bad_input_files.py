"""Bad input files end in one specific error naming the file, array, field or argument.

Each case is a file (or argument) a careless or hostile user could hand in: forest
models, shard directories and their index, writers pointed at another data set,
evaluation files, grid cells, plugins, optimizer arguments and torch model files.
Every one must be refused with the error type the library documents and a message
that names the thing, or succeed without losing anything.
"""

from __future__ import annotations

import io
import json
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from handsearch.cli import main
from handsearch.data.convert import convert
from handsearch.data.datasets import DatasetError
from handsearch.data.shards import ShardDataset, ShardError, read_shard, write_dataset_index
from handsearch.data.synthetic import SyntheticConfig, synthesize
from handsearch.metrics import evaluate_files
from handsearch.optimizers import Problem, available, minimize, refresh
from handsearch.optimizers.registry import broken
from handsearch.regressors import CropBatch, HolisticForest
from handsearch.regressors.cnn import HierCNN
from handsearch.regressors.mdn import MDN
from handsearch.rl.policy import load_policy
from handsearch.search.grid import Cell, GridResult, _save_cell, load_cell


def _one_error_line(capsys) -> str:
    """The stderr of a failed command: exactly one line, no traceback."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("handsearch: error: "), err
    return err[0]


# --- forest model files -----------------------------------------------------------------
@pytest.fixture(scope="module")
def forest_file(tmp_path_factory, third_frames):
    path = tmp_path_factory.mktemp("forest") / "holistic.npz"
    crops = CropBatch.from_frames(third_frames)
    HolisticForest(trees=2, depth=4, min_leaf=1, features=20).fit(crops).save(path)
    return path


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k].copy() for k in npz.files}


def _inner(a: dict[str, np.ndarray]) -> int:
    return int(np.flatnonzero(a["all/left"] >= 0)[0])


def _leaf(a: dict[str, np.ndarray]) -> int:
    return int(np.flatnonzero(a["all/left"] < 0)[0])


def _set(key: str, fn):
    def edit(a: dict[str, np.ndarray]) -> None:
        a[key] = fn(a)

    return edit


def _meta(options: dict):
    def edit(a: dict[str, np.ndarray]) -> None:
        meta = json.loads(a["meta"].tobytes().decode())
        meta["options"] = {**meta["options"], **options}
        a["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)

    return edit


def _at(key: str, where, value):
    def fn(a):
        arr = a[key].copy()
        arr[where(a)] = value
        return arr

    return fn


FOREST_CASES = {
    "leaf_start past the samples": (
        _set("all/leaf_start", _at("all/leaf_start", _leaf, 10**6)),
        r"all/leaf_start",
    ),
    "leaf_count past the samples": (
        _set("all/leaf_count", _at("all/leaf_count", _leaf, 10**6)),
        r"all/leaf_count",
    ),
    "negative leaf_start": (_set("all/leaf_start", _at("all/leaf_start", _leaf, -5)), "leaf_start"),
    "empty leaf": (_set("all/leaf_count", _at("all/leaf_count", _leaf, 0)), r"all/leaf_count"),
    "child loops to its node": (_set("all/left", _at("all/left", _inner, 0)), r"all/left"),
    "negative right child": (_set("all/right", _at("all/right", _inner, -1)), r"all/right"),
    "feature past the offsets": (
        _set("all/feature", _at("all/feature", _inner, 10**5)),
        r"all/feature",
    ),
    "root past the nodes": (_set("all/roots", lambda a: a["all/roots"] + 10**6), r"all/roots"),
    "negative sample id": (
        _set("all/sample_ids", _at("all/sample_ids", lambda a: 0, -1)),
        "sample_ids",
    ),
    "float node table": (
        _set("all/left", lambda a: a["all/left"].astype(np.float64)),
        r"all/left must hold integers",
    ),
    "string thresholds": (
        _set("all/threshold", lambda a: a["all/threshold"].astype("U8")),
        r"all/threshold must hold floats",
    ),
    "NaN threshold": (
        _set("all/threshold", _at("all/threshold", _inner, np.nan)),
        r"all/threshold contains NaN",
    ),
    "inf target": (
        _set("all/targets", _at("all/targets", lambda a: 0, np.inf)),
        r"all/targets contains",
    ),
    "2-D offsets": (
        _set("all/offsets", lambda a: a["all/offsets"].reshape(len(a["all/offsets"]), 4)),
        r"all/offsets",
    ),
    "targets of another width": (
        _set("all/targets", lambda a: a["all/targets"][:, :30]),
        r"all/targets has 30 columns, expected 63",
    ),
    "missing array": (lambda a: a.pop("all/roots"), r"lacks array 'all/roots'"),
    "unknown option": (_meta({"colour": "red"}), r"unknown forest-holistic option 'colour'"),
    "option of the wrong type": (_meta({"trees": "3"}), r"option 'trees' is '3'"),
    "negative augment": (_meta({"augment": -1}), r"augment must be a whole number >= 0"),
    "fractional augment": (_meta({"augment": 1.5}), r"augment must be a whole number >= 0"),
}


@pytest.mark.parametrize("case", FOREST_CASES)
def test_bad_forest_arrays_are_refused_naming_the_array(case, forest_file, tmp_path):
    edit, match = FOREST_CASES[case]
    arrays = _arrays(forest_file)
    edit(arrays)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ValueError, match=match) as info:
        HolisticForest.load(bad)
    assert str(bad) in str(info.value) and "\n" not in str(info.value)


def test_an_untouched_forest_file_still_loads_and_predicts(forest_file, third_frames):
    model = HolisticForest.load(forest_file)
    pred = model.predict(CropBatch.from_frames(third_frames[:2]))
    assert pred.shape == (2, 21, 3) and np.all(np.isfinite(pred))


# --- foreign files where an .npz is expected ----------------------------------------------
def _truncated(path: Path, good: bytes) -> None:
    path.write_bytes(good[: len(good) // 2])


FOREIGN = {
    "text": (lambda p, good: p.write_text("root:x:0:0:root:/root:/bin/bash\n"), "not an .npz"),
    "empty": (lambda p, good: p.write_bytes(b""), "not an .npz"),
    "npy": (lambda p, good: np.save(p.with_suffix(".npy"), np.zeros(3)), "single .npy"),
    "truncated": (_truncated, "truncated or corrupt"),
    "directory": (lambda p, good: p.mkdir(), "is a directory"),
}


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    """A finished 4-frame synthetic set in two shards (copied by each test that edits it)."""
    out = tmp_path_factory.mktemp("synth") / "set"
    synthesize(out, 4, SyntheticConfig(view="third"), seed=3, shard_size=2)
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


@pytest.mark.parametrize("kind", FOREIGN)
@pytest.mark.parametrize("loader", ["shard", "forest"])
def test_foreign_files_are_not_npz(kind, loader, synth_dir, forest_file, tmp_path):
    make, match = FOREIGN[kind]
    good = (synth_dir / "shard-00000.npz" if loader == "shard" else forest_file).read_bytes()
    path = tmp_path / "file.npz"
    make(path, good)
    if kind == "npy":
        path = path.with_suffix(".npy")
    load = read_shard if loader == "shard" else HolisticForest.load
    with pytest.raises(ValueError, match=match) as info:
        load(path)
    assert str(path) in str(info.value) and "pickled" not in str(info.value)


# --- writers pointed at another data set --------------------------------------------------
def _snapshot(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def _write_convert(out: Path, frames) -> None:
    convert("synthetic:third:test", out, shard_size=2, source=frames[:4])


def _write_synth(out: Path, frames) -> None:
    synthesize(out, 4, SyntheticConfig(view="third"), seed=3, shard_size=2)


def _write_other_synth(out: Path, frames) -> None:
    synthesize(out, 4, SyntheticConfig(view="third"), seed=4, shard_size=2)


def _index_only(out: Path, frames) -> None:
    out.mkdir()
    (out / "mine.npz").write_bytes(b"precious")
    write_dataset_index(out, [("mine.npz", 1)], frames[0].camera, {"dataset": "hand-made"})


def _loose_shards(out: Path, frames) -> None:
    out.mkdir()
    (out / "shard-00000.npz").write_bytes(b"precious")


WRITERS = {
    "convert into a synthetic set": (_write_synth, _write_convert, r"synthetic data set \(synth"),
    "synth into a converted set": (_write_convert, _write_synth, r"converted data set \(convert"),
    "synth with other settings": (_write_synth, _write_other_synth, "other settings"),
    "convert into a hand-made set": (_index_only, _write_convert, r"dataset\.json: 1 frames"),
    "synth into a hand-made set": (_index_only, _write_synth, "hand-made"),
    "synth into loose shards": (_loose_shards, _write_synth, "shard-00000.npz"),
}


@pytest.mark.parametrize("case", WRITERS)
def test_writers_refuse_a_directory_holding_another_data_set(case, tmp_path, third_frames):
    first, second, match = WRITERS[case]
    out = tmp_path / "out"
    first(out, third_frames)
    before = _snapshot(out)
    with pytest.raises(ShardError, match=match) as info:
        second(out, third_frames)
    assert str(out) in str(info.value)
    assert _snapshot(out) == before  # nothing overwritten, nothing added


@pytest.mark.parametrize("writer", [_write_synth, _write_convert])
def test_the_same_writer_resumes_its_own_directory(writer, tmp_path, third_frames):
    out = tmp_path / "out"
    writer(out, third_frames)
    (out / "dataset.json").unlink()
    (out / "shard-00001.npz").unlink()  # interrupted after the first shard
    writer(out, third_frames)
    assert len(ShardDataset(out)) == 4


def test_cli_convert_into_a_synthetic_set_is_one_line(tmp_path, synth_dir, capsys):
    out = _copy(synth_dir, tmp_path / "set")
    before = _snapshot(out)
    assert main(["data", "convert", "synthetic:third:test", "--limit", "2", "--out", str(out),
                 "--quiet"]) == 1  # fmt: skip
    line = _one_error_line(capsys)
    assert str(out) in line and "synth.json" in line
    assert _snapshot(out) == before


# --- dataset.json that does not match its shards ------------------------------------------
def _shard_entry(k: int, **fields):
    def edit(index: dict) -> None:
        index["shards"][k].update(fields)

    return edit


INDEX_CASES = {
    "overstated count": (_shard_entry(1, frames=3), 3, r"shard-00001\.npz: has 2 frames, .* 3"),
    "understated count": (_shard_entry(0, frames=1), 0, r"shard-00000\.npz: has 2 frames, .* 1"),
    "negative count": (_shard_entry(0, frames=-3), None, r"shards\[0\].*>= 0, got -3"),
    "fractional count": (_shard_entry(0, frames=1.5), None, r"shards\[0\].*got 1\.5"),
    "count as text": (_shard_entry(0, frames="2"), None, r"shards\[0\].*got '2'"),
    "parent directory": (_shard_entry(0, file="../set/shard-00000.npz"), None, r"plain file"),
    "absolute path": (_shard_entry(0, file="/etc/passwd"), None, r"'/etc/passwd' must be a plain"),
    "sub directory": (_shard_entry(0, file="sub/shard.npz"), None, r"plain file name"),
    "shard listed twice": (_shard_entry(1, file="shard-00000.npz"), None, r"a second time"),
    "shards not a list": (lambda index: index.update(shards={}), None, r"'shards' must be a list"),
    "no shards": (lambda index: index.pop("shards"), None, r"no field 'shards'"),
    "other image size": (lambda index: index.update(width=160), 0, r"images are 320x240"),
}


@pytest.mark.parametrize("case", INDEX_CASES)
def test_an_index_that_does_not_match_its_shards_is_refused(case, synth_dir, tmp_path):
    edit, frame, match = INDEX_CASES[case]
    directory = _copy(synth_dir, tmp_path / "set")
    index = json.loads((directory / "dataset.json").read_text())
    edit(index)
    (directory / "dataset.json").write_text(json.dumps(index))
    with pytest.raises(ShardError, match=match):
        dataset = ShardDataset(directory)
        dataset[frame]


def test_cli_show_past_an_overstated_shard_fails_naming_it(synth_dir, tmp_path, capsys):
    directory = _copy(synth_dir, tmp_path / "set")
    index = json.loads((directory / "dataset.json").read_text())
    index["shards"][1]["frames"] = 4  # the set has 4 frames; the index claims 6
    (directory / "dataset.json").write_text(json.dumps(index))
    assert main(["show", str(directory), "--index", "5", "--out", str(tmp_path / "f.png")]) == 1
    assert "shard-00001.npz: has 2 frames" in _one_error_line(capsys)
    assert not (tmp_path / "f.png").exists()


def _replace_member(path: Path, name: str, data: bytes) -> None:
    with zipfile.ZipFile(path) as archive:
        members = {n: archive.read(n) for n in archive.namelist()}
    members[name] = data
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for n, blob in members.items():
            archive.writestr(n, blob)


def _header_only(shape: tuple[int, ...], dtype: str = "<f4", body: int = 64) -> bytes:
    """A ``.npy`` member declaring ``shape`` and ``dtype``, followed by ``body`` zero bytes."""
    buffer = io.BytesIO()
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    np.lib.format.write_array_header_1_0(buffer, header)
    return buffer.getvalue() + b"\0" * body


@pytest.fixture
def no_array_reads(monkeypatch):
    """``arm()`` makes any read of a .npy array body fail the test (checks must come first)."""

    def refuse(*args, **kwargs):
        raise AssertionError("an array was read before its header was checked")

    return lambda: monkeypatch.setattr(np.lib.format, "read_array", refuse)


HEADER_CASES = {
    "7 TiB depth": ("depth.npy", _header_only((2, 1 << 20, 1 << 20)), r"'depth' declares shape"),
    "more frames than the index": ("joints.npy", None, r"has 3 frames, dataset\.json says 2"),
    "object array": ("parts.npy", _header_only((2, 240, 320), "|O"), r"Python objects"),
    "wrong dtype": ("visible.npy", _header_only((2, 21), "<f8", 336), r"'visible' has dtype float"),
}


@pytest.mark.parametrize("case", HEADER_CASES)
def test_declared_shapes_are_checked_before_allocating(case, synth_dir, tmp_path, third_frames,
                                                       no_array_reads):  # fmt: skip
    member, data, match = HEADER_CASES[case]
    directory = _copy(synth_dir, tmp_path / "set")
    shard = directory / "shard-00000.npz"
    if data is None:  # a whole, valid shard of 3 frames where the index says 2
        with np.load(shard) as npz:
            arrays = {k: npz[k] for k in npz.files}
        for key in ("depth", "joints", "visible", "parts", "shape", "params"):
            arrays[key] = np.concatenate([arrays[key], arrays[key][:1]])
        np.savez_compressed(shard, **arrays)
    else:
        _replace_member(shard, member, data)
    no_array_reads()
    with pytest.raises(ShardError, match=match) as info:
        ShardDataset(directory)[0]
    assert "shard-00000.npz" in str(info.value)


# --- data info on an interrupted synthesis --------------------------------------------------
def test_data_info_on_an_interrupted_synthesis_says_how_to_resume(synth_dir, tmp_path, capsys):
    directory = _copy(synth_dir, tmp_path / "set")
    (directory / "dataset.json").unlink()
    assert main(["data", "info", str(directory)]) == 1
    line = _one_error_line(capsys)
    assert "synth.json" in line and "'handsearch data synth' with the same options" in line
    assert "resumes it" in line


# --- evaluation files -------------------------------------------------------------------------
def _uvd_lines(n: int, joints: int = 16) -> str:
    rng = np.random.default_rng(0)
    rows = np.concatenate([rng.uniform(100, 200, (n, joints, 2)),
                           rng.uniform(300, 400, (n, joints, 1))], axis=2)  # fmt: skip
    return "".join(" ".join(f"{v:.3f}" for v in row.ravel()) + "\n" for row in rows)


@pytest.fixture
def eval_files(tmp_path):
    gt = tmp_path / "gt.txt"
    gt.write_text(_uvd_lines(3))
    return gt


def _huge(tmp_path, gt):
    lines = gt.read_text().splitlines()
    lines[1] = "1e200 " + lines[1].split(" ", 1)[1]
    pred = tmp_path / "huge.txt"
    pred.write_text("\n".join(lines) + "\n")
    return gt, pred


def _empty_prediction(tmp_path, gt):
    (tmp_path / "empty.txt").write_text("")
    return gt, tmp_path / "empty.txt"


def _empty_truth(tmp_path, gt):
    (tmp_path / "empty.txt").write_text("\n")
    return tmp_path / "empty.txt", gt


def _truth_directory(tmp_path, gt):
    return tmp_path, gt


def _missing_prediction(tmp_path, gt):
    return gt, tmp_path / "absent.txt"


EVAL_CASES = {
    "1e200 overflows": (_huge, r"huge\.txt line 2: .* not finite"),
    "empty prediction file": (_empty_prediction, r"empty\.txt: prediction file holds no frame"),
    "empty ground truth": (_empty_truth, r"empty\.txt: label file holds no frame"),
    "ground truth is a directory": (_truth_directory, r"is a directory; expected a label file"),
    "missing prediction file": (_missing_prediction, r"absent\.txt: prediction file not found"),
}


@pytest.mark.parametrize("case", EVAL_CASES)
def test_bad_eval_files_name_the_file(case, eval_files, tmp_path):
    make, match = EVAL_CASES[case]
    gt, pred = make(tmp_path, eval_files)
    with pytest.raises(DatasetError if "1e200" not in case else ValueError, match=match):
        evaluate_files("icvl", gt, [pred])


@pytest.mark.parametrize("case", EVAL_CASES)
def test_cli_eval_of_bad_files_is_one_line_and_writes_nothing(case, eval_files, tmp_path, capsys):
    make, _ = EVAL_CASES[case]
    gt, pred = make(tmp_path, eval_files)
    out = tmp_path / "eval"
    assert main(["eval", "--dataset", "icvl", "--gt", str(gt), str(pred), "--out", str(out)]) == 1
    line = _one_error_line(capsys)
    assert str(pred if "truth" not in case else gt) in line
    assert not (out / "metrics.json").exists()


def test_eval_metrics_json_is_strict_json(eval_files, tmp_path, capsys):
    pred = tmp_path / "pred.txt"
    pred.write_text(_uvd_lines(3).replace("1", "2"))
    out = tmp_path / "eval"
    assert main(["eval", "--dataset", "icvl", "--gt", str(eval_files), str(pred),
                 "--out", str(out)]) == 0  # fmt: skip

    def refuse(token):
        raise AssertionError(f"metrics.json holds {token}")

    result = json.loads((out / "metrics.json").read_text(), parse_constant=refuse)
    assert np.isfinite(result["predictions"][0]["mean_mm"])


# --- grid cells -----------------------------------------------------------------------------
CELL = Cell("HS_FO_N", chains=3, samples=6)
CONFIG = {"data": "synthetic:third:test", "frames": 4, "seed": 0, "cell": "HS_FO_N"}


@pytest.fixture
def cell_dir(tmp_path):
    errors = np.arange(4 * 21, dtype=np.float64).reshape(4, 21)
    _save_cell(tmp_path, GridResult(CELL, {"config": CONFIG, "mean_mm": 1.0}, errors, np.ones(4)))
    assert load_cell(tmp_path, CELL, CONFIG) is not None
    return tmp_path


def _truncate_npz(base: Path) -> None:
    data = base.with_suffix(".npz").read_bytes()
    base.with_suffix(".npz").write_bytes(data[: len(data) // 2])


def _rewrite_npz(**arrays):
    def edit(base: Path) -> None:
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        base.with_suffix(".npz").write_bytes(buffer.getvalue())

    return edit


CELL_CASES = {
    "truncated npz": (_truncate_npz, ".npz"),
    "npz deleted": (lambda base: base.with_suffix(".npz").unlink(), ".npz"),
    "npz without errors": (_rewrite_npz(seconds=np.ones(4)), ".npz"),
    "npz of another shape": (_rewrite_npz(errors=np.ones((3, 21)), seconds=np.ones(3)), ".npz"),
    "json is a list": (lambda base: base.with_suffix(".json").write_text("[]"), ".json"),
    "json truncated": (lambda base: base.with_suffix(".json").write_text('{"con'), ".json"),
    "json not text": (lambda base: base.with_suffix(".json").write_bytes(b"\xff\xfe"), ".json"),
}


@pytest.mark.parametrize("case", CELL_CASES)
def test_a_corrupt_cell_is_run_again_with_a_warning(case, cell_dir):
    corrupt, suffix = CELL_CASES[case]
    base = cell_dir / "cells" / CELL.key
    corrupt(base)
    with pytest.warns(RuntimeWarning, match="corrupt grid cell") as caught:
        assert load_cell(cell_dir, CELL, CONFIG) is None
    assert str(base.with_suffix(suffix)) in str(caught[0].message)


def test_a_cell_of_another_configuration_is_run_again_silently(cell_dir, recwarn):
    assert load_cell(cell_dir, CELL, {**CONFIG, "seed": 1}) is None
    assert load_cell(cell_dir, Cell("HS_FO_P"), CONFIG) is None  # never run
    assert not recwarn.list


# --- plugins --------------------------------------------------------------------------------
PLUGIN_FAILURES = {  # what the module does at import -> the exception the warning names
    "SystemExit": ("raise SystemExit(3)", "SystemExit: 3"),
    "BaseException": ("class Boom(BaseException):\n    pass\nraise Boom('boom')", "Boom: boom"),
    "ImportError": ("import handsearch_no_such_module", "ModuleNotFoundError"),
}


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """Install a fake distribution whose module runs ``body`` at import; forget it after."""

    def install(body: str) -> None:
        (tmp_path / "bad_plugin.py").write_text(body + "\n")
        info = tmp_path / "bad_plugin-0.1.dist-info"
        info.mkdir()
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: bad-plugin\nVersion: 0.1\n")
        (info / "entry_points.txt").write_text("[handsearch.optimizers]\nbad = bad_plugin:Opt\n")
        monkeypatch.syspath_prepend(str(tmp_path))
        refresh()

    yield install
    monkeypatch.undo()
    sys.modules.pop("bad_plugin", None)
    refresh()


@pytest.mark.parametrize("failure", PLUGIN_FAILURES)
def test_a_plugin_failing_at_import_is_skipped_and_named(failure, plugin, capsys):
    body, named = PLUGIN_FAILURES[failure]
    plugin(body)
    with pytest.warns(RuntimeWarning, match=r"entry point 'bad' = 'bad_plugin:Opt'") as caught:
        names = available()
    assert "bad" not in names and "naive" in names
    assert named in str(caught[0].message) and "bad-plugin" in str(caught[0].message)
    assert named in broken()["bad"]
    refresh()
    with pytest.warns(RuntimeWarning, match=r"'bad'.*skipped"):
        assert main(["optimizers"]) == 0  # warns, then lists the others
    assert "naive" in capsys.readouterr().out


def test_a_plugin_interrupted_at_import_still_interrupts(plugin):
    plugin("raise KeyboardInterrupt")
    with pytest.raises(KeyboardInterrupt):
        available()


# --- the optimizer API ----------------------------------------------------------------------
def _problem(energy):
    return Problem(energy=energy, initial=np.zeros((3, 2)), scale=1.0)


def _sum(X):
    return X.sum(axis=1)


API_CASES = {
    "energy returns strings": (lambda X: np.array(["a"] * len(X)), 5, 0, ValueError, "<U1 values"),
    "energy returns complex": (lambda X: np.ones(len(X)) * 1j, 5, 0, ValueError, "complex128"),
    "energy returns objects": (lambda X: [object()] * len(X), 5, 0, ValueError, "not numbers"),
    "energy returns ragged": (lambda X: [[1.0], [1.0, 2.0]], 5, 0, ValueError, "returned"),
    "budget 10**30": (_sum, 10**30, 0, ValueError, r"budget=1000000000000000000000000000000"),
    "budget 0": (_sum, 0, 0, ValueError, r"budget=0"),
    "budget as text": (_sum, "5", 0, TypeError, r"budget='5'"),
    "negative seed": (_sum, 5, -1, ValueError, r"rng=-1"),
    "seed as text": (_sum, 5, "7", TypeError, r"rng='7'"),
    "seed None": (_sum, 5, None, TypeError, r"rng=None"),
}


@pytest.mark.parametrize("case", API_CASES)
@pytest.mark.parametrize("optimizer", ["naive", "pso"])
def test_optimizer_api_errors_name_the_argument(case, optimizer):
    energy, budget, rng, error, match = API_CASES[case]
    with pytest.raises(error, match=match) as info:
        minimize(optimizer, _problem(energy), budget, rng)
    if case.startswith("energy"):
        assert "energy" in str(info.value) and "<lambda>" in str(info.value)


# --- torch model files ----------------------------------------------------------------------
class Payload:
    """Pickles as a call that would write a file: loading it must not run it."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "ran"))


def _unsafe(path: Path) -> None:
    torch.save({"meta": {"format": "x"}, "payload": Payload(path.with_name("ran.txt"))}, path)


def _truncated_pt(path: Path) -> None:
    buffer = io.BytesIO()
    torch.save({"meta": {"format": "x"}, "state": {"w": torch.zeros(64)}}, buffer)
    path.write_bytes(buffer.getvalue()[:200])


TORCH_CASES = {
    "unsafe pickle": (_unsafe, r"refused: .*pickled Python objects"),
    "truncated": (_truncated_pt, r"truncated or corrupt"),
    "text": (lambda p: p.write_text("not weights\n"), r"not a torch \.pt file"),
    "empty": (lambda p: p.write_bytes(b""), r"the file is empty"),
    "directory": (lambda p: p.mkdir(), r"is a directory"),
}
LOADERS = {"cnn": HierCNN.load, "mdn": MDN.load, "policy": load_policy}


@pytest.mark.parametrize("case", TORCH_CASES)
@pytest.mark.parametrize("loader", LOADERS)
def test_bad_torch_files_are_one_line_naming_the_file(case, loader, tmp_path):
    make, match = TORCH_CASES[case]
    path = tmp_path / "model.pt"
    make(path)
    with pytest.raises(ValueError, match=match) as info:
        LOADERS[loader](path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    assert "weights_only" not in message  # no advice to turn the safety off
    assert not (tmp_path / "ran.txt").exists()  # the payload never ran


def test_cli_run_with_an_unsafe_model_is_one_line(tmp_path, capsys):
    path = tmp_path / "model.pt"
    _unsafe(path)
    code = main(["run", "--regressor", "cnn", "--model", str(path), "--frames", "1",
                 "--out", str(tmp_path / "run")])  # fmt: skip
    assert code == 1
    line = _one_error_line(capsys)
    assert str(path) in line and "refused" in line and "weights_only" not in line
    assert not (tmp_path / "ran.txt").exists()
