import numpy as np
import pytest

from handsearch.camera import Camera
from handsearch.data.shards import ShardError
from handsearch.data.synthetic import (
    SensorModel,
    SyntheticConfig,
    generate_frames,
    synthesize,
    view_rotation,
)
from handsearch.render import visibility_from_parts


def test_same_seed_same_arrays():
    cfg = SyntheticConfig(view="third")
    a = list(generate_frames(3, cfg, seed=4))
    b = list(generate_frames(3, cfg, seed=4))
    c = list(generate_frames(3, cfg, seed=5))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.joints, y.joints)
        np.testing.assert_array_equal(x.parts, y.parts)
    assert not np.array_equal(a[0].depth, c[0].depth)
    # frame i does not depend on the frames before it
    np.testing.assert_array_equal(next(generate_frames(1, cfg, seed=4, start=2)).depth, a[2].depth)


@pytest.mark.parametrize("view", ["third", "ego", "full"])
@pytest.mark.parametrize("camera", ["icvl", "nyu"])
def test_hand_lies_inside_the_image(view, camera):
    cam = Camera.preset(camera)
    for frame in generate_frames(4, SyntheticConfig(view=view, camera=cam), seed=1):
        uvd = frame.joints_uvd()
        assert np.all(uvd[:, 0] > 0) and np.all(uvd[:, 0] < cam.width - 1)
        assert np.all(uvd[:, 1] > 0) and np.all(uvd[:, 1] < cam.height - 1)
        fg = frame.depth > 0
        assert fg.sum() > 300
        assert not (fg[0].any() or fg[-1].any() or fg[:, 0].any() or fg[:, -1].any())


def test_sensor_model_quantises_drops_and_labels_only_measured_pixels(third_frames):
    for frame in third_frames[:3]:
        fg = frame.depth > 0
        np.testing.assert_array_equal(frame.depth[fg], np.round(frame.depth[fg]))
        np.testing.assert_array_equal(frame.parts >= 0, fg)
    clean = np.zeros((20, 20), np.float32)
    clean[5:15, 5:15] = 400
    parts = np.where(clean > 0, 3, -1).astype(np.int8)
    noisy, _ = SensorModel(missing=0.5, edge_missing=1.0).apply(
        clean, parts, np.random.default_rng(0)
    )
    assert (noisy > 0).sum() < 0.6 * (clean > 0).sum()
    assert not (noisy[5] > 0).any()  # the silhouette's edge row is all dropped


def test_stored_visibility_matches_the_part_labels(third_frames):
    for frame in third_frames[:3]:
        again = visibility_from_parts(frame.parts, frame.depth, frame.camera, frame.shape)
        np.testing.assert_array_equal(again, frame.visible)


def test_ego_view_is_markedly_more_occluded():
    def rate(view):
        frames = generate_frames(40, SyntheticConfig(view=view), seed=11)
        return np.mean([1 - f.visible[6:].mean() for f in frames])

    third, ego = rate("third"), rate("ego")
    assert ego > 0.15 and ego > 5 * third


def test_views_are_rotations():
    rng = np.random.default_rng(0)
    for view in ("third", "ego", "full"):
        r = view_rotation(view, rng)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="known views: third, ego, full"):
        SyntheticConfig(view="side")


def test_synthesize_is_resumable_and_checks_its_recipe(tmp_path):
    cfg = SyntheticConfig(view="third")
    ds = synthesize(tmp_path, 5, cfg, seed=2, shard_size=2)
    assert len(ds) == 5 and sorted(p.name for p in tmp_path.glob("shard-*.npz")) == [
        "shard-00000.npz",
        "shard-00001.npz",
        "shard-00002.npz",
    ]
    before = ds[3].depth.copy()
    (tmp_path / "shard-00001.npz").write_bytes(b"truncated")
    again = synthesize(tmp_path, 5, cfg, seed=2, shard_size=2)
    np.testing.assert_array_equal(again[3].depth, before)
    with pytest.raises(ShardError, match="other settings"):
        synthesize(tmp_path, 5, SyntheticConfig(view="ego"), seed=2, shard_size=2)
    with pytest.raises(ValueError, match="--frames must be >= 1"):
        synthesize(tmp_path / "x", 0, cfg)
