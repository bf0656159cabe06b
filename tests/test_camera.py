import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from handsearch.camera import CAMERA_PRESETS, Camera, Crop, estimate_hand_center
from handsearch.render import render_poses

points = arrays(
    np.float64,
    (5, 3),
    elements=st.floats(-200, 200),
).map(lambda p: p + [0, 0, 600])


def test_presets_hold_the_published_intrinsics():
    assert Camera.preset("icvl") == Camera(240.99, 240.96, 160, 120, 320, 240)
    assert Camera.preset("NYU") == Camera(588.03, 587.07, 320, 240, 640, 480)
    assert Camera.preset("msra") == Camera(241.42, 241.42, 160, 120, 320, 240)
    assert Camera.preset("bighand") == Camera(475.07, 475.07, 315.94, 245.29, 640, 480)
    with pytest.raises(ValueError, match="known presets: bighand, icvl, msra, nyu"):
        Camera.preset("kinect9")
    assert set(CAMERA_PRESETS) == {"icvl", "nyu", "msra", "bighand"}


@pytest.mark.parametrize("bad", [0.0, -240.0, float("nan")])
def test_non_positive_focal_length_is_refused(bad):
    with pytest.raises(ValueError, match="positive focal length"):
        Camera(bad, 240, 160, 120, 320, 240)


@given(xyz=points)
def test_uvd_xyz_round_trip(xyz):
    cam = Camera.preset("nyu")
    np.testing.assert_allclose(cam.uvd_to_xyz(cam.xyz_to_uvd(xyz)), xyz, atol=1e-9)


def test_projection_follows_opencv():
    cam = Camera.preset("icvl")
    u, v, d = cam.xyz_to_uvd([10.0, -20.0, 400.0])
    assert u == pytest.approx(240.99 * 10 / 400 + 160)
    assert v == pytest.approx(240.96 * -20 / 400 + 120)  # y down: negative y is above centre
    assert d == 400
    with pytest.raises(ValueError, match="behind the camera"):
        cam.xyz_to_uvd([0.0, 0.0, -5.0])


@given(xyz=points, cx=st.floats(-80, 80), cy=st.floats(-80, 80))
def test_crop_joint_round_trip_is_exact(xyz, cx, cy):
    crop = Crop(Camera.preset("icvl"), [cx, cy, 550.0])
    np.testing.assert_allclose(crop.crop_to_xyz(crop.xyz_to_crop(xyz)), xyz, atol=1e-9)


def test_crop_cube_maps_to_unit_box():
    crop = Crop(Camera.preset("icvl"), [0.0, 0.0, 400.0], cube_mm=250, size=64)
    corners = np.array([[125.0, 125.0, 400.0], [-125.0, -125.0, 400.0], [0, 0, 525.0]])
    np.testing.assert_allclose(
        crop.xyz_to_crop(corners), [[1, 1, 0], [-1, -1, 0], [0, 0, 1]], atol=1e-12
    )


def test_crop_camera_sees_what_the_crop_normalisation_says():
    crop = Crop(Camera.preset("icvl"), [20.0, -10.0, 420.0], size=64)
    xyz = np.array([[30.0, -40.0, 450.0], [-60.0, 50.0, 380.0]])
    uv_crop_pixels = crop.crop_camera.xyz_to_uvd(xyz)[:, :2]
    uvn = crop.xyz_to_crop(xyz)[:, :2]
    np.testing.assert_allclose(uv_crop_pixels, (uvn + 1) / 2 * 64 - 0.5, atol=1e-9)


def test_crop_errors_name_the_problem():
    cam = Camera.preset("icvl")
    with pytest.raises(ValueError, match="behind the camera"):
        Crop(cam, [0.0, 0.0, -100.0])
    with pytest.raises(ValueError, match="3 finite numbers"):
        Crop(cam, [0.0, np.nan, 300.0])
    with pytest.raises(ValueError, match="no valid pixel"):
        estimate_hand_center(np.zeros((240, 320)), cam)
    with pytest.raises(ValueError, match="no valid pixel"):
        estimate_hand_center(np.full((240, 320), np.nan), cam)
    with pytest.raises(ValueError, match="shape"):
        Crop(cam, [0, 0, 400.0]).image(np.zeros((10, 10)))


def test_crop_image_normalises_depth_and_background(third_frames):
    frame = third_frames[0]
    crop = Crop.from_depth(frame.depth, frame.camera)
    img = crop.image(frame.depth)
    assert img.shape == (64, 64) and img.dtype == np.float32
    assert img.min() >= -1 and img.max() == 1.0
    fg = img < 1
    assert 0.05 < fg.mean() < 0.9
    # the crop of a rendering equals the rendering in crop space (same pixels, exact camera)
    direct, _ = render_poses(frame.joints[None], crop.crop_camera, frame.shape)
    clean = crop.normalize_depth(direct[0])
    assert np.mean(np.abs(clean - img) < 0.05) > 0.9


def _centre_by_points(depth, camera, band_mm=150.0, cube_mm=250.0):
    """The depth-only centre written as its definition: masks over the point cloud."""
    points = camera.depth_to_points(np.asarray(depth, dtype=np.float64))
    center = points[points[:, 2] <= points[:, 2].min() + band_mm].mean(axis=0)
    inside = np.all(np.abs(points - center) <= cube_mm / 2, axis=1)
    return points[inside].mean(axis=0) if inside.any() else center


@pytest.mark.parametrize("seed", range(4))
def test_hand_centre_kernel_equals_its_definition(third_frames, seed):
    """The Numba passes give the point-cloud form's centre, with holes, NaN, negatives,
    integer depth and a far outlier plane; and the real frames' centres exactly."""
    rng = np.random.default_rng(seed)
    cam = Camera.preset("icvl")
    depth = rng.uniform(300, 900, (240, 320)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = 0
    depth[rng.random(depth.shape) < 0.05] = np.nan
    depth[rng.random(depth.shape) < 0.05] = -5
    np.testing.assert_allclose(estimate_hand_center(depth, cam), _centre_by_points(depth, cam),
                               rtol=0, atol=1e-9)  # fmt: skip
    as_int = np.nan_to_num(depth).clip(0).astype(np.uint16)
    np.testing.assert_allclose(estimate_hand_center(as_int, cam), _centre_by_points(as_int, cam),
                               rtol=0, atol=1e-9)  # fmt: skip
    frame = third_frames[seed % len(third_frames)]
    np.testing.assert_array_equal(estimate_hand_center(frame.depth, frame.camera),
                                  _centre_by_points(frame.depth, frame.camera))  # fmt: skip


def test_hand_centre_estimate_is_near_the_hand(third_frames):
    inside = []
    for frame in third_frames:
        centre = estimate_hand_center(frame.depth, frame.camera)
        assert np.linalg.norm(centre - frame.joints.mean(axis=0)) < 60
        inside.append(np.abs(Crop(frame.camera, centre).xyz_to_crop(frame.joints)).max(axis=1))
    assert np.mean(np.concatenate(inside) <= 1) > 0.97
