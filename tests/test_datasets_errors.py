"""Bad input to the readers: each error names the file, the line or key, and what was expected."""

import struct

import numpy as np
import pytest
from PIL import Image
from scipy.io import savemat

from handsearch.camera import Camera
from handsearch.cli import main
from handsearch.data.datasets import (
    BigHandDataset,
    DatasetError,
    IcvlDataset,
    MsraDataset,
    NyuDataset,
    read_depth_png16,
    read_depth_png_rgb,
    read_msra_bin,
    read_msra_joints,
    write_bighand,
    write_icvl,
    write_msra,
    write_nyu,
)
from handsearch.data.sources import open_labels
from handsearch.data.synthetic import SyntheticConfig, generate_frames


def frames(camera, n=2):
    return list(generate_frames(n, SyntheticConfig(camera=Camera.preset(camera)), seed=3))


@pytest.fixture(scope="module")
def icvl_frames():
    return frames("icvl")


@pytest.fixture(scope="module")
def nyu_frames():
    return frames("nyu", 1)


@pytest.fixture
def icvl_dir(tmp_path, icvl_frames):
    write_icvl(tmp_path, icvl_frames)
    return tmp_path


def png_path(root):
    return root / "Depth" / "test_seq_1" / "image_0001.png"


# --- images -------------------------------------------------------------------------------
def test_truncated_png(icvl_dir):
    path = png_path(icvl_dir)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"image_0001\.png: truncated or corrupt PNG"):
        IcvlDataset(icvl_dir)[1]


def test_not_a_png(icvl_dir, tmp_path):
    path = png_path(icvl_dir)
    path.write_text("depth, but as text")
    with pytest.raises(DatasetError, match=r"image_0001\.png: not a PNG image"):
        IcvlDataset(icvl_dir)[1]
    jpeg = tmp_path / "x.png"
    Image.fromarray(np.zeros((240, 320), np.uint8)).save(jpeg, format="JPEG")
    with pytest.raises(DatasetError, match=r"x\.png: not a PNG image \(it is JPEG\)"):
        read_depth_png16(jpeg)


def test_8_bit_where_16_bit_is_expected(icvl_dir):
    path = png_path(icvl_dir)
    Image.fromarray(np.full((240, 320), 200, np.uint8)).save(path)
    with pytest.raises(
        DatasetError, match=r"image_0001\.png: 8-bit image \(mode L\), expected a 16"
    ):
        IcvlDataset(icvl_dir)[1]


def test_wrong_image_size(icvl_dir):
    Image.fromarray(np.zeros((100, 100), np.uint16)).save(png_path(icvl_dir))
    with pytest.raises(DatasetError, match=r"image is 100x100, the ICVL camera expects 320x240"):
        IcvlDataset(icvl_dir)[1]


def test_nyu_needs_rgb_packed_depth(tmp_path):
    path = tmp_path / "depth_1_0000001.png"
    Image.fromarray(np.zeros((480, 640), np.uint16)).save(path)
    with pytest.raises(DatasetError, match=r"depth_1_0000001\.png: mode I;16 image, expected an"):
        read_depth_png_rgb(path)
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[10, 20] = [0, 1, 44]
    Image.fromarray(rgb).save(path)
    assert read_depth_png_rgb(path)[10, 20] == 300.0


def test_no_measurement_codes_become_zero(tmp_path):
    path = tmp_path / "d.png"
    Image.fromarray(np.array([[0, 500, 32001, 65535]], np.uint16)).save(path)
    np.testing.assert_array_equal(read_depth_png16(path), [[0, 500, 0, 0]])


# --- label lines --------------------------------------------------------------------------
def test_label_line_with_the_wrong_count(icvl_dir):
    label_file = icvl_dir / "test_seq_1.txt"
    lines = label_file.read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:-1])
    label_file.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        DatasetError,
        match=r"test_seq_1\.txt line 2: 47 values, expected an image name and 48 \(16 joints",
    ):
        IcvlDataset(icvl_dir)


def test_label_value_that_is_not_a_number(icvl_dir):
    label_file = icvl_dir / "test_seq_1.txt"
    lines = label_file.read_text().splitlines()
    tokens = lines[0].split()
    tokens[5] = "abc"
    lines[0] = " ".join(tokens)
    label_file.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"test_seq_1\.txt line 1: 'abc' is not a number"):
        IcvlDataset(icvl_dir)


def test_more_labels_than_images(icvl_dir):
    png_path(icvl_dir).unlink()
    with pytest.raises(
        DatasetError, match=r"test_seq_1\.txt: more labels than images: 1 label line.*line 2"
    ):
        IcvlDataset(icvl_dir)


def test_fewer_labels_than_images(icvl_dir):
    extra = png_path(icvl_dir).with_name("image_0009.png")
    extra.write_bytes(png_path(icvl_dir).read_bytes())
    with pytest.raises(
        DatasetError, match=r"test_seq_1\.txt: fewer labels than images: 1 image.*image_0009"
    ):
        IcvlDataset(icvl_dir)


def test_published_label_file_has_no_image_names(tmp_path):
    path = tmp_path / "labels.txt"
    path.write_text(" ".join(["1.0"] * 48) + "\n")
    assert len(open_labels(f"icvl:{path}")) == 1
    with pytest.raises(DatasetError, match="no image names"):
        IcvlDataset(path)


# --- NYU .mat -----------------------------------------------------------------------------
def test_mat_without_the_expected_variable(tmp_path, nyu_frames):
    write_nyu(tmp_path, nyu_frames)
    savemat(tmp_path / "joint_data.mat", {"joints": np.zeros((1, 1, 36, 3))})
    with pytest.raises(
        DatasetError,
        match=r"joint_data\.mat: no 'joint_uvd' or 'joint_xyz' variable \(found: joints",
    ):
        NyuDataset(tmp_path)


def test_mat_with_the_wrong_shape_or_kinect(tmp_path, nyu_frames):
    write_nyu(tmp_path, nyu_frames)
    savemat(tmp_path / "joint_data.mat", {"joint_uvd": np.ones((1, 1, 14, 3))})
    with pytest.raises(
        DatasetError, match=r"key 'joint_uvd' has shape \(1, 1, 14, 3\), expected \(kinects,"
    ):
        NyuDataset(tmp_path)
    write_nyu(tmp_path, nyu_frames)
    with pytest.raises(DatasetError, match=r"kinect 3 requested, key 'joint_uvd' holds kinects 1"):
        NyuDataset(tmp_path, kinect=3)


def test_not_a_mat_file(tmp_path):
    for text in ("not matlab", "not matlab at all, " * 20):
        (tmp_path / "joint_data.mat").write_text(text)
        with pytest.raises(DatasetError, match=r"joint_data\.mat: not a readable MATLAB \.mat"):
            NyuDataset(tmp_path)


def test_nyu_labels_and_images_disagree(tmp_path, nyu_frames):
    write_nyu(tmp_path, nyu_frames)
    image = tmp_path / "depth_1_0000001.png"
    extra = tmp_path / "depth_1_0000002.png"
    extra.write_bytes(image.read_bytes())
    with pytest.raises(DatasetError, match=r"fewer labels than images: 1 frames labelled but 2"):
        NyuDataset(tmp_path)
    extra.unlink()
    image.unlink()
    with pytest.raises(DatasetError, match=r"more labels than images.*depth_1_0000001\.png"):
        NyuDataset(tmp_path)


# --- MSRA .bin and joint.txt --------------------------------------------------------------
@pytest.fixture
def msra_dir(tmp_path):
    write_msra(tmp_path, frames("msra", 2))
    return tmp_path


def test_bin_whose_box_does_not_fit(msra_dir):
    path = msra_dir / "P0" / "1" / "000001_depth.bin"
    data = path.read_bytes()
    path.write_bytes(struct.pack("<6i", 320, 240, 300, 10, 330, 20) + data[24:])
    with pytest.raises(
        DatasetError,
        match=r"000001_depth\.bin: box left 300, top 10, right 330, bottom 20 does not",
    ):
        MsraDataset(msra_dir)[1]


def test_bin_whose_size_does_not_match_its_box(msra_dir):
    path = msra_dir / "P0" / "1" / "000000_depth.bin"
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(DatasetError, match=r"000000_depth\.bin: the \d+x\d+ box needs \d+ bytes"):
        read_msra_bin(path)
    path.write_bytes(b"\x00" * 10)
    with pytest.raises(DatasetError, match="too short for the 24-byte header"):
        read_msra_bin(path)
    path.write_bytes(struct.pack("<6i", 640, 480, 0, 0, 1, 1) + b"\x00" * 4)
    with pytest.raises(
        DatasetError, match=r"header says a 640x480 image, the MSRA camera is 320x240"
    ):
        read_msra_bin(path)


def test_joint_txt_count_and_files(msra_dir):
    joint_txt = msra_dir / "P0" / "1" / "joint.txt"
    lines = joint_txt.read_text().splitlines()
    joint_txt.write_text("\n".join(["3", *lines[1:]]) + "\n")
    with pytest.raises(DatasetError, match=r"joint\.txt: line 1 says 3 frames but 2 label lines"):
        read_msra_joints(joint_txt)
    joint_txt.write_text("\n".join(["two", *lines[1:]]) + "\n")
    with pytest.raises(DatasetError, match=r"joint\.txt line 1: 'two', expected the number"):
        read_msra_joints(joint_txt)
    joint_txt.write_text("\n".join([lines[0], lines[1], lines[2] + " 1.0"]) + "\n")
    with pytest.raises(DatasetError, match=r"joint\.txt line 3: 64 values, expected 63"):
        read_msra_joints(joint_txt)
    joint_txt.write_text("\n".join(lines) + "\n")
    (msra_dir / "P0" / "1" / "000001_depth.bin").unlink()
    with pytest.raises(DatasetError, match=r"more labels than images.*000001_depth\.bin"):
        MsraDataset(msra_dir)
    (msra_dir / "P0" / "1" / "000001_depth.bin").write_bytes(b"")
    (msra_dir / "P0" / "1" / "000007_depth.bin").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"fewer labels than images.*000007_depth\.bin"):
        MsraDataset(msra_dir)


# --- BigHand ------------------------------------------------------------------------------
def test_bighand_bad_line_and_missing_image(tmp_path):
    path = write_bighand(tmp_path, frames("bighand", 1))
    good = path.read_text()
    path.write_text(good.rstrip("\n") + " 7.0\n")
    with pytest.raises(
        DatasetError, match=r"Training_Annotation\.txt line 1: 64 values, expected an image name"
    ):
        BigHandDataset(tmp_path)
    path.write_text(good)
    (tmp_path / "images" / "image_D00000001.png").unlink()
    with pytest.raises(DatasetError, match="more labels than images"):
        BigHandDataset(tmp_path)


# --- directories that are not the claimed data set ----------------------------------------
@pytest.mark.parametrize(
    ("cls", "looked_for"),
    [
        (IcvlDataset, r"not an ICVL directory: looked for labels\.txt or test_seq_\*\.txt"),
        (NyuDataset, r"not a NYU directory: looked for joint_data\.mat in it and in test/"),
        (MsraDataset, r"not an MSRA 2015 directory: looked for P\*/<gesture>/joint\.txt"),
        (BigHandDataset, r"not a BigHand/HANDS2017 directory: looked for Training_Annotation"),
    ],
)
def test_directory_that_is_not_the_dataset(tmp_path, cls, looked_for):
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "P1").mkdir()
    with pytest.raises(DatasetError, match=looked_for):
        cls(tmp_path)


def test_cli_prints_one_line_and_exits_1(tmp_path, capsys):
    assert main(["data", "info", f"nyu:{tmp_path}"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("handsearch: error:") and "joint_data.mat" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert main(["data", "info", "kinect:/nowhere"]) == 2  # a usage error
    assert "unknown data spec" in capsys.readouterr().err
