"""HierCNN's test-time rotations: the mean over turned inputs, plumbed to build and run."""

import math

import numpy as np
import pytest
import torch

from handsearch.cli import main
from handsearch.data.sources import load_frames
from handsearch.hand import LAYERS
from handsearch.hand.skeleton import FINGERS
from handsearch.localize import RefinedCenters
from handsearch.regressors import Context, CropBatch
from handsearch.regressors.augment import warp_images, warp_joints
from handsearch.regressors.cnn import ROTATION_DEG, HierCNN
from handsearch.regressors.inputs import in_plane_angle
from handsearch.regressors.zoo import default_model_path, load_regressor
from handsearch.search import build

torch.set_num_threads(1)

shipped = pytest.mark.skipif(not default_model_path("cnn").is_file(), reason="no shipped cnn")


@pytest.fixture(scope="module")
def test_crops():
    frames = list(load_frames("synthetic:third:test", 40))
    centers = RefinedCenters().centers(frames, range(len(frames)))
    return frames, CropBatch.from_frames(frames, centers=centers)


def _copy(rotations: int) -> HierCNN:
    model = load_regressor("cnn")
    turned = HierCNN(width=model.width, b=model.b, b0=model.b0, norm=model.norm,
                     rotations=rotations)  # fmt: skip
    turned.net_, turned.std_ = model.net_, model.std_
    return turned


@shipped
def test_each_layer_is_the_mean_of_its_estimates_at_the_turned_angles(test_crops):
    _, batch = test_crops
    n, model = 6, _copy(3)
    batch = batch.subset(range(n))
    angles = [math.radians(a) for a in (-ROTATION_DEG, 0.0, ROTATION_DEG)]
    np.testing.assert_allclose(model.angles().numpy(), angles, rtol=1e-6)
    net, x = model.net_, torch.from_numpy(batch.images)[:, None]
    with torch.no_grad():
        palms = []
        for a in angles:
            turn = torch.full((n,), a)
            palms.append(warp_joints(net.palm_forward(warp_images(x, turn))[1], -turn).numpy())
    palm = np.asarray(model.propose(batch, Context(0)).mean).reshape(n, 6, 3)
    np.testing.assert_allclose(palm, np.mean(palms, 0), atol=1e-6)
    pose = np.zeros((n, 1, 21, 3))
    pose[:, 0, list(LAYERS[0])] = palm
    flat = torch.from_numpy(pose[:, 0].astype(np.float32))
    theta = torch.from_numpy(in_plane_angle(pose[:, 0])).float().repeat_interleave(5)
    parent = flat[:, [chain[0] for chain in FINGERS]].reshape(-1, 3)
    index, finger = torch.arange(n).repeat_interleave(5), torch.arange(5).repeat(n)
    with torch.no_grad():
        children = [net.finger_forward(x, index, parent, theta + a, finger, 1).numpy()
                    for a in angles]  # fmt: skip
    child = np.asarray(model.propose(batch, Context(1, pose)).mean).reshape(n * 5, 3)
    np.testing.assert_allclose(child, np.mean(children, 0), atol=1e-6)
    model.rotate_fingers = False  # the palm turned alone: the fingers' plain estimate
    plain = np.asarray(_copy(1).propose(batch, Context(1, pose)).mean).reshape(n * 5, 3)
    np.testing.assert_array_equal(np.asarray(model.propose(batch, Context(1, pose)).mean)
                                  .reshape(n * 5, 3), plain)  # fmt: skip


@shipped
def test_one_rotation_is_the_plain_network_and_three_are_more_accurate(test_crops):
    frames, batch = test_crops
    truth = np.stack([f.joints for f in frames])
    plain = load_regressor("cnn").predict(batch)
    np.testing.assert_array_equal(_copy(1).predict(batch), plain)
    errors = {k: np.linalg.norm(batch.to_xyz(_copy(k).predict(batch)) - truth, axis=-1).mean()
              for k in (1, 3)}  # fmt: skip
    assert errors[3] < errors[1] - 0.2, errors  # 10.9 -> 10.4 mm on the first 100 frames


def test_bad_rotations_are_refused_by_name():
    for bad in (0, -1, 1.5):
        with pytest.raises(ValueError, match="rotations must be an integer >= 1"):
            HierCNN(rotations=bad)


@shipped
def test_build_turns_a_copy_and_refuses_a_regressor_without_rotations():
    pipeline, _ = build("HierCNN", rotations=3)
    assert pipeline.regressor.rotations == 3 and pipeline.regressor.rotate_fingers
    searched, _ = build("HS_CO_P", rotations=3)  # the palm turned, not each chain's fingers
    assert searched.regressor.rotations == 3 and not searched.regressor.rotate_fingers
    assert load_regressor("cnn").rotations == 1  # the shared, loaded model is untouched
    with pytest.raises(ValueError, match="the forest regressor has no test-time rotations"):
        build("HS_FO_P", rotations=3)


@shipped
def test_run_records_its_rotations_and_refuses_them_for_a_forest_in_one_line(tmp_path, capsys):
    import json

    out = tmp_path / "run"
    assert main(["run", "--variant", "HierCNN", "--rotations", "3", "--frames", "2",
                 "--quiet", "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["config"]["rotations"] == 3
    capsys.readouterr()
    assert main(["run", "--variant", "HS_FO_P", "--rotations", "3", "--frames", "2",
                 "--quiet", "--out", str(tmp_path / "f")]) == 1  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no test-time rotations" in err, err


def test_rotated_regressors_are_the_ones_with_rotations():
    from handsearch.names import ROTATED_REGRESSORS
    from handsearch.regressors.zoo import REGRESSORS

    rotated = tuple(name for name, cls in REGRESSORS.items() if hasattr(cls(), "rotations"))
    assert ROTATED_REGRESSORS == rotated


@shipped
@pytest.mark.parametrize(
    ("args", "expected"),
    [(["--regressor", "cnn", "--optimizer", "pso"], 3),  # the pair's default: the palm turned
     (["--regressor", "cnn", "--optimizer", "pso", "--rotations", "1"], 1),
     (["--regressor", "forest", "--optimizer", "pso"], 1),  # no rotations to turn
     (["--variant", "HS_CO_P"], 1)],  # the thesis' variant as the thesis defines it
)  # fmt: skip
def test_run_turns_the_palm_three_ways_by_default_for_a_cnn_pair_only(tmp_path, args, expected):
    import json

    out = tmp_path / "run"
    assert main(["run", *args, "--N", "3", "--M", "4", "--frames", "1", "--quiet",
                 "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["config"]["rotations"] == expected
