import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand.skeleton import FINGERS, LAYERS
from handsearch.search.bone_space import BoneSpace


@pytest.fixture(scope="module")
def poses():
    return np.stack([f.joints for f in generate_frames(6, SyntheticConfig(view="third"), seed=2)])


def _space(poses, layer, rng, noise=5.0):
    """A bone space around noisy estimates of the layer (as a regressor would give)."""
    ids = list(LAYERS[layer])
    estimate = poses[:, ids] + rng.normal(0, noise, poses[:, ids].shape)
    return BoneSpace(layer, poses, estimate), estimate


@pytest.mark.parametrize("layer", [0, 1, 2, 3])
def test_the_estimate_is_the_prior_mean_and_decodes_to_itself(poses, layer):
    space, estimate = _space(poses, layer, np.random.default_rng(layer))
    back = space.decode(space.mean[:, None])[:, 0]
    np.testing.assert_allclose(back, estimate, atol=1e-9)
    assert space.mean.shape == (len(poses), space.dim)
    np.testing.assert_allclose(space.prior(space.mean[:, None]), 0.0, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(layer=st.integers(1, 3), seed=st.integers(0, 2**31 - 1), spread=st.floats(0.01, 1.0))
def test_any_finger_parameters_keep_the_bone_lengths(poses, layer, seed, spread):
    rng = np.random.default_rng(seed)
    space, estimate = _space(poses, layer, rng)
    params = space.mean[:, None] + rng.normal(0, spread, (len(poses), 7, 15))
    joints = space.decode(params)
    parents = poses[:, [chain[layer - 1] for chain in FINGERS]]
    lengths = np.linalg.norm(joints - parents[:, None], axis=-1)
    expected = np.broadcast_to(np.linalg.norm(estimate - parents, axis=-1)[:, None], lengths.shape)
    np.testing.assert_allclose(lengths, expected, rtol=1e-9)
    # and joint hypotheses encode to parameters that decode back to their directions
    again = space.decode(space.encode(joints))
    np.testing.assert_allclose(again, joints, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), spread=st.floats(0.01, 0.5))
def test_any_palm_parameters_move_the_palm_rigidly(poses, seed, spread):
    rng = np.random.default_rng(seed)
    space, estimate = _space(poses, 0, rng)
    step = np.array([1, 1, 1, 1, 20, 20, 20]) * spread
    params = space.mean[:, None] + rng.normal(size=(len(poses), 5, 7)) * step
    palm = space.decode(params)

    def distances(x):
        return np.linalg.norm(x[..., :, None, :] - x[..., None, :, :], axis=-1)

    expected = np.broadcast_to(distances(estimate)[:, None], palm.shape[:2] + (6, 6))
    np.testing.assert_allclose(distances(palm), expected, atol=1e-8)
    np.testing.assert_allclose(space.decode(space.encode(palm)), palm, atol=1e-6)


def test_bad_inputs_say_what_is_wrong(poses):
    with pytest.raises(ValueError, match="layer must be"):
        BoneSpace(4, poses, poses[:, :5])
    with pytest.raises(ValueError, match=r"estimate must have shape \(B, 5, 3\)"):
        BoneSpace(1, poses, poses[:, :6])
    with pytest.raises(ValueError, match="temperature_mm"):
        BoneSpace(1, poses, poses[:, :5], temperature_mm=0)
