"""Depth nearer than the crop cube (an egocentric forearm in front of the hand): an occluder.

A band of depth 200 mm in front of the hand centre is painted from the wrist to the
image's lower border, as a forearm reaching towards a head-worn camera would be. With
``near="occluder"`` (the default) both energies treat it as something that may hide
the hand; with ``"background"`` as empty space, as before.
"""

import dataclasses

import numpy as np
import pytest

from handsearch.camera import Crop
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy, SilverEnergy
from handsearch.energy.observation import NEAR_MODES, Observation
from handsearch.localize.reference import reference_point
from handsearch.regressors import HierForest
from handsearch.search import HSO


@pytest.fixture(scope="module")
def plain():
    """Two plain third-person frames: in the first a fingertip is 124 mm nearer than the
    labels' centre, beyond the cube's front; the second lies inside the cube."""
    return list(generate_frames(2, SyntheticConfig(view="third"), seed=21))


@pytest.fixture(scope="module")
def occluded(plain):
    """The second plain frame, its crop at the labels' centre, and the painted band."""
    frame = plain[1]
    center = reference_point(frame.joints)
    crop = Crop(frame.camera, center, 250.0, 64)
    u, v, _ = np.round(frame.camera.xyz_to_uvd(frame.joints[0])).astype(int)
    depth = frame.depth.copy()
    band = np.zeros(depth.shape, dtype=bool)
    band[v:, max(u - 6, 0) : u + 7] = True
    depth[band] = center[2] - 200.0
    return frame, dataclasses.replace(frame, depth=depth), crop, band


def _poses(frame, n=30, seed=0):
    return frame.joints[None] + np.random.default_rng(seed).normal(0.0, 8.0, (n, 21, 3))


def test_the_observation_marks_the_band_and_only_with_occluder(occluded):
    _, frame, crop, _ = occluded
    occ = Observation.from_frame(frame, crop=crop)
    assert occ.occluder.any()
    assert not (occ.occluder & occ.foreground).any()  # nearer than the cube: not measured hand
    seen = crop.crop_depth_mm(frame.depth)
    assert np.array_equal(occ.occluder, (seen > 0) & (seen < crop.center[2] - 125.0))
    assert occ.occluder.sum() >= 50  # the band reaches the crop's border from the wrist
    assert not Observation.from_frame(frame, crop=crop, near="background").occluder.any()
    with pytest.raises(ValueError, match="unknown near-depth mode 'far'"):
        Observation.from_frame(frame, crop=crop, near="far")


def test_golden_does_not_charge_a_hand_hidden_behind_the_occluder(occluded):
    clean, frame, crop, _ = occluded
    poses = _poses(clean)
    occluder = GoldenEnergy(frame, crop=crop)
    background = GoldenEnergy(frame, crop=crop, near="background")
    for energy in (occluder, background):
        np.testing.assert_allclose(energy(poses), energy.reference(poses), atol=1e-4)
    # the wrist and palm rendered under the band cost tau there as background, 0 as occluded
    assert np.all(occluder(poses) < background(poses))
    # the band replaced hand pixels: the labels are still the best of the noisy poses
    assert occluder(clean.joints[None])[0] < occluder(poses).min()
    # a frame without depth nearer than the cube scores the same in both modes
    assert not Observation.from_frame(clean, crop=crop).occluder.any()
    same = GoldenEnergy(clean, crop=crop)(poses)
    np.testing.assert_array_equal(same, GoldenEnergy(clean, crop=crop, near="background")(poses))


def test_silver_counts_a_joint_behind_the_occluder_as_inside_the_hand(occluded):
    _, frame, crop, _ = occluded
    wrist = frame.joints[[0]][None]
    occluder = SilverEnergy(frame, crop=crop)
    background = SilverEnergy(frame, crop=crop, near="background")
    b_occ, d_occ = occluder.terms(wrist, [0])
    b_bg, _ = background.terms(wrist, [0])
    assert b_occ[0, 0] == 0.0 and b_bg[0, 0] > 0.0
    # behind the occluder's surface (the cube's front): the capped "behind" charge at most
    assert 0.0 <= d_occ[0, 0] <= occluder.behind_cap_mm
    aware = SilverEnergy(frame, crop=crop, occlusion="aware")
    assert aware.terms(wrist, [0])[1][0, 0] == 0.0  # may be hidden there: no charge
    # the NumPy twin agrees with the kernel on the new surface and silhouette
    rng = np.random.default_rng(4)
    u, v = rng.uniform(-5, 69, (40, 3)), rng.uniform(-5, 69, (40, 3))
    depth = rng.uniform(crop.center[2] - 150, crop.center[2] + 150, (40, 3))
    ids = np.array([0, 5, 9])
    for energy in (occluder, background, aware):
        kernel = energy._terms_at(u, v, depth, ids)
        twin = energy.reference_terms(u, v, depth, ids)
        for a, b in zip(kernel, twin):
            np.testing.assert_allclose(a, b, atol=1e-9)


def test_the_pipeline_passes_near_through_and_refuses_unknown_values(occluded):
    assert NEAR_MODES == ("occluder", "background")
    from handsearch.cli.parsers.run import NEAR_MODES as CLI_NEAR

    assert CLI_NEAR == NEAR_MODES
    model = HierForest(trees=1, depth=2)
    with pytest.raises(ValueError, match="unknown near-depth mode 'x'"):
        HSO(model, "pso", silver_options={"near": "x"})
    with pytest.raises(ValueError, match="unknown near-depth mode 'x'"):
        HSO(model, "pso", golden_options={"near": "x"})
    HSO(model, "pso", silver_options={"near": "background"}, golden_options={"near": "occluder"})


def test_a_fingertip_nearer_than_the_cube_is_not_charged_as_empty_space(plain):
    frame = plain[0]
    crop = Crop(frame.camera, reference_point(frame.joints), 250.0, 64)
    assert Observation.from_frame(frame, crop=crop).occluder.any()
    occluder = GoldenEnergy(frame, crop=crop)
    background = GoldenEnergy(frame, crop=crop, near="background")
    assert occluder(frame.joints[None])[0] < background(frame.joints[None])[0]
