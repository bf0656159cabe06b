"""The golden energy's forearm option: observed depth beyond the wrist line, charged or not."""

import numpy as np
import pytest

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy
from handsearch.energy.golden import ARM_MODES
from handsearch.regressors import HierForest
from handsearch.search import HSO


@pytest.fixture(scope="module")
def arm_frames():
    """Realistic frames (forearm, shape, sensors, background), seed 13."""
    return list(generate_frames(3, SyntheticConfig.realistic("third"), seed=13))


def _poses(frame, n=40, seed=0):
    return frame.joints[None] + np.random.default_rng(seed).normal(0.0, 10.0, (n, 21, 3))


def test_the_fused_kernel_equals_the_rendered_reference_in_both_modes(arm_frames):
    for frame in arm_frames:
        poses = _poses(frame)
        for arm in ARM_MODES:
            golden = GoldenEnergy(frame, arm=arm)
            np.testing.assert_allclose(golden(poses), golden.reference(poses), atol=1e-4)


def test_ignoring_the_arm_charges_less_and_only_beyond_the_wrist(arm_frames):
    frame = arm_frames[0]  # 174 mm of forearm in view
    count, ignore = GoldenEnergy(frame), GoldenEnergy(frame, arm="ignore")
    poses = _poses(frame)
    assert np.all(ignore(poses) <= count(poses) + 1e-12)
    assert np.mean(ignore(poses)) < np.mean(count(poses))  # the forearm was paid for
    # the wrist line: the fingertips are on the fingers' side, the elbow is not
    side = ignore.finger_side(frame.joints[None])[0]
    camera = ignore.observation.camera  # the crop's camera: pixels of the 64x64 crop
    for joint in (8, 12, 16, 20):
        u, v, _ = np.round(camera.xyz_to_uvd(frame.joints[joint])).astype(int)
        assert side[v, u], f"fingertip {joint} beyond the wrist line"
    elbow = frame.joints[0] - 3.0 * (frame.joints[1:6].mean(axis=0) - frame.joints[0])
    u, v, _ = np.round(camera.xyz_to_uvd(elbow)).astype(int)
    assert not (0 <= u < side.shape[1] and 0 <= v < side.shape[0]) or not side[v, u]


def test_the_default_is_the_thesis_energy_and_bad_options_are_refused(arm_frames):
    frame = arm_frames[0]
    poses = _poses(frame)
    np.testing.assert_array_equal(
        GoldenEnergy(frame)(poses), GoldenEnergy(frame, arm="count")(poses)
    )
    with pytest.raises(ValueError, match="unknown golden arm mode 'cut'"):
        GoldenEnergy(frame, arm="cut")
    with pytest.raises(ValueError, match="arm_offset_mm must be in"):
        GoldenEnergy(frame, arm="ignore", arm_offset_mm=-1.0)
    model = HierForest(trees=1, depth=2)
    with pytest.raises(ValueError, match=r"unknown golden option.*tau;"):
        HSO(model, "pso", golden_options={"tau": 5})
    with pytest.raises(ValueError, match="unknown golden arm mode 'off'"):
        HSO(model, "pso", golden_options={"arm": "off"})


def test_the_command_line_choices_are_the_energy_modes():
    from handsearch.cli.parsers.run import GOLDEN_ARM

    assert GOLDEN_ARM == ARM_MODES
