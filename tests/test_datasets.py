"""Readers of ICVL, NYU, MSRA and BigHand: synthetic frames written in each format, read back."""

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image
from scipy.io import loadmat, savemat

from handsearch.camera import Camera
from handsearch.cli import main
from handsearch.data.convert import convert
from handsearch.data.datasets import (
    BIGHAND_JOINTS,
    ICVL_JOINTS,
    MSRA_JOINTS,
    NYU_EVAL_JOINTS,
    NYU_JOINTS,
    BigHandDataset,
    IcvlDataset,
    MsraDataset,
    NyuDataset,
    read_icvl_labels,
    read_nyu_labels,
    write_bighand,
    write_icvl,
    write_msra,
    write_nyu,
)
from handsearch.data.frame import Frame
from handsearch.data.predictions import FORMATS
from handsearch.data.shards import ShardDataset, ShardError
from handsearch.data.sources import DataSpec, open_labels, open_source, parse_spec
from handsearch.data.synthetic import SyntheticConfig, generate_frames

from _realdata import ICVL_GT, NYU_GT


def mirror(frame: Frame) -> Frame:
    """The mirror image (x -> -x) of a frame whose camera has cx = width / 2: a left hand."""
    cam = frame.camera
    assert 2 * cam.cx == cam.width
    depth = np.zeros_like(frame.depth)
    depth[:, 1:] = frame.depth[:, :0:-1]  # pixel u -> 2 cx - u
    parts = np.full_like(frame.parts, -1)
    parts[:, 1:] = frame.parts[:, :0:-1]
    joints = frame.joints * np.array([-1.0, 1.0, 1.0], np.float32)
    return Frame(depth, cam, joints, frame.visible, parts, frame.shape, None, dict(frame.meta))


def frames_for(camera: str, n: int, seed: int = 11) -> list[Frame]:
    return list(generate_frames(n, SyntheticConfig(camera=Camera.preset(camera)), seed=seed))


@pytest.fixture(scope="module")
def icvl_frames():
    return [mirror(f) for f in frames_for("icvl", 3)]  # ICVL's hands are left hands


@pytest.fixture(scope="module")
def nyu_frames():
    return frames_for("nyu", 2)


@pytest.fixture(scope="module")
def msra_frames():
    return frames_for("msra", 3)


@pytest.fixture(scope="module")
def bighand_frames():
    return frames_for("bighand", 2)


def assert_recovered(dataset, frames, *, completed_mm=None):
    """Same depth, the same labelled joints (to the text precision), plausible completion."""
    labelled = dataset.joint_map.labelled
    assert len(dataset) == len(frames)
    for got, want in zip(dataset, frames):
        np.testing.assert_array_equal(got.depth, want.depth)
        np.testing.assert_allclose(got.joints[labelled], want.joints[labelled], atol=0.01)
        assert got.camera == want.camera
        assert got.meta["labels"].shape == (dataset.joint_map.size, 3)
        np.testing.assert_array_equal(got.meta["labelled"], labelled)
        if completed_mm is not None:
            err = np.linalg.norm(got.joints[~labelled] - want.joints[~labelled], axis=-1)
            assert err.mean() < completed_mm
        hand = want.parts >= 0
        assert np.mean(got.parts[hand] == want.parts[hand]) > 0.85  # parts from the skeleton
        assert np.all(got.parts[got.depth == 0] == -1)
        assert np.mean(got.visible == want.visible) >= 0.9


def test_icvl_round_trip(tmp_path, icvl_frames):
    label_file = write_icvl(tmp_path / "Testing", icvl_frames)
    first = label_file.read_text().splitlines()[0].split()
    assert first[0] == "test_seq_1/image_0000.png" and len(first) == 1 + 16 * 3
    png = Image.open(tmp_path / "Testing" / "Depth" / "test_seq_1" / "image_0000.png")
    assert png.format == "PNG" and png.mode == "I;16"
    dataset = IcvlDataset(tmp_path)  # the ICVL root: finds Testing/test_seq_*.txt
    assert dataset.joint_map is ICVL_JOINTS and dataset.joint_map.mirrored
    assert_recovered(dataset, icvl_frames, completed_mm=8.0)
    assert IcvlDataset(label_file).source.startswith("icvl:")  # a label file works too


def test_nyu_round_trip_and_conventions(tmp_path, nyu_frames):
    mat = write_nyu(tmp_path / "test", nyu_frames, kinects=2)
    rgb = np.asarray(Image.open(tmp_path / "test" / "depth_1_0000001.png"))
    assert rgb.dtype == np.uint8 and rgb.shape == (480, 640, 3)
    np.testing.assert_array_equal(rgb[..., 1].astype(int) * 256 + rgb[..., 2], nyu_frames[0].depth)
    dataset = NyuDataset(tmp_path)  # root with test/
    assert_recovered(dataset, nyu_frames, completed_mm=8.0)
    # joint_xyz has y up; joint_uvd and joint_xyz describe the same joints
    data = loadmat(mat)
    cam = Camera.preset("nyu")
    np.testing.assert_allclose(
        data["joint_xyz"][0] * [1, -1, 1], cam.uvd_to_xyz(data["joint_uvd"][0]), atol=1e-9
    )
    savemat(mat, {"joint_xyz": data["joint_xyz"]})  # only joint_xyz: the reader flips y
    again = NyuDataset(tmp_path / "test", kinect=2)
    np.testing.assert_allclose(again.labels, dataset.labels, atol=1e-6)
    assert again.images[0].name == "depth_2_0000001.png"


def test_msra_round_trip_and_layout(tmp_path, msra_frames):
    write_msra(tmp_path, msra_frames[:2], subject="P0", gesture="TIP")
    joint_txt = write_msra(tmp_path, msra_frames[2:], subject="P0", gesture="1")
    lines = joint_txt.read_text().splitlines()
    assert lines[0] == "1" and len(lines[1].split()) == 63
    assert float(lines[1].split()[2]) < 0  # MSRA's z points away from the scene
    raw = (joint_txt.parent / "000000_depth.bin").read_bytes()
    width, height, left, top, right, bottom = struct.unpack("<6i", raw[:24])
    assert (width, height) == (320, 240) and len(raw) == 24 + 4 * (right - left) * (bottom - top)
    dataset = MsraDataset(tmp_path)
    # gestures in MSRA's order: 1 before TIP
    assert [p.parent.name for p in dataset.images] == ["1", "TIP", "TIP"]
    assert_recovered(dataset, [msra_frames[2], msra_frames[0], msra_frames[1]])
    assert dataset.joint_map is MSRA_JOINTS and dataset.joint_map.labelled.all()
    assert len(MsraDataset(tmp_path, "0")) == 3 and len(MsraDataset(tmp_path / "P0")) == 3


def test_bighand_round_trip(tmp_path, bighand_frames):
    path = write_bighand(tmp_path, bighand_frames)
    assert path.name == "Training_Annotation.txt"
    assert path.read_text().split()[0] == "image_D00000001.png"
    dataset = BigHandDataset(tmp_path)
    assert_recovered(dataset, bighand_frames)
    for got, want in zip(dataset, bighand_frames):
        np.testing.assert_allclose(got.joints, want.joints, atol=1e-3)


def test_frames_are_read_lazily(tmp_path, bighand_frames):
    write_bighand(tmp_path, bighand_frames)
    dataset = BigHandDataset(tmp_path)
    (tmp_path / "images" / "image_D00000002.png").write_bytes(b"gone")
    dataset[0]  # only frame 0's image is read
    with pytest.raises(ValueError, match=r"image_D00000002\.png"):
        dataset[1]


# --- the real label files -----------------------------------------------------------------
def test_real_icvl_labels_load_and_map():
    names, uvd = read_icvl_labels(ICVL_GT)
    assert names is None and uvd.shape == (1596, 16, 3)
    labels = open_labels(f"icvl:{ICVL_GT}")
    assert len(labels) == 1596 and labels.joint_map is ICVL_JOINTS
    np.testing.assert_allclose(labels.uvd(), uvd, atol=1e-9)
    ours = ICVL_JOINTS.to_ours(labels.xyz)
    assert np.isfinite(ours[:, ICVL_JOINTS.labelled]).all()
    assert np.isnan(ours[:, ~ICVL_JOINTS.labelled]).all()  # wrist and DIPs
    # the roots are rigid on the palm: MCPs (their distance to the palm centre hardly varies)
    root_to_palm = np.linalg.norm(labels.xyz[:, [4, 7, 10, 13]] - labels.xyz[:, :1], axis=-1)
    assert root_to_palm.std(axis=0).max() < 4.0
    assert 300 < labels.xyz[..., 2].mean() < 450


def test_real_nyu_labels_load_and_map():
    uvd = read_nyu_labels(NYU_GT)
    assert uvd.shape == (8252, 14, 3)
    labels = open_labels(f"nyu:{NYU_GT}")
    assert labels.joint_map is NYU_EVAL_JOINTS and labels.joint_map.size == 14
    assert NYU_EVAL_JOINTS.names[0] == "F1_KNU3_A" and NYU_EVAL_JOINTS.ours[0] == 20  # pinky tip
    assert NYU_EVAL_JOINTS.names[-1] == "PALM_3" and NYU_EVAL_JOINTS.ours[-1] == -1
    # our frame (fy > 0) is NYU's published frame (fy < 0) with y flipped
    published = FORMATS["nyu"].uvd_to_xyz(uvd)
    np.testing.assert_allclose(labels.xyz, published * [1, -1, 1], atol=1e-9)
    fingertip_to_pip = np.linalg.norm(labels.xyz[:, 6] - labels.xyz[:, 7], axis=-1)
    assert 35 < np.median(fingertip_to_pip) < 55  # index tip -> PIP


def test_joint_maps_are_consistent():
    for jm in (ICVL_JOINTS, NYU_JOINTS, NYU_EVAL_JOINTS, MSRA_JOINTS, BIGHAND_JOINTS):
        assert len(jm.names) == len(jm.ours) == jm.size
        assert np.isfinite(jm.proxy_weights[jm.mapped]).all()
        np.testing.assert_allclose(np.nansum(jm.proxy_weights, axis=1)[jm.mapped], 1.0)
    assert sorted(MSRA_JOINTS.ours) == list(range(21))
    assert BIGHAND_JOINTS.ours == tuple(range(21))
    assert [NYU_JOINTS.names[i] for i in (24, 25, 27, 29)] == [
        "TH_KNU3_A",
        "TH_KNU3_B",
        "TH_KNU2_B",
        "TH_KNU1_B",
    ]
    assert [NYU_JOINTS.ours[i] for i in (24, 25, 27, 29)] == [8, 7, 6, 1]


coords = st.floats(-150, 150, allow_nan=False)


@given(st.lists(st.tuples(coords, coords, st.floats(200, 900)), min_size=1, max_size=16))
def test_uvd_round_trips_in_each_convention(points):
    xyz = np.array(points)
    for fmt in FORMATS.values():
        uvd = fmt.camera.xyz_to_uvd(xyz)
        back = fmt.uvd_to_xyz(uvd)  # the data set's own convention
        flip = np.array([1.0, -1.0, 1.0]) if fmt.intrinsics[1] < 0 else np.ones(3)
        cam = fmt.camera
        exact = np.array_equal(np.abs(fmt.intrinsics), [cam.fx, cam.fy, cam.cx, cam.cy])
        # BigHand's preset rounds the published intrinsics to 0.01 px: up to ~0.02 mm here
        np.testing.assert_allclose(back * flip, xyz, atol=1e-6 if exact else 0.05)
        np.testing.assert_allclose(fmt.camera.uvd_to_xyz(uvd), xyz, atol=1e-6)


@given(st.lists(st.tuples(coords, coords, coords), min_size=21, max_size=21))
def test_joint_maps_round_trip(points):
    joints = np.array(points)
    for jm in (ICVL_JOINTS, NYU_EVAL_JOINTS, MSRA_JOINTS, BIGHAND_JOINTS):
        labels = jm.from_ours(joints)
        back = jm.to_ours(labels)
        np.testing.assert_allclose(back[jm.labelled], joints[jm.labelled], atol=1e-9)


# --- specs, sources and conversion --------------------------------------------------------
def test_parse_spec():
    assert parse_spec("synthetic:third:test") == DataSpec("synthetic", None, "third", "test")
    assert parse_spec("synthetic:ego:train").option == "ego"
    assert str(parse_spec("synthetic:ego:train")) == "synthetic:ego:train"
    assert parse_spec("nyu:/d/nyu") == DataSpec("nyu", Path("/d/nyu"), "test")
    assert parse_spec("nyu:/d/nyu:train").option == "train"
    assert parse_spec("icvl:/d/icvl:train").option == "train"
    assert parse_spec("icvl:/d/icvl").option is None
    assert parse_spec("msra:/d/msra:3").option == "P3"
    assert parse_spec("msra:/d/msra:p5").option == "P5"
    assert str(parse_spec("bighand:/d/big")) == "bighand:/d/big"
    for bad, message in (
        ("kinect:/x", "unknown data spec"),
        ("synthetic:side:test", "unknown view"),
        ("synthetic:third", "say which built-in set"),
        ("synthetic:third:val", "say which built-in set"),
        ("synthetic", "unknown view"),
        ("icvl", "needs a path"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_spec(bad)


def test_open_source_kinds(tmp_path, bighand_frames):
    synthetic = open_source("synthetic:full:test")
    assert len(synthetic) == 1000 and synthetic[1].meta["view"] == "full"
    np.testing.assert_array_equal(
        synthetic[2].depth,
        next(generate_frames(1, SyntheticConfig.realistic("full"), 7, start=2)).depth,
    )
    write_bighand(tmp_path / "big", bighand_frames)
    assert isinstance(open_source(f"bighand:{tmp_path / 'big'}"), BigHandDataset)
    convert(f"bighand:{tmp_path / 'big'}", tmp_path / "shards")
    assert isinstance(open_source(str(tmp_path / "shards")), ShardDataset)  # bare DIR = shards


def test_convert_writes_resumable_shards(tmp_path, icvl_frames):
    write_icvl(tmp_path / "icvl", icvl_frames)
    spec = f"icvl:{tmp_path / 'icvl'}"
    calls = []
    out = tmp_path / "shards"
    dataset = convert(spec, out, shard_size=2, progress=calls.append)
    assert len(dataset) == 3 and sum(calls) == 3
    index = json.loads((out / "dataset.json").read_text())
    assert index["info"]["dataset"] == "icvl" and index["info"]["completed_by_fit"]
    assert len(index["info"]["labelled_joints"]) == 15
    source = IcvlDataset(tmp_path / "icvl")
    for got, want in zip(dataset, source):
        np.testing.assert_allclose(got.joints, want.joints, atol=1e-4)
        np.testing.assert_array_equal(got.parts, want.parts)
    # resume: a lost shard is written again, the others are kept
    (out / "shard-00001.npz").unlink()
    kept = (out / "shard-00000.npz").stat().st_mtime_ns
    calls.clear()
    again = convert(spec, out, shard_size=2, progress=calls.append)
    assert len(again) == 3 and sum(calls) == 3
    assert (out / "shard-00000.npz").stat().st_mtime_ns == kept
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    with pytest.raises(ShardError, match="other settings"):
        convert(spec, out, shard_size=3)


def test_cli_info_show_convert_on_real_formats(tmp_path, nyu_frames, capsys):
    write_nyu(tmp_path / "nyu" / "test", nyu_frames)
    spec = f"nyu:{tmp_path / 'nyu'}"
    assert main(["data", "info", spec, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 2 and info["image"] == [640, 480] and info["source"] == "nyu"
    png = tmp_path / "frame.png"
    assert main(["show", spec, "--index", "1", "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    capsys.readouterr()
    out = tmp_path / "shards"
    assert main(["data", "convert", spec, "--out", str(out), "--quiet"]) == 0
    assert "wrote 2 frames" in capsys.readouterr().out
    assert main(["data", "info", str(out)]) == 0
    assert "nyu" in capsys.readouterr().out
