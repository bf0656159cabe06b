"""Per-joint errors, per-layer means and the three success rates."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from handsearch.hand.skeleton import LAYERS, layer_of
from handsearch.metrics import (
    DEFAULT_THRESHOLDS_MM,
    joint_errors,
    layer_errors,
    success_curves,
    summarize,
)


def test_joint_errors_are_euclidean_distances():
    truth = np.zeros((2, 3, 3))
    pred = truth.copy()
    pred[0, 1] = [3.0, 4.0, 0.0]
    pred[1, 2] = [0.0, 0.0, -2.0]
    np.testing.assert_allclose(joint_errors(pred, truth), [[0, 5, 0], [0, 0, 2]])
    with pytest.raises(ValueError, match=r"must both be \(N, J, 3\)"):
        joint_errors(pred[:, :2], truth)
    pred[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        joint_errors(pred, truth)


def test_success_rates_on_a_known_example():
    errors = np.array([[1.0, 3.0], [5.0, 7.0]])  # frame means 2 and 6, maxima 3 and 7
    curves = success_curves(errors, thresholds=[0, 2, 3, 6, 7])
    np.testing.assert_allclose(curves.joints, [0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(curves.frames_mean, [0, 0.5, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(curves.frames_max, [0, 0, 0.5, 0.5, 1.0])
    assert curves.as_dict()["thresholds_mm"] == [0, 2, 3, 6, 7]
    np.testing.assert_array_equal(success_curves(errors).thresholds, DEFAULT_THRESHOLDS_MM)


@given(
    arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 5)), elements=st.floats(0, 90))
)
def test_success_curves_are_monotone_and_ordered(errors):
    c = success_curves(errors)
    for curve in (c.joints, c.frames_mean, c.frames_max):
        assert np.all(np.diff(curve) >= 0) and 0 <= curve.min() and curve.max() <= 1
    # a frame whose worst joint is within D has all its joints and its mean within D
    assert np.all(c.frames_max <= c.frames_mean + 1e-12)
    assert np.all(c.frames_max <= c.joints + 1e-12)


def test_layer_errors_and_summary():
    errors = np.arange(42, dtype=float).reshape(2, 21)
    layers = [layer_of(j) for j in range(21)]
    per_layer = layer_errors(errors, layers)
    for k, name in enumerate(per_layer):
        assert per_layer[name] == pytest.approx(errors[:, list(LAYERS[k])].mean())
    partial = layer_errors(errors[:, :3], [0, 1, 3])
    assert partial["L2 DIP"] is None and partial["L0 palm"] == pytest.approx(errors[:, 0].mean())
    summary = summarize(errors, joint_names=[f"j{i}" for i in range(21)], layers=layers)
    assert summary["mean_mm"] == pytest.approx(errors.mean())
    assert summary["frames"] == 2 and summary["per_joint_mm"]["j20"] == pytest.approx(30.5)
    assert set(summary["success"]) == {
        "thresholds_mm",
        "joints_within",
        "frames_mean_within",
        "frames_max_within",
    }
    with pytest.raises(ValueError, match="21 joints but 2 joint names"):
        summarize(errors, joint_names=["a", "b"])
