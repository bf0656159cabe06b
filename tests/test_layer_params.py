import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from handsearch.hand import (
    FINGERS,
    LAYER_DIMS,
    LAYERS,
    HandShape,
    LayerParameterization,
    forward_kinematics,
)

params26 = st.tuples(
    arrays(np.float64, (3,), elements=st.floats(-3, 3)),
    arrays(np.float64, (3,), elements=st.floats(-300, 300)),
    arrays(np.float64, (20,), elements=st.floats(-1.5, 1.5)),
).map(np.concatenate)


@given(p=params26, scale=st.floats(0.7, 1.3))
def test_joints_to_params_to_joints_is_exact(p, scale):
    shape = HandShape.default().scaled(scale)
    joints = forward_kinematics(p, shape)[None]
    codec = LayerParameterization(shape)
    params = codec.encode_all(joints)
    assert [x.shape[1] for x in params] == list(LAYER_DIMS)
    np.testing.assert_allclose(codec.decode_all(params), joints, atol=1e-6)


@given(
    q=arrays(np.float64, (4,), elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1),
    t=arrays(np.float64, (3,), elements=st.floats(-300, 300)),
    swings=arrays(np.float64, (3, 5, 2), elements=st.floats(-1.2, 1.2)),
)
def test_twist_free_params_round_trip(q, t, swings):
    """Parameters without twist about the parent bone come back unchanged."""
    codec = LayerParameterization()
    q = q / np.linalg.norm(q)
    layer_params = [np.concatenate([q, t])[None]]
    for layer in range(3):
        rv = np.zeros((5, 3))
        rv[:, 0], rv[:, 2] = swings[layer, :, 0], swings[layer, :, 1]  # no y (twist) component
        layer_params.append(rv.reshape(1, 15))
    joints = codec.decode_all(layer_params)
    back = codec.encode_all(joints)
    assert abs(np.dot(back[0][0, :4], q)) == pytest.approx(1.0, abs=1e-9)  # q and -q: one rotation
    np.testing.assert_allclose(back[0][0, 4:], t, atol=1e-6)
    for a, b in zip(layer_params[1:], back[1:]):
        np.testing.assert_allclose(b, a, atol=1e-6)


def test_decode_keeps_bone_lengths_and_earlier_layers():
    rng = np.random.default_rng(0)
    shape = HandShape.default()
    codec = LayerParameterization(shape)
    base = forward_kinematics(np.r_[0, 0, 0, 0, 0, 400, np.zeros(20)], shape)
    samples = rng.normal(0, 0.5, (50, 15))
    pips = codec.decode(samples, base, layer=1)
    assert pips.shape == (50, 5, 3)
    mcps = base[[c[0] for c in FINGERS]]
    np.testing.assert_allclose(
        np.linalg.norm(pips - mcps, axis=2),
        np.broadcast_to(shape.bone_lengths[:, 0], (50, 5)),
        rtol=1e-9,
    )


def test_layer_zero_normalises_the_quaternion():
    codec = LayerParameterization()
    p = np.array([[2.0, 0, 0, 0, 1, 2, 3]])
    palm = codec.decode(p, layer=0)
    np.testing.assert_allclose(palm[0], codec.shape.palm + [1, 2, 3])
    assert palm.shape == (1, len(LAYERS[0]), 3)


def test_bad_layer_inputs():
    codec = LayerParameterization()
    with pytest.raises(ValueError, match="layer must be"):
        codec.encode(np.zeros((1, 21, 3)), 4)
    with pytest.raises(ValueError, match=r"shape \(P, 15\)"):
        codec.decode(np.zeros((1, 7)), np.zeros((21, 3)), layer=2)
    with pytest.raises(ValueError, match="earlier layers"):
        codec.decode(np.zeros((1, 15)), None, layer=1)
    with pytest.raises(ValueError, match="zero norm"):
        codec.decode(np.zeros((1, 7)), layer=0)
