"""GoldenEnergy.swapped: a pose with some joints swapped, scored over one render of the rest."""

import numpy as np
import pytest

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy
from handsearch.energy.golden_swap import changed_spheres
from handsearch.hand.skeleton import FINGERS, LAYERS
from handsearch.hand.spheres import sparse_layout


@pytest.fixture(scope="module")
def frames():
    return list(generate_frames(3, SyntheticConfig.realistic("third"), seed=21))


@pytest.mark.parametrize("arm", ["count", "ignore"])
def test_swapped_equals_scoring_the_swapped_poses_whole(frames, arm):
    rng = np.random.default_rng(4)
    for frame in frames:
        energy = GoldenEnergy(frame, tau_mm=25.0, background_mm=15.0, arm=arm)
        pose = frame.joints + rng.normal(0.0, 5.0, (21, 3))
        for joints in [list(f) for f in FINGERS] + [list(LAYERS[0]), [8], list(range(21))]:
            values = frame.joints[joints][None] + rng.normal(0.0, 12.0, (30, len(joints), 3))
            whole = np.repeat(pose[None], len(values), axis=0)
            whole[:, joints] = values
            np.testing.assert_allclose(energy.swapped(pose, joints, values), energy(whole),
                                       rtol=0, atol=1e-8)  # fmt: skip


def test_swapped_handles_hands_leaving_the_crop_and_empty_sets(frames):
    frame = frames[0]
    energy = GoldenEnergy(frame)
    pose = frame.joints.copy()
    far = frame.joints[[2, 9, 10, 11]][None] + np.array([[[400.0, 0.0, 0.0]]])  # out of view
    behind = frame.joints[[2, 9, 10, 11]][None] * np.array([[[1.0, 1.0, -1.0]]])  # behind camera
    values = np.concatenate([far, behind, frame.joints[[2, 9, 10, 11]][None]])
    whole = np.repeat(pose[None], 3, axis=0)
    whole[:, [2, 9, 10, 11]] = values
    np.testing.assert_allclose(energy.swapped(pose, [2, 9, 10, 11], values), energy(whole),
                               rtol=0, atol=1e-8)  # fmt: skip
    assert energy.swapped(pose, [2, 9, 10, 11], values[:0]).shape == (0,)
    with pytest.raises(ValueError, match=r"values must have shape \(P, 4, 3\)"):
        energy.swapped(pose, [2, 9, 10, 11], values[:, :3])
    with pytest.raises(ValueError, match="NaN or inf"):
        energy.swapped(pose, [2, 9, 10, 11], np.full((1, 4, 3), np.nan))


def test_a_fingers_spheres_are_those_on_its_joints_and_few():
    layout = sparse_layout()
    for finger in FINGERS:
        mask = changed_spheres(layout, finger)
        assert 0 < mask.sum() <= len(mask) // 4
        assert all(mask[j] for j in finger)  # each joint's own sphere
    assert changed_spheres(layout, range(21)).all()
