"""Centre choice through the pipeline: HSO, run, grid, the environments and the command line."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from handsearch.cli import main
from handsearch.data.frame import Frame
from handsearch.data.synthetic import SyntheticConfig, generate_frames, synthesize
from handsearch.localize import (
    DEFAULT_LOCALIZER,
    CenterFileError,
    CenterRefiner,
    DepthCenters,
    LocalizerConfig,
    NoHandError,
    RefinedCenters,
    TruthCenters,
    reference_point,
    write_center_file,
)
from handsearch.localize.restarts import RESTART_RECIPE
from handsearch.regressors import CropBatch, HierForest
from handsearch.regressors.train_job import training_data
from handsearch.regressors.zoo import default_model_path
from handsearch.search import HSO
from handsearch.search.grid import Cell, _config, run_grid
from handsearch.search.run import run_pipeline

shipped = pytest.mark.skipif(
    not (DEFAULT_LOCALIZER.is_file() and default_model_path("forest").is_file()),
    reason="no shipped localizer or forest",
)


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="module")
def setup():
    frames = list(generate_frames(36, SyntheticConfig(view="third", forearm=True), seed=21))
    model = HierForest(trees=2, depth=8, features=80).fit(CropBatch.from_frames(frames[:30]))
    return model, frames[30:]


@pytest.fixture(scope="module")
def arm_data(tmp_path_factory):
    """A shard directory of 6 frames with a forearm, and a centre file of their reference points."""
    root = tmp_path_factory.mktemp("arm")
    config = SyntheticConfig(view="third", forearm=True)
    synthesize(root / "data", 6, config, seed=4, shard_size=6)
    frames = list(generate_frames(6, config, seed=4))
    refs = reference_point(np.stack([f.joints for f in frames]))
    uvd = np.stack([f.camera.xyz_to_uvd(r) for f, r in zip(frames, refs)])
    write_center_file(root / "centers.txt", uvd)
    write_center_file(root / "short.txt", uvd[:5])
    return root


def _uvd_file(path, frames):
    refs = TruthCenters().centers(frames, None)
    write_center_file(path, np.stack([f.camera.xyz_to_uvd(r) for f, r in zip(frames, refs)]))


def test_hso_crops_at_the_centres_it_is_given(setup, tmp_path):
    model, frames = setup
    depth = HSO(model, None, center="depth").estimate(frames, 0)
    same = HSO(model, None, center=DepthCenters()).estimate(frames, 0)
    for a, b in zip(depth, same):
        np.testing.assert_array_equal(a.pose, b.pose)
    refined = HSO(model, None).estimate(frames, 0)  # the default centre: the refiner's
    expected = HSO(model, None, center=RefinedCenters()).estimate(frames, 0)
    for a, b in zip(refined, expected):
        np.testing.assert_array_equal(a.pose, b.pose)
    truth = HSO(model, None, center="gt").estimate(frames, 0)
    path = tmp_path / "centers.txt"
    _uvd_file(path, frames)
    from_file = HSO(model, None, center=str(path)).estimate(frames, 0, indices=range(6))
    for a, b in zip(truth, from_file):  # the file holds the same centres, to 1e-4 px
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-2)
    assert any(not np.allclose(a.pose, b.pose) for a, b in zip(depth, truth))
    with pytest.raises(ValueError, match="indices in the data are needed"):
        HSO(model, None, center=str(path)).estimate(frames, 0)


def test_run_pipeline_tells_each_batch_its_frame_indices(setup, tmp_path):
    model, frames = setup
    path = tmp_path / "centers.txt"
    _uvd_file(path, frames)
    pipeline = HSO(model, None, center=str(path))
    run = run_pipeline(pipeline, frames, 6, batch=4)
    truth = HSO(model, None, center="gt").estimate(frames, 0)
    for a, b in zip(run.estimates, truth):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-2)


def test_a_grid_cell_records_its_centre_and_what_its_names_stand_for(tmp_path):
    cell = Cell("HierForest", 1, 1)
    config = _config(cell, "synthetic:third:test", 4, 0)
    assert config["center"] == "refined"
    assert set(config["inputs"]) == {"model", "localizer", "restarts", "data"}
    assert json.loads(config["inputs"]["restarts"]) == RESTART_RECIPE  # they decide centres too
    depth = _config(cell, "synthetic:third:test", 4, 0, "depth")
    assert depth["center"] == "depth" and not {"localizer", "restarts"} & set(depth["inputs"])
    plain = _config(cell, "synthetic:third:test:plain", 4, 0, "depth")
    assert plain["inputs"]["data"] != depth["inputs"]["data"]  # another recipe: not reused
    other = tmp_path / "other.pt"
    other.write_bytes(b"another refiner")
    assert _config(cell, "synthetic:third:test", 4, 0, f"refined:{other}")["inputs"][
        "localizer"] != config["inputs"]["localizer"]  # fmt: skip


def test_the_grid_refuses_a_centre_file_of_another_length_before_running(arm_data, tmp_path):
    with pytest.raises(CenterFileError, match="5 centres, but the data has 6 frames"):
        run_grid([Cell("HierForest", 1, 1)], str(arm_data / "data"), 2, tmp_path / "g",
                 center=str(arm_data / "short.txt"))  # fmt: skip
    assert not (tmp_path / "g" / "cells").exists()


# --- the command line -------------------------------------------------------------------------
def test_run_with_a_centre_file(arm_data, tmp_path):
    if not default_model_path("forest").is_file():
        pytest.skip("no shipped forest")
    out = tmp_path / "run"
    assert main(["run", "--variant", "HierForest", "--data", str(arm_data / "data"),
                 "--center", str(arm_data / "centers.txt"), "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["center"] == str(arm_data / "centers.txt")
    assert metrics["frames"] == 6


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--center", "middle"], 2, "--center 'middle': expected depth, refined"),
        (["--center", "{short}"], 1, "short.txt: 5 centres, but the data has 6 frames"),
        (["--center", "refined:{missing}"], 1, "no localizer model at"),
    ],
)
def test_bad_centres_on_the_command_line(arm_data, tmp_path, capsys, args, code, message):
    args = [a.format(short=arm_data / "short.txt", missing=tmp_path / "none.pt") for a in args]
    got = main(["run", "--variant", "HierForest", "--data", str(arm_data / "data"),
                "--out", str(tmp_path / "r"), "--quiet", *args])  # fmt: skip
    err = capsys.readouterr().err
    assert got == code and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r" / "metrics.json").exists()


def test_train_center_only_for_regressors(tmp_path, capsys):
    code = main(["train", "localizer", "--center", "gt", "--out", str(tmp_path / "l.pt")])
    assert code == 2 and "--center has no effect" in capsys.readouterr().err


def test_train_localizer_writes_the_model_and_its_card(tmp_path, capsys):
    out = tmp_path / "loc.pt"
    assert main(["train", "localizer", "--frames", "12", "--epochs", "1", "--out", str(out),
                 "--quiet", "--width", "4", "--no-norm"]) == 0  # fmt: skip
    card = json.loads((tmp_path / "loc.pt.card.json").read_text())
    assert card["model"] == "localizer" and card["training_data"]["frames"] == 12
    # the network flags given reach the file; the one not given keeps its default
    assert (card["options"]["width"], card["options"]["norm"], card["options"]["blocks"]) == (
        4, False, LocalizerConfig.blocks)  # fmt: skip
    refiner = CenterRefiner.load(out)
    assert (refiner.width, refiner.norm) == (4, False)
    assert "held-out centre error median" in capsys.readouterr().out


@shipped
def test_run_with_refined_centres(arm_data, tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--variant", "HierForest", "--data", str(arm_data / "data"),
                 "--center", "refined", "--frames", "2", "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["config"]["center"] == "refined"


# --- the environments -------------------------------------------------------------------------
@shipped
@pytest.mark.parametrize("env_id", ["handsearch/HierarchicalPose-v0", "handsearch/PoseRefine-v0"])
def test_environments_pass_the_checker_with_refined_centres(env_id, arm_data):
    import handsearch.envs  # noqa: F401

    env = gym.make(env_id, data=str(arm_data / "data"), frames=3, center="refined")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    vector = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point",
                          data=str(arm_data / "data"), frames=3, center="refined")  # fmt: skip
    obs, _ = vector.reset(seed=0)
    assert obs["depth"].shape == (2, 64, 64)


@pytest.mark.parametrize(
    ("center", "error", "match"),
    [("middle", ValueError, "unknown center 'middle'"), (3, TypeError, "center must be"),
     ("{short}", CenterFileError, "5 centres, but the data has 6 frames")],
)  # fmt: skip
def test_environments_refuse_a_bad_center_by_name(arm_data, center, error, match):
    from handsearch.envs import HierarchicalPoseEnv

    if isinstance(center, str):
        center = center.format(short=arm_data / "short.txt")
    with pytest.raises(error, match=match):
        HierarchicalPoseEnv(data=str(arm_data / "data"), center=center)


class _NoHandAt:
    """Truth centres, except that frame ``bad`` of the data has no hand at its centre."""

    name = "no-hand-at"

    def __init__(self, bad: int) -> None:
        self.bad = bad

    def centers(self, frames, indices):
        if self.bad in list(indices):
            raise NoHandError(f"frame {self.bad}: no hand")
        return TruthCenters().centers(frames, indices)


def test_training_leaves_out_frames_with_no_hand_at_their_centre_and_counts_them(arm_data):
    data = str(arm_data / "data")
    whole, source = training_data(data, 0, quiet=True, center=TruthCenters())
    assert len(whole) == 6 and source["skipped_frames"] == 0
    batch, source = training_data(data, 0, quiet=True, center=_NoHandAt(2))
    assert len(batch) == 5 and source["skipped_frames"] == 1
    np.testing.assert_array_equal(batch.images, whole.subset([0, 1, 3, 4, 5]).images)


def test_a_frame_whose_depth_crop_is_a_wall_is_kept_when_its_centre_finds_the_hand(setup):
    model, frames = setup
    frame = frames[0]
    depth = frame.depth.copy()
    near = float(depth[depth > 0].min()) - 150.0
    depth[depth == 0] = near  # a flat surface 150 mm nearer than the hand, all around it
    walled = Frame(depth, frame.camera, joints=frame.joints)
    skipped = []
    run = run_pipeline(HSO(model, None, center="depth"), [walled], 1,
                       on_skip=lambda i, why: skipped.append(why))  # fmt: skip
    assert run.estimates == [None] and "a wall or surface" in skipped[0]
    kept = run_pipeline(HSO(model, None, center="gt"), [walled], 1)
    assert kept.estimates[0] is not None and not kept.skipped
