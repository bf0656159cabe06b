"""Tests of the sphere renderer: fast kernel vs reference, analytic cases, bad input."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from handsearch.camera import Camera, Crop
from handsearch.render.rasterize import (
    MAX_PART_LABEL,
    METHODS,
    render_spheres,
    render_spheres_into,
)

ICVL = Camera.preset("icvl")
CROP64 = Crop(ICVL, np.array([0.0, 0.0, 400.0]), cube_mm=250, size=64).crop_camera


def _random_spheres(rng: np.random.Generator, n_hyp: int, n_sph: int, camera: Camera):
    """Hand-like clusters of spheres around z = 400 mm, with the awkward cases mixed in."""
    centers = rng.normal(size=(n_hyp, n_sph, 3)) * np.array([45.0, 45.0, 25.0])
    centers += np.array([0.0, 0.0, 400.0])
    radii = rng.uniform(4.0, 16.0, size=(n_hyp, n_sph))
    labels = rng.integers(0, MAX_PART_LABEL + 1, size=n_sph)
    # Straddling the image border: centre projected just outside the left/top edge.
    half_w = (camera.cx + 0.5) * 400.0 / camera.fx
    half_h = (camera.cy + 0.5) * 400.0 / camera.fy
    centers[:, 0] = (-half_w - 5.0, 0.0, 400.0)
    centers[:, 1] = (0.0, -half_h - 3.0, 380.0)
    # Exact ties: sphere 3 duplicates sphere 2 with another label.
    centers[:, 3] = centers[:, 2]
    radii[:, 3] = radii[:, 2]
    labels[3] = (labels[2] + 1) % (MAX_PART_LABEL + 1)
    # Skipped: camera inside a sphere, sphere behind the camera, z == radius.
    centers[0, 4] = (0.0, 0.0, 5.0)
    radii[0, 4] = 20.0
    centers[0, 5] = (10.0, 0.0, -300.0)
    centers[-1, 6] = (0.0, 10.0, 12.0)
    radii[-1, 6] = 12.0
    return centers, radii, labels


def _sphere_depths(centers, radii, camera, p, v, u):
    """Brute-force front depth of every sphere of hypothesis p at pixel (u, v) (inf if missed)."""
    r = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    c = centers[p]
    rho = radii[p]
    rc = c @ r
    q = np.sum(c * c, axis=1) - rho**2
    disc = rc**2 - (r @ r) * q
    ok = (disc >= 0) & (c[:, 2] > rho)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = q / (rc + np.sqrt(np.maximum(disc, 0.0)))  # conjugate form: independent of the module
    return np.where(ok, t, np.inf)


def _assert_labels_agree_except_ties(centers, radii, labels, camera, parts_a, parts_b):
    diff = np.argwhere(parts_a != parts_b)
    assert len(diff) <= 0.01 * parts_a.size, f"{len(diff)} label mismatches"
    for p, v, u in diff:
        z = _sphere_depths(centers, radii, camera, p, v, u)
        near = np.flatnonzero(z <= z.min() + 1e-6)
        assert len(near) >= 2, f"label mismatch at hypothesis {p}, pixel ({u}, {v}) is no tie"
        allowed = set(labels[near].tolist())
        assert parts_a[p, v, u] in allowed and parts_b[p, v, u] in allowed


@pytest.mark.parametrize("camera", [CROP64, ICVL], ids=["crop64", "icvl320x240"])
def test_fast_matches_reference_on_random_spheres(camera):
    rng = np.random.default_rng(20240611)
    centers, radii, labels = _random_spheres(rng, 3, 60, camera)
    depth_f, parts_f = render_spheres(centers, radii, labels, camera, method="fast")
    depth_r, parts_r = render_spheres(centers, radii, labels, camera, method="reference")
    for depth, parts in ((depth_f, parts_f), (depth_r, parts_r)):
        assert depth.shape == parts.shape == (3, camera.height, camera.width)
        assert depth.dtype == np.float32 and parts.dtype == np.int8
    assert 0.05 < np.mean(depth_r > 0) < 0.95  # a meaningful scene, not empty or full
    np.testing.assert_allclose(depth_f, depth_r, rtol=0, atol=0.01)
    np.testing.assert_array_equal(depth_f > 0, parts_f >= 0)
    np.testing.assert_array_equal(depth_r > 0, parts_r >= 0)
    _assert_labels_agree_except_ties(centers, radii, labels, camera, parts_f, parts_r)
    # Spot-check the depth against brute force at a few covered pixels.
    for p, v, u in np.argwhere(depth_r > 0)[:: max(1, int(np.sum(depth_r > 0)) // 50)]:
        z = _sphere_depths(centers, radii, camera, p, v, u)
        assert abs(depth_f[p, v, u] - z.min()) < 1e-3


def test_fast_matches_reference_on_the_hand_sphere_model():
    kinematics = pytest.importorskip("handsearch.hand.kinematics")
    spheres_mod = pytest.importorskip("handsearch.hand.spheres")
    rng = np.random.default_rng(11)
    angles = kinematics.sample_articulations(4, rng)
    params = np.zeros((4, kinematics.NUM_PARAMS))
    params[:, kinematics.NUM_PARAMS - angles.shape[1] :] = angles
    params[:, :3] = rng.normal(0.0, 0.8, size=(4, 3))
    joints = kinematics.forward_kinematics(params)
    joints += np.array([0.0, 0.0, 400.0]) - joints.mean(axis=1, keepdims=True)
    spheres = spheres_mod.build_spheres(joints)
    args = (spheres.centers, spheres.radii, spheres.labels, CROP64)
    depth_f, parts_f = render_spheres(*args, method="fast")
    depth_r, parts_r = render_spheres(*args, method="reference")
    assert np.all(np.mean(depth_r > 0, axis=(1, 2)) > 0.05)
    np.testing.assert_allclose(depth_f, depth_r, rtol=0, atol=0.01)
    _assert_labels_agree_except_ties(
        spheres.centers, np.broadcast_to(spheres.radii, spheres.centers.shape[:2]),
        spheres.labels, CROP64, parts_f, parts_r,
    )  # fmt: skip


@pytest.mark.parametrize("method", METHODS)
def test_exact_tie_goes_to_lowest_sphere_index(method):
    centers = np.array([[[5.0, -3.0, 400.0], [5.0, -3.0, 400.0]]])
    radii = np.array([20.0, 20.0])
    _, parts = render_spheres(centers, radii, np.array([3, 7]), ICVL, method=method)
    assert set(np.unique(parts)) == {-1, 3}
    _, parts = render_spheres(centers, radii, np.array([7, 3]), ICVL, method=method)
    assert set(np.unique(parts)) == {-1, 7}


@pytest.mark.parametrize("method", METHODS)
def test_single_sphere_straight_ahead(method):
    z_c, rho = 400.0, 40.0
    centers = np.array([[[0.0, 0.0, z_c]]])
    depth, parts = render_spheres(centers, np.array([rho]), np.array([5]), ICVL, method=method)
    # ICVL's principal point is a pixel centre: that ray goes through the sphere centre.
    assert abs(depth[0, int(ICVL.cy), int(ICVL.cx)] - (z_c - rho)) < 1e-4
    area = np.pi * ICVL.fx * ICVL.fy * rho**2 / (z_c**2 - rho**2)  # projected ellipse
    count = np.count_nonzero(depth[0])
    assert abs(count - area) / area < 0.02, (count, area)
    assert np.count_nonzero(parts[0] == 5) == count
    assert set(np.unique(parts)) == {-1, 5}
    covered = depth[0][depth[0] > 0]
    assert covered.min() >= z_c - rho - 1e-3 and covered.max() <= z_c + 1e-3


@pytest.mark.parametrize("method", METHODS)
def test_single_sphere_off_axis_centre_pixel(method):
    u, v, z_c, rho = 250, 60, 500.0, 25.0
    c = np.array([(u - ICVL.cx) * z_c / ICVL.fx, (v - ICVL.cy) * z_c / ICVL.fy, z_c])
    depth, _ = render_spheres(c[None, None], np.array([rho]), np.array([0]), ICVL, method=method)
    expected = z_c * (1.0 - rho / np.linalg.norm(c))  # nearest point along the centre ray
    assert abs(depth[0, v, u] - expected) < 1e-4


@pytest.mark.parametrize("method", METHODS)
def test_sphere_behind_another_is_hidden(method):
    front = [0.0, 0.0, 400.0]
    back_small = [3.0, -2.0, 500.0]  # projects to ~4.8 px, inside the front disc (~18 px)
    centers = np.array([[front, back_small], [back_small, front]])
    radii = np.array([[30.0, 10.0], [10.0, 30.0]])
    labels = np.array([1, 2])
    depth, parts = render_spheres(centers, radii, labels, ICVL, method=method)
    assert np.count_nonzero(parts[0] == 2) == 0  # index 1 hidden behind index 0
    assert np.count_nonzero(parts[1] == 1) == 0  # index 0 hidden behind index 1
    assert np.count_nonzero(parts[0] == 1) > 500 and np.count_nonzero(parts[1] == 2) > 500
    assert abs(depth[0, 120, 160] - 370.0) < 1e-4 and abs(depth[1, 120, 160] - 370.0) < 1e-4

    # A bigger sphere behind: its rim shows around the front one, its centre does not.
    centers = np.array([[front, [0.0, 0.0, 600.0]]])
    depth, parts = render_spheres(centers, np.array([30.0, 60.0]), labels, ICVL, method=method)
    assert parts[0, 120, 160] == 1
    assert np.count_nonzero(parts[0] == 2) > 100
    ring = parts[0] == 2
    assert np.all(depth[0][ring] > 540.0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("camera", [CROP64, ICVL], ids=["crop64", "icvl320x240"])
def test_sphere_partly_outside_image_is_clipped(method, camera):
    z_c, rho = 400.0, 40.0
    full = np.pi * camera.fx * camera.fy * rho**2 / (z_c**2 - rho**2)
    # Centres projected 3 px beyond the left edge, the bottom-right corner and the top edge.
    spots = [(-3.0, camera.cy), (camera.width + 2.0, camera.height + 2.0), (camera.cx, -3.0)]
    for u, v in spots:
        c = np.array([(u - camera.cx) * z_c / camera.fx, (v - camera.cy) * z_c / camera.fy, z_c])
        depth, parts = render_spheres(
            c[None, None], np.array([rho]), np.array([4]), camera, method=method
        )
        count = np.count_nonzero(depth)
        assert 0 < count < 0.6 * full
        assert np.count_nonzero(parts == 4) == count


@pytest.mark.parametrize("method", METHODS)
def test_nothing_in_view_gives_empty_images(method):
    centers = np.array(
        [
            [
                [5000.0, 0.0, 400.0],  # far outside the field of view
                [0.0, 0.0, -400.0],  # behind the camera
                [0.0, 0.0, 10.0],  # camera inside the sphere (z <= radius: skipped)
                [0.0, 0.0, 50.0],  # z == radius: skipped
            ]
        ]
    )
    radii = np.array([30.0, 30.0, 50.0, 50.0])
    depth, parts = render_spheres(centers, radii, np.array([0, 1, 2, 3]), CROP64, method=method)
    assert depth.shape == (1, 64, 64)
    assert np.all(depth == 0) and np.all(parts == -1)

    depth, parts = render_spheres(np.zeros((2, 0, 3)), np.zeros(0), np.zeros(0, int), CROP64)
    assert depth.shape == (2, 64, 64) and np.all(depth == 0) and np.all(parts == -1)
    depth, parts = render_spheres(np.zeros((0, 3, 3)), np.ones(3), np.zeros(3, int), CROP64)
    assert depth.shape == (0, 64, 64) and parts.shape == (0, 64, 64)


def test_radii_broadcast_dtypes_and_threads_do_not_change_the_result():
    rng = np.random.default_rng(7)
    centers, radii, labels = _random_spheres(rng, 5, 40, CROP64)
    shared = radii[0]
    depth_a, parts_a = render_spheres(centers, np.broadcast_to(shared, radii.shape), labels, CROP64)
    c32 = centers.astype(np.float32)
    depth_b, parts_b = render_spheres(
        c32, shared.astype(np.float32), labels.astype(np.int8), CROP64
    )
    depth_b64, parts_b64 = render_spheres(
        c32.astype(np.float64), shared.astype(np.float32), labels, CROP64
    )
    depth_c, parts_c = render_spheres(centers.tolist(), shared.tolist(), labels.tolist(), CROP64)
    np.testing.assert_array_equal(depth_a, depth_c)
    np.testing.assert_array_equal(parts_a, parts_c)
    np.testing.assert_array_equal(depth_b, depth_b64)  # float32 input is used as float64
    np.testing.assert_array_equal(parts_b, parts_b64)
    assert np.max(np.abs(depth_a - depth_b)) < 0.01  # float32 input rounding only
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        depth_1, parts_1 = render_spheres(centers, shared, labels, CROP64)
    finally:
        numba.set_num_threads(threads)
    np.testing.assert_array_equal(depth_1, depth_a)
    np.testing.assert_array_equal(parts_1, parts_a)


def test_render_into_preallocated_outputs():
    rng = np.random.default_rng(3)
    centers, radii, labels = _random_spheres(rng, 4, 30, CROP64)
    depth = np.full((4, 64, 64), 123.0, dtype=np.float32)  # garbage must be overwritten
    parts = np.full((4, 64, 64), 9, dtype=np.int8)
    render_spheres_into(centers, radii, labels, CROP64, depth, parts)
    depth_ref, parts_ref = render_spheres(centers, radii, labels, CROP64)
    np.testing.assert_array_equal(depth, depth_ref)
    np.testing.assert_array_equal(parts, parts_ref)
    with pytest.raises(ValueError, match=r"depth_out must be an array of dtype float32 and shape"):
        render_spheres_into(centers, radii, labels, CROP64, depth[:3], parts)
    with pytest.raises(ValueError, match=r"parts_out must be an array of dtype int8"):
        render_spheres_into(centers, radii, labels, CROP64, depth, parts.astype(np.int16))
    with pytest.raises(ValueError, match=r"depth_out must be C-contiguous"):
        render_spheres_into(centers, radii, labels, CROP64, np.asfortranarray(depth), parts)


GOOD_C = np.array([[[0.0, 0.0, 400.0], [10.0, 0.0, 400.0]]])
GOOD_R = np.array([10.0, 10.0])
GOOD_L = np.array([0, 1])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"centers": GOOD_C[0]}, ValueError, r"centers must have shape \(P, S, 3\)"),
        ({"centers": GOOD_C[..., :2]}, ValueError, r"centers must have shape \(P, S, 3\)"),
        ({"radii": np.ones(3)}, ValueError, r"radii of shape \(S,\) must have S = 2"),
        ({"radii": np.ones((2, 2))}, ValueError, r"radii must have shape \(P, S\) = \(1, 2\)"),
        ({"radii": np.ones((1, 2, 1))}, ValueError, r"radii must have shape \(P, S\) or \(S,\)"),
        ({"labels": np.array([0, 1, 2])}, ValueError, r"labels must have shape \(S,\) = \(2,\)"),
        ({"labels": np.array([0.0, 1.0])}, TypeError, r"labels must be an integer array"),
        ({"labels": np.array([0, 21])}, ValueError, r"labels must be part labels in 0\.\.20"),
        ({"labels": np.array([-1, 0])}, ValueError, r"labels must be part labels in 0\.\.20"),
        (
            {"centers": np.where(GOOD_C == 10.0, np.nan, GOOD_C)},
            ValueError,
            r"centers must be finite",
        ),
        ({"radii": np.array([np.inf, 1.0])}, ValueError, r"radii must be finite"),
        ({"radii": np.array([-1.0, 1.0])}, ValueError, r"radii must be >= 0 mm"),
        ({"camera": (100.0, 100.0, 32.0, 32.0)}, TypeError, r"camera must be a handsearch"),
        (
            {"method": "numba"},
            ValueError,
            r"unknown method 'numba'; known methods: fast, reference",
        ),
    ],
)
def test_bad_input_is_rejected_with_a_clear_message(kwargs, error, match):
    args = {
        "centers": GOOD_C,
        "radii": GOOD_R,
        "labels": GOOD_L,
        "camera": CROP64,
        "method": "fast",
    }
    args.update(kwargs)
    with pytest.raises(error, match=match):
        render_spheres(
            args["centers"], args["radii"], args["labels"], args["camera"], method=args["method"]
        )
    if "method" not in kwargs:
        with pytest.raises(error, match=match):
            render_spheres(
                args["centers"], args["radii"], args["labels"], args["camera"], method="reference"
            )
