"""Hand localisation: the reference point, the centre protocol, centre files, the hand check."""

from __future__ import annotations

import numpy as np
import pytest

from handsearch.camera import Crop
from handsearch.data.frame import Frame
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.localize import (
    CenterFileError,
    CenterSource,
    DepthCenters,
    FileCenters,
    NoHandError,
    RefinedCenters,
    TruthCenters,
    check_hand_near,
    has_hand_near,
    read_center_file,
    reference_point,
    resolve_center,
    write_center_file,
)
from handsearch.regressors.inputs import CropBatch


@pytest.fixture(scope="module")
def arm_frames():
    """Frames with a forearm, both views (seed 11: neither the training nor the test seed)."""
    third = generate_frames(3, SyntheticConfig(view="third", forearm=True), seed=11)
    ego = generate_frames(3, SyntheticConfig(view="ego", forearm=True), seed=11)
    return [*third, *ego]


def _unlabelled(frame: Frame) -> Frame:
    return Frame(depth=frame.depth, camera=frame.camera, meta={"source": "cam0/0042.png"})


# --- the reference point --------------------------------------------------------------------
def test_reference_point_is_the_centroid_of_wrist_and_mcps(rng):
    joints = rng.normal(0, 50, (4, 21, 3))
    ref = reference_point(joints)
    assert ref.shape == (4, 3)
    np.testing.assert_allclose(ref, joints[:, :6].mean(axis=1))
    moved = joints.copy()
    moved[:, 6:] += 100.0  # fingers do not move it
    np.testing.assert_allclose(reference_point(moved), ref)
    np.testing.assert_allclose(reference_point(joints[0]), ref[0])


@pytest.mark.parametrize("shape", [(21,), (20, 3), (2, 21, 2)])
def test_reference_point_refuses_other_shapes(shape):
    with pytest.raises(ValueError, match=r"\(\.\.\., 21, 3\)"):
        reference_point(np.zeros(shape))


# --- CropBatch centres ------------------------------------------------------------------------
def test_from_frames_without_centres_is_the_depth_crop_bit_for_bit(arm_frames):
    batch = CropBatch.from_frames(arm_frames)
    for i, frame in enumerate(arm_frames):  # what from_frames did before centres existed
        crop = Crop.from_depth(frame.depth, frame.camera)
        assert np.array_equal(batch.crops[i].center, crop.center)
        assert np.array_equal(batch.images[i], crop.image(frame.depth))
        assert np.array_equal(batch.joints[i], crop.xyz_to_crop(frame.joints).astype(np.float32))
    depth = DepthCenters().centers(arm_frames, None)
    again = CropBatch.from_frames(arm_frames, centers=depth)
    assert np.array_equal(again.images, batch.images)
    assert np.array_equal(again.joints, batch.joints)


def test_from_frames_crops_at_the_given_centres(arm_frames):
    truth = TruthCenters().centers(arm_frames, None)
    batch = CropBatch.from_frames(arm_frames, centers=truth)
    np.testing.assert_allclose([c.center for c in batch.crops], truth)
    # the reference point sits at the middle of its crop
    np.testing.assert_allclose(reference_point(batch.to_xyz(batch.joints)), truth, atol=0.01)
    both = CropBatch.concat([batch.subset([0, 1]), batch.subset([2])])
    assert np.array_equal(both.images, batch.images[:3]) and len(both) == 3


@pytest.mark.parametrize(
    ("centers", "match"),
    [(np.zeros((6, 2)), r"shape \(frames, 3\)"), (np.full((5, 3), 300.0), "5 centres"),
     (np.full((7, 3), 300.0), "7 centres for 6 frames"),
     (np.r_[np.full((5, 3), 300.0), [[np.nan, 0, 300]]], "frame 5 of the batch")],
)  # fmt: skip
def test_from_frames_refuses_bad_centres(arm_frames, centers, match):
    with pytest.raises(ValueError, match=match):
        CropBatch.from_frames(arm_frames, centers=centers)


# --- the protocol -----------------------------------------------------------------------------
def test_resolve_center_names(tmp_path, arm_frames):
    assert isinstance(resolve_center(None), RefinedCenters)  # the default
    assert isinstance(resolve_center("depth"), DepthCenters)
    assert isinstance(resolve_center("gt"), TruthCenters)
    source = TruthCenters()
    assert resolve_center(source) is source
    assert isinstance(source, CenterSource)
    with pytest.raises(ValueError, match=r"unknown center 'middle'.*depth, refined"):
        resolve_center("middle")
    with pytest.raises(TypeError, match="center must be"):
        resolve_center(3)
    with pytest.raises(FileNotFoundError, match=r"no localizer model at .*nope\.pt"):
        resolve_center(f"refined:{tmp_path / 'nope.pt'}")


def test_gt_centres_on_unlabelled_frames_are_refused_naming_the_frame(arm_frames):
    frames = [arm_frames[0], _unlabelled(arm_frames[1])]
    with pytest.raises(ValueError, match=r"frame 8 \(cam0/0042.png\): no joint labels.*gt"):
        TruthCenters().centers(frames, [7, 8])
    with pytest.raises(ValueError, match=r"^cam0/0042.png: no joint labels"):
        TruthCenters().centers(frames, None)


def test_depth_centres_name_an_empty_frame(arm_frames):
    empty = Frame(depth=np.zeros_like(arm_frames[0].depth), camera=arm_frames[0].camera)
    with pytest.raises(NoHandError, match="frame 3: depth image has no valid pixel"):
        DepthCenters().centers([arm_frames[0], empty], [2, 3])


# --- centre files -----------------------------------------------------------------------------
def test_centre_file_round_trip(tmp_path, arm_frames):
    truth = TruthCenters().centers(arm_frames, None)
    uvd = np.stack([f.camera.xyz_to_uvd(c) for f, c in zip(arm_frames, truth)])
    path = tmp_path / "centers.txt"
    write_center_file(path, uvd)
    assert len(path.read_text().splitlines()) == len(arm_frames)
    np.testing.assert_allclose(read_center_file(path), uvd, atol=1e-4)
    source = resolve_center(str(path), count=len(arm_frames))
    assert isinstance(source, FileCenters)
    got = source.centers(arm_frames[2:4], [2, 3])  # lines are picked by the frames' indices
    np.testing.assert_allclose(got, truth[2:4], atol=0.01)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty centre file"),
        ("160 120 400\n161 121\n", r":2: expected 3 numbers"),
        ("160 120 400\n160 120 400 1\n", r":2: expected 3 numbers"),
        ("160 120 400\nnan 120 400\n", r":2: non-finite centre"),
        ("160 120 inf\n", r":1: non-finite centre"),
        ("160 120 400\ninvalid invalid invalid\n", r":2: not numbers"),
        ("160 120 -5\n", r":1: depth d must be > 0"),
        ("160 120 400\n\n160 120 400\n", r":2: expected 3 numbers"),
    ],
)
def test_bad_centre_files_are_refused_naming_file_and_line(tmp_path, text, match):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(CenterFileError, match=match) as caught:
        read_center_file(path)
    assert str(path) in str(caught.value)


def test_centre_file_with_the_wrong_line_count_is_refused(tmp_path, arm_frames):
    path = tmp_path / "short.txt"
    write_center_file(path, np.full((4, 3), [160.0, 120.0, 400.0]))
    with pytest.raises(CenterFileError, match=rf"{path}: 4 centres, but the data has 6 frames"):
        resolve_center(str(path), count=6)
    source = resolve_center(str(path))  # no count given: checked per frame instead
    with pytest.raises(CenterFileError, match="no line for frame 5"):
        source.centers(arm_frames[5:6], [5])
    with pytest.raises(ValueError, match="indices in the data are needed"):
        source.centers(arm_frames[:1], None)
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(CenterFileError, match="not a text centre file"):
        read_center_file(binary)
    with pytest.raises(CenterFileError, match="is a directory"):
        read_center_file(tmp_path)


def test_a_centre_file_pointing_at_empty_space_is_refused_naming_the_frame(tmp_path, arm_frames):
    path = tmp_path / "away.txt"
    far = [[5.0, 5.0, 2000.0]] * len(arm_frames)  # a corner of the image, 2 m away
    write_center_file(path, np.array(far))
    with pytest.raises(NoHandError, match=r"frame 1 \(centre at .*away.txt:2\): no hand near"):
        FileCenters(path, count=len(arm_frames)).centers(arm_frames[1:2], [1])


# --- the hand check ---------------------------------------------------------------------------
def test_hand_check_passes_every_hand_and_refuses_empty_space(arm_frames):
    for frame in arm_frames:
        ref = reference_point(frame.joints)
        assert has_hand_near(frame.depth, frame.camera, ref)
        assert not has_hand_near(frame.depth, frame.camera, ref + [0, 0, 600])
        assert not has_hand_near(np.zeros_like(frame.depth), frame.camera, ref)
    frame = arm_frames[0]
    with pytest.raises(NoHandError, match=r"frame 4: no hand near its centre \(.*\) mm: 0 valid"):
        check_hand_near(np.zeros_like(frame.depth), frame.camera, reference_point(frame.joints),
                        "frame 4")  # fmt: skip
    with pytest.raises(NoHandError, match=r"frame 4: the centre .* is not a point in front"):
        check_hand_near(frame.depth, frame.camera, [0.0, 0.0, -10.0], "frame 4")
    wall = np.full_like(frame.depth, 400.0)  # a flat surface facing the camera
    with pytest.raises(NoHandError, match=r"fills 100% of the 250 mm crop .*not a hand"):
        check_hand_near(wall, frame.camera, frame.camera.uvd_to_xyz([160, 120, 400]), "frame 4")


def test_a_hand_before_a_surface_is_no_wall_and_a_tilted_wall_is_one(arm_frames):
    frame = arm_frames[0]
    ref = reference_point(frame.joints)
    v, u = np.mgrid[: frame.depth.shape[0], : frame.depth.shape[1]]
    # a body or table 60 mm behind the hand, filling the whole image behind it
    behind = np.where(frame.depth > 0, frame.depth, ref[2] + 60.0).astype(frame.depth.dtype)
    assert has_hand_near(behind, frame.camera, ref)
    # a wall tilted by 0.5 mm of depth per pixel: flat, and refused
    tilted = (ref[2] + 0.5 * (u - frame.camera.cx)).astype(np.float32)
    at = frame.camera.uvd_to_xyz([frame.camera.cx, frame.camera.cy, ref[2]])
    with pytest.raises(NoHandError, match="a wall or surface, not a hand"):
        check_hand_near(tilted, frame.camera, at, "frame 1")
    # a hand and forearm pressed into the crop (fills it, but is no plane) passes
    bumpy = (ref[2] + 40.0 * np.sin(u / 6.0) * np.cos(v / 5.0)).astype(np.float32)
    assert has_hand_near(bumpy, frame.camera, at)


class _AstrayRefiner:
    """A stand-in refiner that always moves the centre 400 mm away from the camera."""

    iterations = 1

    def refine(self, frames, start=None):
        return np.asarray(start, dtype=np.float64) + [0.0, 0.0, 400.0]


def test_a_refined_centre_without_a_hand_keeps_the_depth_start(arm_frames):
    centers = RefinedCenters(restarts=False)  # the stand-in refiner takes no single steps
    centers.refiner = _AstrayRefiner()
    start = DepthCenters().centers(arm_frames[:3], None)
    np.testing.assert_array_equal(centers.centers(arm_frames[:3], None), start)
    assert centers.fallbacks == 3
    empty = Frame(np.zeros_like(arm_frames[0].depth), arm_frames[0].camera)
    with pytest.raises(NoHandError, match="frame 7"):
        centers.centers([arm_frames[0], empty], [6, 7])
