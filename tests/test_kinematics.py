import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from handsearch.hand import (
    FINGERS,
    HandShape,
    forward_kinematics,
    joint_limits,
    quaternion_to_rotvec,
    rotvec_to_quaternion,
    sample_articulations,
)

finite = st.floats(-3.0, 3.0, allow_nan=False)
angles = arrays(np.float64, (20,), elements=st.floats(-1.5, 1.5, allow_nan=False))
rotvecs = arrays(np.float64, (3,), elements=finite)
trans = arrays(np.float64, (3,), elements=st.floats(-500, 500, allow_nan=False))


def params_of(rv, t, a):
    return np.concatenate([rv, t, a])


def test_zero_pose_is_the_template_with_straight_fingers():
    shape = HandShape.default()
    joints = forward_kinematics(np.zeros(26), shape)
    assert joints.shape == (21, 3)
    np.testing.assert_allclose(joints[:6], shape.palm)
    for chain in FINGERS[1:]:
        d = np.diff(joints[list(chain)], axis=0)
        unit = d / np.linalg.norm(d, axis=1, keepdims=True)
        np.testing.assert_allclose(unit, np.repeat(unit[:1], 3, axis=0), atol=1e-12)
        assert unit[0, 1] < -0.9  # fingers point up the image (-y)


@given(rv=rotvecs, t=trans, a=angles)
def test_bone_lengths_are_kept(rv, t, a):
    shape = HandShape.default()
    joints = forward_kinematics(params_of(rv, t, a), shape)
    for f, chain in enumerate(FINGERS):
        lengths = np.linalg.norm(np.diff(joints[list(chain)], axis=0), axis=1)
        np.testing.assert_allclose(lengths, shape.bone_lengths[f], rtol=1e-9)


@given(rv=rotvecs, t=trans, a=angles)
def test_global_rotation_and_translation_act_rigidly(rv, t, a):
    local = forward_kinematics(params_of(np.zeros(3), np.zeros(3), a))
    moved = forward_kinematics(params_of(rv, t, a))
    expected = Rotation.from_rotvec(rv).apply(local) + t
    np.testing.assert_allclose(moved, expected, atol=1e-9)


def test_batched_equals_single():
    rng = np.random.default_rng(3)
    p = np.zeros((5, 26))
    p[:, :3] = rng.normal(size=(5, 3))
    p[:, 6:] = sample_articulations(5, rng)
    batch = forward_kinematics(p)
    for i in range(5):
        np.testing.assert_allclose(batch[i], forward_kinematics(p[i]))


def test_flexion_curls_towards_the_palm():
    p = np.zeros(26)
    p[6 + 4 * 2 + 2] = 1.2  # middle PIP
    joints = forward_kinematics(p)
    # palm faces -z: a flexed middle finger moves its tip towards the camera
    assert joints[14, 2] < joints[12, 2] - 10


def test_sampler_stays_within_limits_and_is_seeded():
    lo, hi = joint_limits()
    a = sample_articulations(2000, 7)
    assert a.shape == (2000, 20)
    assert np.all(a >= lo[6:] - 1e-12) and np.all(a <= hi[6:] + 1e-12)
    np.testing.assert_array_equal(a, sample_articulations(2000, 7))
    assert not np.array_equal(a, sample_articulations(2000, 8))


def test_sampler_correlates_neighbouring_joints():
    a = sample_articulations(4000, 0).reshape(-1, 5, 4)
    pip, dip = a[:, :, 2], a[:, :, 3]
    # DIP follows PIP within a finger; neighbouring fingers curl together
    assert np.corrcoef(pip[:, 2], dip[:, 2])[0, 1] > 0.7
    assert np.corrcoef(pip[:, 2], pip[:, 3])[0, 1] > 0.4
    assert np.corrcoef(pip[:, 1], pip[:, 4])[0, 1] < np.corrcoef(pip[:, 3], pip[:, 4])[0, 1]


@given(rv=rotvecs)
def test_quaternion_round_trip(rv):
    q = rotvec_to_quaternion(rv)
    assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1)
    back = Rotation.from_rotvec(quaternion_to_rotvec(q)).as_matrix()
    np.testing.assert_allclose(back, Rotation.from_rotvec(rv).as_matrix(), atol=1e-9)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match=r"shape \(P, 26\)"):
        forward_kinematics(np.zeros((2, 25)))
    bad = np.zeros(26)
    bad[7] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        forward_kinematics(bad)
    with pytest.raises(ValueError, match=">= 0"):
        sample_articulations(-1, 0)


def test_random_shapes_vary_and_round_trip():
    rng = np.random.default_rng(0)
    shapes = [HandShape.random(rng) for _ in range(20)]
    scales = np.array([s.scale for s in shapes])
    assert 0.85 <= scales.min() < scales.max() <= 1.15
    s = shapes[0]
    back = HandShape.from_vector(s.to_vector())
    np.testing.assert_allclose(back.bone_lengths, s.bone_lengths, rtol=1e-6)
    np.testing.assert_allclose(s.scaled(2.0).thickness, 2 * s.thickness)
    with pytest.raises(ValueError, match="bone_lengths"):
        HandShape(bone_lengths=np.ones((4, 3)))
