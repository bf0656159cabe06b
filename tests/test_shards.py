import json
import zipfile

import numpy as np
import pytest

from handsearch.data.shards import (
    ShardDataset,
    ShardError,
    read_shard,
    write_dataset_index,
    write_shard,
)


def rewrite(path, **changes):
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    np.savez(path, **arrays)


@pytest.fixture
def shard(tmp_path, third_frames):
    path = tmp_path / "shard-00000.npz"
    write_shard(path, third_frames[:3])
    return path


def test_round_trip_keeps_every_array(shard, third_frames):
    frames = read_shard(shard)
    assert len(frames) == 3
    for a, b in zip(frames, third_frames):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.visible, b.visible)
        np.testing.assert_array_equal(a.parts, b.parts)
        np.testing.assert_allclose(a.shape.thickness, b.shape.thickness, rtol=1e-6)
        assert a.camera == b.camera
    with np.load(shard) as npz:
        assert npz["depth"].dtype == np.float32 and npz["parts"].dtype == np.int8
        assert npz["camera"].shape == (4,)


def test_missing_key_is_named(shard):
    rewrite(shard, visible=None)
    with pytest.raises(ShardError, match=r"shard-00000.npz: missing key\(s\) visible"):
        read_shard(shard)


def test_wrong_dtype_is_named(shard):
    with np.load(shard) as npz:
        depth = npz["depth"].astype(np.float64)
    rewrite(shard, depth=depth)
    with pytest.raises(ShardError, match=r"key 'depth' has dtype float64, expected float32"):
        read_shard(shard)


def test_wrong_shape_is_named(shard):
    rewrite(shard, joints=np.zeros((3, 16, 3), np.float32))
    with pytest.raises(
        ShardError, match=r"key 'joints' has shape \(3, 16, 3\), expected \(3, 21, 3\)"
    ):
        read_shard(shard)


def test_nan_joints_are_refused(shard):
    with np.load(shard) as npz:
        joints = npz["joints"].copy()
    joints[1, 4, 2] = np.nan
    rewrite(shard, joints=joints)
    with pytest.raises(ShardError, match=r"key 'joints' contains NaN"):
        read_shard(shard)


def test_truncated_and_foreign_files(shard, tmp_path):
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(ShardError, match=r"not a readable \.npz shard"):
        read_shard(shard)
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(ShardError, match=r"notes\.npz"):
        read_shard(text)
    with pytest.raises(ShardError, match="not found"):
        read_shard(tmp_path / "absent.npz")


def test_pickled_objects_are_not_loaded(shard):
    rewrite(shard, depth=np.array([object()], dtype=object))
    with pytest.raises(ShardError, match="not a readable"):
        read_shard(shard)


def test_bad_camera_is_refused(shard):
    rewrite(shard, camera=np.array([-1, 240, 160, 120], np.float64))
    with pytest.raises(ShardError, match=r"key 'camera' is not a valid camera"):
        read_shard(shard)


def test_dataset_directory(tmp_path, third_frames):
    write_shard(tmp_path / "a.npz", third_frames[:3])
    write_shard(tmp_path / "b.npz", third_frames[3:5])
    write_dataset_index(tmp_path, [("a.npz", 3), ("b.npz", 2)], third_frames[0].camera)
    ds = ShardDataset(tmp_path)
    assert len(ds) == 5
    np.testing.assert_array_equal(ds[4].depth, third_frames[4].depth)
    np.testing.assert_array_equal(ds[-5].joints, third_frames[0].joints)
    assert len(list(ds)) == 5
    with pytest.raises(IndexError, match="out of range for 5 frames"):
        ds[5]
    index = json.loads((tmp_path / "dataset.json").read_text())
    index["shards"][1]["frames"] = 7
    (tmp_path / "dataset.json").write_text(json.dumps(index))
    with pytest.raises(ShardError, match=r"dataset\.json says 7"):
        ShardDataset(tmp_path)[4]


def test_random_access_over_a_few_shards_decodes_each_once(tmp_path, third_frames, monkeypatch):
    """An environment drawing frames from two shards at random must not decompress a
    shard on every draw: the last CACHED_SHARDS shards read stay decoded."""
    import handsearch.data.shards as shards

    names = [f"s{k}.npz" for k in range(shards.CACHED_SHARDS + 1)]
    for k, name in enumerate(names):
        write_shard(tmp_path / name, third_frames[k : k + 1])
    write_dataset_index(tmp_path, [(name, 1) for name in names], third_frames[0].camera)
    reads = []
    real = shards.read_shard
    monkeypatch.setattr(shards, "read_shard", lambda path, **kw: reads.append(path.name)
                        or real(path, **kw))  # fmt: skip
    ds = ShardDataset(tmp_path)
    for index in [0, 1, 0, 1, 1, 0, 2, 3, 0]:  # within the cache: each shard read once
        np.testing.assert_array_equal(ds[index].depth, third_frames[index].depth)
    assert reads == names[:4]
    ds[4]  # one shard too many: the least recently used (shard 1) goes
    ds[0]
    ds[1]
    assert reads == [*names[:4], names[4], names[1]]


def test_not_a_dataset_directory(tmp_path):
    with pytest.raises(ShardError, match=r"no dataset\.json"):
        ShardDataset(tmp_path)
    (tmp_path / "dataset.json").write_text("{broken")
    with pytest.raises(ShardError, match="not valid JSON"):
        ShardDataset(tmp_path)


def test_writes_leave_no_temporary_files(tmp_path, third_frames):
    write_shard(tmp_path / "x.npz", third_frames[:1])
    assert [p.name for p in tmp_path.iterdir()] == ["x.npz"]
    assert zipfile.is_zipfile(tmp_path / "x.npz")
