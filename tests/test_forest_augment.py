"""Forests trained with image augmentation: the copies move image and joints alike, the
copies are the CNNs' transform, training stays deterministic, ``augment=0`` is the
forest of before, and bad values of the option are refused by name."""

import json

import numpy as np
import pytest
import torch

from handsearch.cli import main
from handsearch.data.synthetic import SyntheticConfig, generate_frames, synthesize
from handsearch.regressors import CropBatch, HierForest, HolisticForest
from handsearch.regressors import forest as forest_module
from handsearch.regressors.augment import augmented_copies
from handsearch.regressors.forest import Forest, _random_offsets, depth_features
from handsearch.regressors.training import TrainConfig, augment_batch

SMALL = {"trees": 2, "depth": 6, "features": 40}


@pytest.fixture(scope="module")
def crops():
    return CropBatch.from_frames(generate_frames(24, SyntheticConfig(view="third"), seed=11))


def _read(images: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-pixel values ``(n, J)`` of ``images (n, S, S)`` at crop uv ``(n, J, 2)``."""
    size = images.shape[1]
    col = np.clip(np.floor((uv[..., 0] + 1) * 0.5 * size).astype(int), 0, size - 1)
    row = np.clip(np.floor((uv[..., 1] + 1) * 0.5 * size).astype(int), 0, size - 1)
    return images[np.arange(len(images))[:, None], row, col]


def test_markers_at_the_joints_land_at_the_transformed_joints():
    """A blob of its own value at each joint is read back at the joint's new uv."""
    rng = np.random.default_rng(0)
    n, size = 40, 64
    grid = np.array([[-0.4, -0.4], [0.4, -0.4], [0.0, 0.0], [-0.4, 0.4], [0.4, 0.4]])
    uv = grid[None] + rng.uniform(-0.1, 0.1, (n, 5, 2))
    joints = np.concatenate([uv, rng.uniform(-0.5, 0.5, (n, 5, 1))], axis=2).astype(np.float32)
    images = np.ones((n, size, size), np.float32)
    markers = (-0.9 + 0.2 * np.arange(5)).astype(np.float32)
    for i in range(n):
        for j in range(5):
            c, r = (np.floor((uv[i, j] + 1) * 0.5 * size)).astype(int)
            images[i, r - 1 : r + 2, c - 1 : c + 2] = markers[j]
    out, moved = augmented_copies(images, joints, 2, seed=4)
    assert out.shape == (3 * n, size, size) and moved.shape == (3 * n, 5, 3)
    np.testing.assert_array_equal(out[:n], images)  # the originals come first, untouched
    np.testing.assert_array_equal(moved[:, :, 2], np.tile(joints[:, :, 2], (3, 1)))  # depth kept
    assert np.abs(moved[n:, :, :2] - np.tile(joints[:, :, :2], (2, 1, 1))).max() > 0.05
    read = _read(out, moved[..., :2])  # markers differ by 0.2: each joint finds its own
    np.testing.assert_allclose(read, np.broadcast_to(markers, (3 * n, 5)), atol=1e-6)


def test_augmented_depth_at_a_joint_matches_as_in_the_original(crops):
    """On rendered hands the depth read at a joint's new uv is the depth read before.

    Against the joint's depth, the crop says at the transformed joint what it said at
    the original one (nearest-neighbour warping: up to a pixel's shift at an edge); the
    untransformed labels on the warped crops miss the hand's thin parts.
    """
    images, joints = crops.images, crops.joints
    out, moved = augmented_copies(images, joints, 1, seed=2)
    n = len(images)
    before = _read(images, joints[..., :2]) - joints[..., 2]
    after = _read(out[n:], moved[n:, :, :2]) - moved[n:, :, 2]
    unmoved = _read(out[n:], joints[..., :2]) - joints[..., 2]
    assert np.median(np.abs(before)) < 0.1  # the surface within ~12 mm of the joint
    assert np.mean(np.abs(after - before) < 0.02) > 0.75
    assert np.mean(np.abs(unmoved - before) < 0.02) < 0.4
    assert np.mean(np.abs(unmoved)) > 2 * np.mean(np.abs(after))


def test_the_copies_are_the_cnn_augmentation(crops):
    """One copy equals the CNNs' mini-batch augmentation with the same generator seed."""
    out, moved = augmented_copies(crops.images, crops.joints, 1, seed=9)
    images = torch.from_numpy(crops.images[:, None])
    warped, joints = augment_batch(images, torch.from_numpy(crops.joints), TrainConfig(),
                              torch.Generator().manual_seed(9))  # fmt: skip
    n = len(crops)
    np.testing.assert_array_equal(out[n:], warped[:, 0].numpy())
    np.testing.assert_array_equal(moved[n:], joints.numpy())


def _tables(model) -> dict[str, np.ndarray]:
    return {f"{k}/{f}": getattr(v, f) for k, v in model.forests_.items() for f in Forest.FIELDS}


def _same(a, b) -> bool:
    ta, tb = _tables(a), _tables(b)
    return ta.keys() == tb.keys() and all(np.array_equal(ta[k], tb[k]) for k in ta)


@pytest.mark.parametrize("cls", [HolisticForest, HierForest])
def test_augmented_training_is_deterministic_and_adds_the_copies(cls, crops):
    a = cls(augment=2, seed=3, **SMALL).fit(crops)
    b = cls(augment=2, seed=3, **SMALL).fit(crops)
    assert _same(a, b)
    assert not _same(a, cls(augment=2, seed=4, **SMALL).fit(crops))
    assert not _same(a, cls(augment=2, seed=3, **SMALL).fit(crops, np.random.default_rng(8)))
    key = "all" if cls is HolisticForest else "palm"
    targets = a.forests_[key].targets
    assert len(targets) == 3 * len(crops)
    n, cols = len(crops), targets.shape[1]
    np.testing.assert_array_equal(targets[:n], crops.joints.reshape(n, -1)[:, :cols])


def test_no_copies_is_the_forest_of_before(crops):
    """``augment=0`` grows exactly the trees of the code without augmentation."""
    model = HolisticForest(augment=0, seed=5, **SMALL).fit(crops)
    rng = np.random.default_rng(5)
    n = len(crops)
    offsets = _random_offsets(rng, SMALL["features"], 0.8)
    x = depth_features(crops.images, np.arange(n), np.zeros((n, 2)),
                       np.broadcast_to(np.eye(2), (n, 2, 2)), offsets)  # fmt: skip
    before = Forest.fit(x, crops.joints.reshape(n, -1), offsets, trees=2, depth=6, min_leaf=5,
                        seed=5, bootstrap=True)  # fmt: skip
    assert all(np.array_equal(getattr(model.forests_["all"], f), getattr(before, f))
               for f in Forest.FIELDS)  # fmt: skip
    hier = HierForest(seed=5, **SMALL).fit(crops)
    assert _same(hier, HierForest(augment=0, seed=5, **SMALL).fit(crops))


def test_features_in_chunks_are_the_features_at_once(crops, monkeypatch):
    monkeypatch.setattr(forest_module, "_FEATURE_CHUNK", 7)
    n = len(crops)
    rng = np.random.default_rng(1)
    refs, rots = rng.uniform(-0.3, 0.3, (n, 2)), forest_module.rotation_2d(rng.normal(0, 1, n))
    offsets = _random_offsets(rng, 30, 0.4)
    np.testing.assert_array_equal(
        forest_module._training_features(crops.images, refs, rots, offsets),
        depth_features(crops.images, np.arange(n), refs, rots, offsets),
    )


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2", None])
@pytest.mark.parametrize("cls", [HolisticForest, HierForest])
def test_bad_augment_is_refused_naming_the_option(cls, bad):
    with pytest.raises(ValueError, match=r"augment must be a whole number >= 0") as info:
        cls(augment=bad)
    assert repr(bad) in str(info.value)


def test_a_saved_forest_keeps_its_option_and_older_files_load(crops, tmp_path):
    path = tmp_path / "f.npz"
    HolisticForest(augment=1, **SMALL).fit(crops).save(path)
    assert HolisticForest.load(path).augment == 1
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays["meta"].tobytes().decode())
    del meta["options"]["augment"]  # a file written before the option existed
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    assert HolisticForest.load(tmp_path / "old.npz").augment == 0


def test_train_forest_writes_the_copies_into_the_card(tmp_path, capsys):
    synthesize(tmp_path / "tiny", 6, SyntheticConfig(view="third"), seed=5)
    base = ["train", "forest-holistic", "--data", str(tmp_path / "tiny"), "--quiet"]
    assert main([*base, "--out", str(tmp_path / "a.npz")]) == 0
    card = json.loads((tmp_path / "a.npz.card.json").read_text())
    assert card["options"]["augment"] == 1  # the command line's default
    assert card["options"]["rotate_deg"] == 30.0 and card["options"]["scale"] == [0.9, 1.1]
    model = HolisticForest.load(tmp_path / "a.npz")
    assert model.augment == 1 and len(model.forests_["all"].targets) == 2 * 5
    assert main([*base, "--augment", "0", "--out", str(tmp_path / "b.npz")]) == 0
    card = json.loads((tmp_path / "b.npz.card.json").read_text())
    assert card["options"]["augment"] == 0 and "rotate_deg" not in card["options"]
    assert len(HolisticForest.load(tmp_path / "b.npz").forests_["all"].targets) == 5
    flags = ["--trees", "2", "--depth", "4", "--min-leaf", "2"]
    assert main([*base, *flags, "--out", str(tmp_path / "c.npz")]) == 0
    card = json.loads((tmp_path / "c.npz.card.json").read_text())
    assert [card["options"][k] for k in ("trees", "depth", "min_leaf")] == [2, 4, 2]
    model = HolisticForest.load(tmp_path / "c.npz")
    assert (model.trees, model.depth, model.min_leaf) == (2, 4, 2)
