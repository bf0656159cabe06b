"""Bad command lines: each ends in exit 2 (usage) or 1 (failure) with one line naming the
flag, file or frame, before any work is done; frames without a hand are skipped by name."""

import dataclasses
import json

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.data.shards import write_dataset_index, write_shard
from handsearch.data.synthetic import SyntheticConfig, generate_frames, synthesize
from handsearch.energy.observation import hand_problem
from handsearch.regressors.zoo import default_model_path
from handsearch.search.run import PipelineRun


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A 3-frame shard set, a regular file, and a tiny untrained SGN model."""
    import torch

    from handsearch.regressors.mdn import SGN

    base = tmp_path_factory.mktemp("bad-input")
    synthesize(base / "tiny", 3, SyntheticConfig(view="ego"), seed=5)
    (base / "file").write_text("not a directory\n")
    model = SGN(width=4, hidden=32)
    torch.manual_seed(0)
    model.net_ = model._build().eval()
    model.save(base / "sgn.pt")
    return base


def forest():
    if not default_model_path("forest").is_file():
        pytest.skip("no shipped forest model")


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    return err


FOREST = ["--regressor", "forest", "--optimizer", "none"]

# fmt: off
# (argv, exit code, words the one line of stderr must hold); {root} is the fixture
USAGE = [
    # sizes: refused by the type or the memory check, naming the flag, before allocating
    (["run", "--M", "99999999999999999999999"], 2, ["--M", "maximum"]),
    (["run", "--N", "1000000000"], 2, ["--N", "maximum"]),
    (["run", "--N", "100000", "--M", "10000"], 2, ["--N", "--M", "GiB"]),
    (["run", "--N", "10000", "--M", "1", "--frames", "1000"], 2, ["--frames", "--N", "GiB"]),
    (["run", "--frames", "0"], 2, ["--frames", "positive"]),
    (["run", "--frames", "x"], 2, ["--frames", "positive"]),
    (["run", "--batch", "5000"], 2, ["--batch", "maximum"]),
    (["run", "--seed", "-1"], 2, ["--seed", ">= 0"]),
    (["run", "--seed", str(2**32)], 2, ["--seed", "maximum"]),
    (["grid", "--N", "10000000"], 2, ["--N", "maximum"]),
    (["grid", "--sweep-N", "1,2000000"], 2, ["--sweep-N", "maximum"]),
    (["grid", "--M", "100000", "--N", "1000", "--no-sweep"], 2, ["--N", "--M", "GiB"]),
    (["grid", "--jobs", "0"], 2, ["--jobs", "positive"]),
    (["eval-dist", "--regressor", "sgn", "--samples", "1,1000000"], 2, ["--samples", "maximum"]),
    (["eval-dist", "--regressor", "sgn", "--frames", "1000000", "--samples", "100000"], 2,
     ["--frames", "--samples", "GiB"]),
    (["data", "synth", "--frames", "10000000", "--out", "{root}/x"], 2, ["--frames", "maximum"]),
    (["data", "synth", "--shard-size", "5000", "--out", "{root}/x"], 2, ["--shard-size"]),
    (["data", "synth", "--poses-fraction", "nan", "--out", "{root}/x"], 2, ["--poses-fraction"]),
    (["data", "synth", "--poses-fraction", "1.5", "--out", "{root}/x"], 2, ["--poses-fraction"]),
    (["data", "synth", "--alternatives", "101", "--out", "{root}/x"], 2, ["--alternatives"]),
    (["data", "info", "{root}/tiny", "--sample", "0"], 2, ["--sample"]),
    (["data", "convert", "{root}/tiny", "--limit", "0", "--out", "{root}/x"], 2, ["--limit"]),
    (["train", "cnn", "--epochs", "0", "--out", "{root}/m.pt"], 2, ["--epochs"]),
    (["train", "cnn", "--frames", "-1", "--out", "{root}/m.pt"], 2, ["--frames"]),
    (["train", "cnn", "--frames", "300000", "--out", "{root}/m.pt"], 2, ["--frames", "maximum"]),
    (["train", "forest", "--augment", "-1", "--out", "{root}/m.npz"], 2, ["--augment", ">= 0"]),
    (["train", "forest", "--augment", "11", "--out", "{root}/m.npz"], 2, ["--augment", "maximum"]),
    (["train", "cnn", "--trees", "4", "--out", "{root}/m.pt"], 2,
     ["train cnn", "--trees", "forest and forest-holistic only"]),
    (["train", "forest", "--trees", "0", "--out", "{root}/m.npz"], 2, ["--trees", "positive"]),
    (["train", "forest", "--norm", "--out", "{root}/m.npz"], 2,
     ["train forest", "--norm is an option of localizer, cnn, cnn-ego only"]),
    (["train", "cnn-holistic", "--width", "4", "--out", "{root}/m.pt"], 2,
     ["train cnn-holistic", "--width is an option of localizer, cnn, cnn-ego only"]),
    (["train", "cnn", "--augment", "1", "--out", "{root}/m.pt"], 2,
     ["train cnn", "--augment", "forest and forest-holistic only"]),
    (["train", "cnn", "--fine-of", "{root}/l.pt", "--out", "{root}/m.pt"], 2,
     ["train cnn", "--fine-of is an option of localizer only"]),
    (["train", "forest", "--own-parents", "0.5", "--out", "{root}/m.npz"], 2,
     ["train forest", "--own-parents is an option of cnn, cnn-ego only"]),
    (["train", "cnn", "--own-parents", "1.5", "--out", "{root}/m.pt"], 2,
     ["train cnn", "--own-parents must be in [0, 1], got 1.5"]),
    (["train", "localizer", "--fine-of", "{root}/nowhere.pt", "--out", "{root}/m.pt"], 2,
     ["--fine-of", "nowhere.pt"]),
    (["train", "rl", "--augment", "0", "--out", "{root}/p.pt"], 2, ["train rl", "--augment"]),
    (["train", "rl", "--timesteps", "0", "--out", "{root}/p.pt"], 2, ["--timesteps"]),
    (["train", "rl", "--samples", "100000", "--out", "{root}/p.pt"], 2, ["--samples"]),
    (["train", "rl", "--env", "Nope-v0", "--out", "{root}/p.pt"], 2, ["--env", "Nope-v0"]),
    (["train", "rl", "--env", "PoseRefine-v0", "--action", "residual", "--out", "{root}/p.pt"], 2,
     ["train rl", "'residual'", "PoseRefine-v0", "params, joints"]),
    (["train", "rl", "--action", "joints", "--out", "{root}/p.pt"], 2,
     ["train rl", "'joints'", "HierarchicalPose-v0"]),
    (["train", "rl", "--env", "PoseRefine-v0", "--reward", "silver", "--out", "{root}/p.pt"], 2,
     ["train rl", "unknown reward 'silver'"]),
    (["train", "rl", "--reward", "silver=x", "--out", "{root}/p.pt"], 2, ["--reward", "silver"]),
    (["train", "rl", "--learning-rate", "0", "--out", "{root}/p.pt"], 2, ["--learning-rate"]),
    (["train", "rl", "--learning-rate", "nan", "--out", "{root}/p.pt"], 2, ["--learning-rate"]),
    (["train", "rl", "--algo", "bc", "--action", "absolute", "--out", "{root}/p.pt"], 2,
     ["train rl --algo bc", "residual", "--action absolute"]),
    (["train", "rl", "--algo", "bc", "--env", "PoseRefine-v0", "--out", "{root}/p.pt"], 2,
     ["train rl --algo bc", "--env PoseRefine-v0"]),
    (["train", "rl", "--algo", "bc", "--reward", "silver", "--out", "{root}/p.pt"], 2,
     ["train rl --algo bc", "--reward silver"]),
    (["train", "rl", "--algo", "bc", "--discrete", "--out", "{root}/p.pt"], 2,
     ["train rl --algo bc", "--discrete"]),
    # names: an unknown optimizer or data spec is a usage error
    (["run", "--optimizer", "bogus"], 2, ["--optimizer", "bogus"]),
    (["run", "--optimizer", "pso", "--option", "bogus=1"], 2, ["--option", "bogus"]),
    (["run", "--optimizer", "pso", "--option", "swarm_size=abc"], 2, ["--option", "swarm_size"]),
    (["run", "--optimizer", "none", "--option", "swarm_size=30"], 2, ["--option", "none"]),
    (["run", "--variant", "HierCNN", "--option", "swarm_size=30"], 2, ["--option", "HierCNN"]),
    (["run", "--no-silver", "--option", "swarm_size=30"], 2, ["--option", "--no-silver"]),
    (["run", "--data", "kinect:/nowhere"], 2, ["--data", "kinect"]),
    (["run", "--data", "synthetic:side"], 2, ["--data", "side"]),
    (["grid", "--data", "kinect:/nowhere"], 2, ["--data", "kinect"]),
    (["eval-dist", "--regressor", "sgn", "--data", "kinect:/x"], 2, ["--data", "kinect"]),
    (["train", "cnn", "--data", "kinect:/x", "--out", "{root}/m.pt"], 2, ["--data", "kinect"]),
    (["data", "convert", "kinect:/x", "--out", "{root}/x"], 2, ["SPEC", "kinect"]),
    (["show", "kinect:/x", "--out", "{root}/x.png"], 2, ["SPEC", "kinect"]),
    (["data", "fit-poses", "--labels", "icvl:/x", "--optimizer", "bogus", "--out",
      "{root}/b.npz"], 2, ["--optimizer", "bogus"]),
    # outputs: checked before the work, naming the flag and the path (never a temp file)
    (["show", "{root}/tiny", "--out", "{root}"], 2, ["--out", "is a directory"]),
    (["show", "{root}/tiny", "--out", "{root}/file/x.png"], 2, ["--out", "is a file"]),
    (["train", "cnn", "--out", "{root}"], 2, ["--out", "is a directory"]),
    (["train", "rl", "--out", "{root}/file/p.pt"], 2, ["--out", "is a file"]),
    (["grid", "--out", "{root}/file"], 2, ["--out", "is a file"]),
    (["eval-dist", "--regressor", "sgn", "--model", "{root}/sgn.pt", "--out", "{root}/file"], 2,
     ["--out", "is a file"]),
    (["data", "synth", "--out", "{root}/file"], 2, ["--out", "is a file"]),
    (["data", "fit-poses", "--labels", "icvl:/x", "--out", "{root}"], 2, ["--out", "directory"]),
    # frame counts: an explicit count larger than the data is refused
    (["run", *FOREST, "--data", "{root}/tiny", "--frames", "5", "--out", "{root}/r"], 2,
     ["--frames 5", "3 frames"]),
    (["grid", "--data", "{root}/tiny", "--frames", "5", "--out", "{root}/g"], 2,
     ["--frames 5", "3 frames"]),
    (["eval-dist", "--regressor", "sgn", "--model", "{root}/sgn.pt", "--data", "{root}/tiny",
      "--frames", "4", "--out", "{root}/e"], 2, ["--frames 4", "3 frames"]),
    (["train", "forest", "--data", "{root}/tiny", "--frames", "4", "--out", "{root}/m.npz"], 2,
     ["--frames 4", "3 frames"]),
    (["show", "{root}/tiny", "--index", "3", "--out", "{root}/s.png"], 2, ["--index 3"]),
]
# fmt: on


@pytest.mark.parametrize(("argv", "code", "words"), USAGE)
def test_bad_command_lines_fail_at_once_with_one_line(argv, code, words, root, capsys):
    if "forest" in argv:
        forest()
    before = sorted(p.name for p in root.iterdir())
    assert main([a.format(root=root) for a in argv]) == code
    err = one_line(capsys)
    for word in words:
        assert word in err, err
    assert ".tmp" not in err
    assert sorted(p.name for p in root.iterdir()) == before  # nothing written


def test_run_refuses_an_earlier_run_without_force(root, tmp_path, capsys):
    forest()
    out = tmp_path / "run"
    argv = ["run", *FOREST, "--data", str(root / "tiny"), "--frames", "2", "--out", str(out),
            "--quiet"]  # fmt: skip
    assert main(argv) == 0
    first = (out / "metrics.json").read_bytes()
    capsys.readouterr()
    assert main(argv) == 2
    err = one_line(capsys)
    assert "--force" in err and str(out) in err and "metrics.json" in err
    assert (out / "metrics.json").read_bytes() == first  # the earlier run is untouched
    assert main([*argv, "--seed", "1", "--force"]) == 0
    assert json.loads((out / "metrics.json").read_text())["config"]["seed"] == 1


def test_grid_says_it_resumes(root, tmp_path, capsys):
    forest()
    argv = ["grid", "--variants", "HierForest", "--no-sweep", "--data", str(root / "tiny"),
            "--out", str(tmp_path / "g"), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert "resuming" not in capsys.readouterr().err
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "resuming" in err and "kept HierForest" in err


# --- defaults that adapt ---------------------------------------------------------------
def test_frame_defaults_adapt_to_a_small_data_set(root, tmp_path, capsys):
    """Without --frames a command takes every frame, up to its default (3 < 100 here)."""
    forest()
    out = tmp_path / "run"
    assert main(["run", *FOREST, "--data", str(root / "tiny"), "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "metrics.json").read_text())["frames"] == 3
    out = tmp_path / "dist"
    assert main(["eval-dist", "--regressor", "sgn", "--model", str(root / "sgn.pt"), "--data",
                 str(root / "tiny"), "--samples", "1,2", "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["frames"] == 3
    assert main(["grid", "--variants", "HierForest", "--no-sweep", "--data", str(root / "tiny"),
                 "--out", str(tmp_path / "grid"), "--quiet"]) == 0  # fmt: skip
    assert "on 3 frames" in capsys.readouterr().err


# --- frames without a hand -------------------------------------------------------------
def _with_bad_frames(directory, bad):
    """A 4-frame shard set whose frames ``bad`` (index -> 'zero' | 'wall' | 'speck') lack a hand."""
    frames = list(generate_frames(4, SyntheticConfig(), 11))
    for i, kind in bad.items():
        depth = np.zeros_like(frames[i].depth)
        if kind == "wall":
            depth[:] = 800.0
        elif kind == "speck":
            depth[100:103, 150:153] = 600.0
        frames[i] = dataclasses.replace(frames[i], depth=depth)
    write_shard(directory / "shard-00000.npz", frames)
    write_dataset_index(directory, [("shard-00000.npz", 4)], frames[0].camera)
    return frames


@pytest.mark.parametrize("kind", ["zero", "wall", "speck"])
def test_hand_problem_names_what_is_missing(kind, tmp_path):
    frames = _with_bad_frames(tmp_path, {1: kind})
    assert hand_problem(frames[0]) is None
    reason = hand_problem(frames[1])
    assert reason is not None
    assert {"zero": "no valid pixel", "wall": "wall", "speck": "valid depth pixels"}[kind] in reason


def test_every_synthetic_view_has_a_hand():
    for view in ("third", "ego", "full"):
        frames = generate_frames(20, SyntheticConfig(view=view, forearm=view == "ego"), 2)
        assert all(hand_problem(f) is None for f in frames)


def test_run_skips_frames_without_a_hand_by_name(tmp_path, capsys):
    forest()
    data = tmp_path / "bad"
    data.mkdir()
    _with_bad_frames(data, {1: "zero", 2: "wall"})
    out = tmp_path / "run"
    assert main(["run", *FOREST, "--data", str(data), "--out", str(out), "--quiet"]) == 0
    captured = capsys.readouterr()
    warnings = captured.err.strip().splitlines()
    assert len(warnings) == 2
    assert f"frame 1 of {data} skipped" in warnings[0] and "no valid pixel" in warnings[0]
    assert f"frame 2 of {data} skipped" in warnings[1] and "wall" in warnings[1]
    assert "2 skipped" in captured.out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["skipped_frames"] == [1, 2] and metrics["frames"] == 2
    assert np.isfinite(metrics["mean_error_mm"])
    lines = [line.split() for line in (out / "predictions_uvd.txt").read_text().splitlines()]
    assert len(lines) == 4 and all(len(line) == 63 for line in lines)
    assert all(v == "nan" for v in lines[1] + lines[2])
    assert all(np.isfinite(float(v)) for v in lines[0] + lines[3])


def test_run_fails_when_every_frame_lacks_a_hand(tmp_path, capsys):
    forest()
    data = tmp_path / "bad"
    data.mkdir()
    _with_bad_frames(data, dict.fromkeys(range(4), "zero"))
    assert main(["run", *FOREST, "--data", str(data), "--out", str(tmp_path / "o"),
                 "--quiet"]) == 1  # fmt: skip
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 5 and all("skipped" in line for line in lines[:4])
    assert lines[-1].startswith("handsearch: error:") and "every one of the 4 frames" in lines[-1]
    assert not (tmp_path / "o" / "metrics.json").exists()


# --- speed: steady state and warm-up apart ----------------------------------------------
def test_speed_is_the_steady_state_after_the_first_batch():
    run = PipelineRun([object()] * 10, {}, seconds=5.0, first_batch_seconds=3.0,
                      first_batch_frames=2)  # fmt: skip
    assert run.steady and run.fps == pytest.approx(8 / 2.0)
    single = dataclasses.replace(run, first_batch_frames=10, first_batch_seconds=5.0)
    assert not single.steady and single.fps == pytest.approx(10 / 5.0)


def test_run_reports_the_steady_speed_and_the_warm_up(root, tmp_path, capsys):
    forest()
    out = tmp_path / "run"
    assert main(["run", *FOREST, "--data", str(root / "tiny"), "--batch", "1", "--out",
                 str(out), "--quiet"]) == 0  # fmt: skip
    speed = next(line for line in capsys.readouterr().out.splitlines() if "speed" in line)
    assert "steady; first batch" in speed and "incl. compilation" in speed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["warmup_s"] > 0 and metrics["fps"] > 0
    assert metrics["ms_per_frame"] == pytest.approx(1000 / metrics["fps"])
