"""The crop cube sized for the hand: measured from the regressor's palm, folded into the band."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handsearch.camera import Camera
from handsearch.data.frame import Frame
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand.shape import HandShape, ShapeModel
from handsearch.localize.hand_size import SCALE_BAND, SCALE_LIMITS, crop_factors, palm_sizes
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.proposals import Gaussian
from handsearch.search import build
from handsearch.search.hso import HSO

CAM = Camera.preset("icvl")


@given(st.floats(0.3, 3.0))
def test_a_size_inside_the_band_keeps_the_cube_and_one_outside_is_brought_to_its_edge(size):
    factor = float(crop_factors(np.array([size]))[0])
    low, high = SCALE_BAND
    held = min(max(size, SCALE_LIMITS[0]), SCALE_LIMITS[1])
    if low <= held <= high:
        assert factor == 1.0
    else:  # the apparent size in the new cube lies on the band's nearer edge
        assert held / factor == pytest.approx(high if held > high else low)


def test_sizes_that_are_not_finite_or_far_outside_are_held():
    factors = crop_factors(np.array([np.nan, np.inf, 10.0, 0.01]))
    assert factors[0] == factors[1] == 1.0  # not a measurement
    assert factors[2] == pytest.approx(SCALE_LIMITS[1] / SCALE_BAND[1])
    assert factors[3] == pytest.approx(SCALE_LIMITS[0] / SCALE_BAND[0])


class PalmOf(Regressor):
    """Proposes the default hand's palm times ``size``, 30 mm in front of the crop centre,
    for every frame (mm turned into the crop's normalised uvd); the fingers at the centre."""

    name = "stub-palm"

    def __init__(self, size: float) -> None:
        self.size = size

    def propose(self, batch: CropBatch, context: Context) -> Gaussian:
        if context.layer:
            mean = np.zeros((len(batch), context.fixed.shape[1], 5, 3))
            return Gaussian(mean, np.full(mean.shape, 0.01))
        palm = HandShape.default().palm * self.size
        means = []
        for crop in batch.crops:
            means.append(crop.xyz_to_crop(crop.center + palm + [0.0, 0.0, -30.0]))
        mean = np.stack(means)[:, None]
        return Gaussian(mean, np.full(mean.shape, 0.01))

    def save(self, path) -> None:
        """Refused: the stub only proposes (``Regressor`` requires the method)."""
        raise NotImplementedError("PalmOf is a test stub without a model file")


def _frame(center) -> Frame:
    depth = np.zeros(CAM.shape, dtype=np.float32)
    u, v, _ = CAM.xyz_to_uvd(np.asarray(center, dtype=np.float64)[None])[0]
    vv, uu = np.mgrid[: CAM.height, : CAM.width]
    depth[(uu - u) ** 2 + (vv - v) ** 2 < 30**2] = center[2]
    return Frame(depth, CAM)


@pytest.mark.parametrize("size", [0.75, 1.0, 1.3])
def test_the_palm_measures_the_hand_whatever_the_cube(size):
    frames = [_frame([0.0, 0.0, 400.0]), _frame([40.0, -20.0, 600.0])]
    centers = np.array([[0.0, 0.0, 400.0], [40.0, -20.0, 600.0]])
    for cube in (250.0, [200.0, 320.0]):
        batch = CropBatch.from_frames(frames, centers=centers, cube_mm=cube)
        np.testing.assert_allclose(palm_sizes(PalmOf(size), batch), size, rtol=1e-6)


def test_a_crop_batch_takes_one_cube_per_frame_and_refuses_a_wrong_count():
    frames = [_frame([0.0, 0.0, 400.0]), _frame([40.0, -20.0, 600.0])]
    centers = np.array([[0.0, 0.0, 400.0], [40.0, -20.0, 600.0]])
    batch = CropBatch.from_frames(frames, centers=centers, cube_mm=[200.0, 320.0])
    assert [c.cube_mm for c in batch.crops] == [200.0, 320.0]
    with pytest.raises(ValueError, match="3 cube sizes for 2 frames"):
        CropBatch.from_frames(frames, centers=centers, cube_mm=[200.0, 320.0, 250.0])
    with pytest.raises(ValueError, match="1 cube sizes for more frames"):
        CropBatch.from_frames(frames, centers=centers, cube_mm=[200.0])
    with pytest.raises(ValueError, match="one size or one per frame"):
        CropBatch.from_frames(frames, centers=centers, cube_mm=np.ones((2, 2)))


@pytest.mark.parametrize(("size", "grows"), [(1.4, True), (1.0, None), (0.72, False)])
def test_hso_crops_a_hand_measured_outside_the_band_with_a_cube_that_brings_it_inside(size, grows):
    frames = [_frame([0.0, 0.0, 400.0])]
    pipeline = HSO(PalmOf(size), None, center="depth")
    estimate = pipeline.estimate(frames, 0)[0]
    expected = float(crop_factors(np.array([size]))[0])
    assert estimate.crop_scale == pytest.approx(expected)
    if grows is None:
        assert estimate.crop_scale == 1.0
    else:
        assert (estimate.crop_scale > 1) == grows
    # the pose is read in the larger (smaller) cube: the palm comes out at its size
    pose = estimate.pose
    measured = np.linalg.norm(pose[2:6] - pose[:1], axis=1).mean()
    default = np.linalg.norm(HandShape.default().palm[2:6], axis=1).mean()
    assert measured / default == pytest.approx(size, rel=1e-6)
    fixed = HSO(PalmOf(size), None, center="depth", crop_scale="fixed").estimate(frames, 0)[0]
    assert fixed.crop_scale == 1.0


def test_an_unknown_crop_scale_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown crop scale 'huge'; known: palm, fixed"):
        HSO(PalmOf(1.0), None, crop_scale="huge")


def test_the_shipped_cnn_grows_the_crop_for_large_hands_and_shrinks_it_for_small_ones():
    """On generated hands outside the trained sizes (as the robustness report's), the
    CNN's palm sends most large hands to a larger cube and most small ones to a smaller."""
    factors = {}
    for name, sizes in (("larger", (1.25, 1.3)), ("smaller", (0.7, 0.75))):
        config = SyntheticConfig.realistic("third", shape=ShapeModel(size=sizes))
        frames = list(generate_frames(8, config, seed=3))
        pipeline, _ = build("HierCNN")
        factors[name] = np.array([e.crop_scale for e in pipeline.estimate(frames, 0)])
    assert np.mean(factors["larger"] > 1.0) >= 0.75
    assert np.mean(factors["smaller"] < 1.0) >= 0.75
