"""HSO's golden energy for selection: the background cost, the fitted thickness, the defaults."""

import numpy as np
import pytest

from handsearch.cli.parsers import run as run_parser
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy
from handsearch.energy.golden import ARM_MODES
from handsearch.energy.thickness import THICKNESS_SCALES, fit_thickness
from handsearch.hand.shape import HandShape, ShapeModel
from handsearch.regressors import HierForest
from handsearch.regressors.inputs import CropBatch
from handsearch.search import HSO
from handsearch.search.hso import SELECTION_GOLDEN, THICKNESS_MODES


def _hands(thickness: float, n: int = 2, seed: int = 5):
    """Frames of hands of the default size whose every joint is ``thickness`` × the default's."""
    shape = ShapeModel(size=(1.0, 1.0), palm_aspect=(1.0, 1.0), finger=0.0, bone=0.0,
                       thickness=(thickness, thickness), joint_thickness=0.0)  # fmt: skip
    return list(generate_frames(n, SyntheticConfig(shape=shape), seed=seed))


def _near(frame, n=40, sigma=3.0, seed=0):
    return frame.joints[None] + np.random.default_rng(seed).normal(0.0, sigma, (n, 21, 3))


@pytest.fixture(scope="module")
def realistic():
    return list(generate_frames(2, SyntheticConfig.realistic("third"), seed=13))


def test_the_background_cost_is_the_rendered_references_in_both_arm_modes(realistic):
    for frame in realistic:
        poses = _near(frame, sigma=10.0)
        for arm in ARM_MODES:
            golden = GoldenEnergy(frame, arm=arm, tau_mm=25.0, background_mm=15.0)
            np.testing.assert_allclose(golden(poses), golden.reference(poses), atol=1e-4)


def test_a_cheaper_background_charges_a_hand_spilling_onto_it_less(realistic):
    frame = realistic[0]
    poses = _near(frame, sigma=10.0)
    full, cheap = GoldenEnergy(frame), GoldenEnergy(frame, background_mm=10.0)
    np.testing.assert_array_equal(GoldenEnergy(frame, background_mm=50.0)(poses), full(poses))
    assert np.all(cheap(poses) <= full(poses) + 1e-12)
    assert np.mean(cheap(poses)) < np.mean(full(poses))
    with pytest.raises(ValueError, match="background_mm must be a number >= 0"):
        GoldenEnergy(frame, background_mm=-1.0)
    with pytest.raises(ValueError, match="background_mm must be a number >= 0"):
        GoldenEnergy(frame, background_mm=float("nan"))


def test_with_shape_is_the_energy_built_for_that_shape(realistic):
    frame = realistic[1]
    poses = _near(frame, sigma=8.0)
    thick = HandShape.default().scaled(1.2)
    base = GoldenEnergy(frame, tau_mm=25.0)
    np.testing.assert_array_equal(
        base.with_shape(thick)(poses), GoldenEnergy(frame, tau_mm=25.0, shape=thick)(poses)
    )
    np.testing.assert_array_equal(base(poses), GoldenEnergy(frame, tau_mm=25.0)(poses))


@pytest.mark.parametrize("thickness", [0.8, 1.0, 1.2])
def test_fit_thickness_recovers_the_hands_thickness(thickness):
    for frame in _hands(thickness):
        energy = GoldenEnergy(frame, tau_mm=25.0, background_mm=15.0)
        fitted, scale = fit_thickness(energy, _near(frame))
        assert scale == pytest.approx(thickness)
        assert fitted.shape.thickness == pytest.approx(HandShape.default().thickness * thickness)


def test_fit_thickness_refuses_bad_arguments(realistic):
    energy = GoldenEnergy(realistic[0])
    poses = _near(realistic[0])
    with pytest.raises(ValueError, match="poses must have shape"):
        fit_thickness(energy, poses[:0])
    with pytest.raises(ValueError, match="scales must be positive"):
        fit_thickness(energy, poses, scales=(1.0, -0.5))
    with pytest.raises(ValueError, match="40 poses but energies of shape"):
        fit_thickness(energy, poses, energies=np.zeros(3))
    with pytest.raises(ValueError, match="pool and k must be >= 1"):
        fit_thickness(energy, poses, k=0)


def test_hso_selects_with_the_calibrated_energy_unless_told_otherwise(realistic):
    model = HierForest(trees=1, depth=4, features=20).fit(CropBatch.from_frames(realistic * 2))
    default = HSO(model, "pso", chains=6, samples=8)
    assert default.golden_options == SELECTION_GOLDEN
    wave1_energy = {"tau_mm": 50.0, "background_mm": 50.0, "thickness": "default"}
    wave1 = HSO(model, "pso", chains=6, samples=8, golden_options=wave1_energy)
    fitted = default.estimate(realistic, rng=0)
    plain = wave1.estimate(realistic, rng=0)
    assert all(e.thickness in THICKNESS_SCALES for e in fitted)
    assert all(e.thickness == 1.0 for e in plain)
    for e, p in zip(fitted, plain):
        np.testing.assert_array_equal(e.chains, p.chains)  # the search does not change
        assert not np.allclose(e.golden, p.golden)  # the selection's energy does
        assert e.best == int(np.argmin(e.golden))
    with pytest.raises(ValueError, match="unknown golden thickness mode 'fat'"):
        HSO(model, "pso", golden_options={"thickness": "fat"})
    with pytest.raises(ValueError, match="golden option tau_mm must be a number > 0"):
        HSO(model, "pso", golden_options={"tau_mm": 0})
    with pytest.raises(ValueError, match="golden option background_mm"):
        HSO(model, "pso", golden_options={"background_mm": float("inf")})


def test_the_run_parsers_defaults_are_hsos():
    assert run_parser.GOLDEN_TAU_MM == SELECTION_GOLDEN["tau_mm"]
    assert run_parser.GOLDEN_BACKGROUND_MM == SELECTION_GOLDEN["background_mm"]
    assert run_parser.GOLDEN_THICKNESS == SELECTION_GOLDEN["thickness"]
    assert run_parser.THICKNESS_MODES == THICKNESS_MODES
