import numpy as np
import pytest

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand import LAYERS
from handsearch.regressors import Context, CropBatch, HierForest, HolisticForest, Independent
from handsearch.regressors.forest import depth_features


@pytest.fixture(scope="module")
def crops():
    return CropBatch.from_frames(generate_frames(60, SyntheticConfig(view="third"), seed=5))


def layer_error(model, batch):
    pred = model.predict(batch)
    err = np.linalg.norm(batch.to_xyz(pred) - batch.to_xyz(batch.joints), axis=-1)
    return np.array([err[:, list(layer)].mean() for layer in LAYERS])


@pytest.mark.parametrize("cls", [HolisticForest, HierForest])
def test_tiny_forest_fits_its_training_frames(cls, crops):
    train = crops.subset(range(40))
    exact = {"parent_noise": 0.0, "angle_noise": 0.0} if cls is HierForest else {}
    loose = cls(trees=2, depth=2, min_leaf=10, features=60, bootstrap=False, **exact).fit(train)
    tight = cls(trees=2, depth=12, min_leaf=1, features=60, bootstrap=False, **exact).fit(train)
    assert layer_error(tight, train).mean() < 0.5 * layer_error(loose, train).mean()
    assert layer_error(tight, train).max() < 5.0  # leaves of one sample: memorised


@pytest.mark.parametrize("cls", [HolisticForest, HierForest])
def test_save_load_gives_identical_proposals(cls, crops, tmp_path):
    model = cls(trees=2, depth=8, features=50).fit(crops.subset(range(40)))
    path = tmp_path / "model.npz"
    model.save(path)
    again = cls.load(path)
    test = crops.subset(range(40, 60))
    fixed = np.repeat(test.joints[:, None].astype(np.float64), 3, axis=1)
    for layer in range(4):
        a = model.propose(test, Context(layer, fixed))
        b = again.propose(test, Context(layer, fixed))
        np.testing.assert_array_equal(a.sample(20, 1), b.sample(20, 1))
        assert a.batch_shape == (20, 3) and a.dim == 3 * len(LAYERS[layer])


def test_hierarchical_proposals_follow_the_fixed_parents(crops):
    model = HierForest(trees=2, depth=10, features=80).fit(crops.subset(range(40)))
    test = crops.subset(range(40, 50))
    fixed = np.repeat(test.joints[:, None].astype(np.float64), 2, axis=1)
    fixed[:, 1, :, 0] += 0.2  # the second chain's whole pose shifted right
    prop = model.propose(test, Context(1, fixed))
    assert isinstance(prop, Independent)
    mean = prop.mean.reshape(10, 2, 5, 3)
    shift = mean[:, 1, :, 0] - mean[:, 0, :, 0]
    assert np.median(shift) > 0.1
    with pytest.raises(ValueError, match="needs the joints fixed"):
        model.propose(test, Context(2))


def test_features_are_rotated_depth_differences():
    images = np.ones((1, 8, 8), np.float32)
    images[0, 2, 5] = -0.5  # pixel centre (u, v) = (0.375, -0.375) in normalised units
    offsets = np.array([[[0.375, -0.375], [0.0, 0.0]]])
    refs = np.zeros((2, 2))
    rot90 = np.array([[0.0, -1.0], [1.0, 0.0]])
    rots = np.stack([np.eye(2), rot90 @ rot90.T])
    f = depth_features(images, np.zeros(2, int), refs, rots, offsets)
    np.testing.assert_allclose(f[:, 0], [-1.5, -1.5])
    f = depth_features(images, np.zeros(1, int), refs[:1], rot90[None], offsets)
    assert f[0, 0] == 0.0  # the rotated probe misses the pixel


def test_bad_model_files(crops, tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable forest file"):
        HierForest.load(bad)
    path = tmp_path / "holistic.npz"
    HolisticForest(trees=1, depth=4, features=20).fit(crops.subset(range(20))).save(path)
    with pytest.raises(ValueError, match="holds a 'forest-holistic' model, not 'forest'"):
        HierForest.load(path)
    with pytest.raises(ValueError, match="not fitted"):
        HierForest().propose(crops, Context(0))
