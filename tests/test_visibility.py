import numpy as np
import pytest

from handsearch.camera import Camera
from handsearch.hand import HandShape, forward_kinematics
from handsearch.render import (
    part_pixel_counts,
    reference_part_counts,
    render_poses,
    visibility_from_parts,
)

CAM = Camera.preset("icvl")


def pose(z=400.0, fingers=None, rotvec=(0.0, 0.0, 0.0)):
    p = np.zeros(26)
    p[:3] = rotvec
    p[3:6] = [0.0, 60.0, z]
    if fingers is not None:
        p[6:] = fingers
    return forward_kinematics(p)


def visibility(joints, shape=None):
    depth, parts = render_poses(joints[None], CAM, shape)
    return visibility_from_parts(parts[0], depth[0], CAM, shape)


def test_part_counts_ignore_background():
    parts = np.full((2, 4, 4), -1, dtype=np.int8)
    parts[0, 0, :3] = 5
    parts[1, 1, 1] = 20
    counts = part_pixel_counts(parts)
    assert counts.shape == (2, 21)
    assert counts[0, 5] == 3 and counts[1, 20] == 1 and counts.sum() == 4


def test_open_hand_facing_the_sensor_is_all_visible():
    assert visibility(pose()).all()
    assert np.all(reference_part_counts(CAM) > 0)


def test_normalised_counts_do_not_depend_on_distance():
    near, far = pose(z=330.0), pose(z=520.0)
    ratios = []
    for joints in (near, far):
        depth, parts = render_poses(joints[None], CAM)
        counts = part_pixel_counts(parts)[0] * np.mean(depth[depth > 0]) ** 2
        ratios.append(counts / reference_part_counts(CAM))
    big = ratios[0] > 0.3
    np.testing.assert_allclose(ratios[0][big], ratios[1][big], rtol=0.2)


def test_fist_seen_from_the_back_hides_finger_joints():
    fist = np.tile([1.4, 0.0, 1.8, 1.3], 5)
    fist[:4] = [0.8, 0.0, 0.9, 1.0]
    back_view = pose(fingers=fist, rotvec=(0.0, np.pi, 0.0))  # palm away from the camera
    visible = visibility(back_view)
    assert visible[0] and visible[3]
    assert (~visible[6:]).sum() >= 4


def test_threshold_and_shape_are_honoured():
    joints = pose()
    depth, parts = render_poses(joints[None], CAM)
    assert not visibility_from_parts(parts, depth, CAM, threshold=1e9).any()
    big = HandShape.default().scaled(1.1)
    assert visibility_from_parts(parts, depth, CAM, big).shape == (1, 21)


def test_bad_parts_shape():
    with pytest.raises(ValueError, match=r"\(P, H, W\)"):
        part_pixel_counts(np.zeros(5))
