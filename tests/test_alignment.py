import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from handsearch.hand import HandShape, kabsch


@given(
    rv=arrays(np.float64, (3,), elements=st.floats(-3, 3)),
    t=arrays(np.float64, (3,), elements=st.floats(-500, 500)),
)
def test_kabsch_recovers_a_rigid_motion(rv, t):
    template = HandShape.default().palm
    rot = Rotation.from_rotvec(rv).as_matrix()
    observed = template @ rot.T + t
    r, tt = kabsch(template, observed)
    np.testing.assert_allclose(r, rot, atol=1e-9)
    np.testing.assert_allclose(tt, t, atol=1e-6)


def test_kabsch_is_batched_and_never_reflects():
    rng = np.random.default_rng(1)
    template = HandShape.default().palm
    observed = -template[None] + rng.normal(0, 1, (4, 6, 3))  # a mirror image
    r, t = kabsch(template, observed)
    assert r.shape == (4, 3, 3) and t.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    np.testing.assert_allclose(
        r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12
    )


def test_kabsch_shape_errors():
    with pytest.raises(ValueError, match="same P and K"):
        kabsch(np.zeros((6, 3)), np.zeros((2, 5, 3)))
    with pytest.raises(ValueError, match="same P and K"):
        kabsch(np.zeros((3, 6, 3)), np.zeros((2, 6, 3)))


def test_kabsch_with_one_template_per_observation_matches_one_at_a_time():
    rng = np.random.default_rng(4)
    templates = rng.normal(size=(5, 6, 3))
    observed = rng.normal(size=(5, 6, 3))
    rot, trans = kabsch(templates, observed)
    for p in range(5):
        r1, t1 = kabsch(templates[p], observed[p])
        np.testing.assert_allclose(rot[p], r1, atol=1e-12)
        np.testing.assert_allclose(trans[p], t1, atol=1e-12)
