"""Restarting the centre refiner from other starts where its first walk did not settle."""

import numpy as np
import pytest

from handsearch.camera import Camera, estimate_hand_center
from handsearch.localize.centers import RefinedCenters
from handsearch.localize.restarts import RESTART_PUSHES_MM, other_starts, restarted

CAM = Camera.preset("icvl")
HAND = np.array([30.0, 10.0, 450.0])  # where the stub refiner's "hand" is (mm)


def _disc(depth: np.ndarray, center: np.ndarray, radius_px: float, value: float) -> None:
    u, v, _ = CAM.xyz_to_uvd(center[None])[0]
    vv, uu = np.mgrid[: CAM.height, : CAM.width]
    depth[(uu - u) ** 2 + (vv - v) ** 2 < radius_px**2] = value


def _scene() -> np.ndarray:
    """A hand-sized blob at HAND and a large 'forearm' disc much nearer the camera."""
    depth = np.zeros(CAM.shape, dtype=np.float32)
    _disc(depth, HAND, 14, HAND[2])
    _disc(depth, np.array([-150.0, 80.0, 200.0]), 40, 200.0)
    return depth


class StubRefiner:
    """Walks a centre onto HAND when within 120 mm of it; elsewhere it keeps wandering
    (every step 40 mm sideways), as a refiner does on an arm it was not trained to stop on."""

    def step(self, depths, cameras, centers):
        centers = np.asarray(centers, dtype=np.float64)
        near = np.linalg.norm(centers - HAND, axis=1) < 120
        return np.where(near[:, None], HAND + 1.0, centers + [40.0, 0.0, 0.0])

    def refine(self, depths, cameras, *, start):
        centers = np.asarray(start, dtype=np.float64)
        for _ in range(3):
            centers = self.step(depths, cameras, centers)
        return centers


def test_the_next_depth_layer_and_the_ray_give_the_other_starts():
    depth = _scene()
    start = estimate_hand_center(depth, CAM)
    assert start[2] < 260  # the nearest surface: the 'forearm'
    starts = other_starts(depth, CAM, start)
    assert np.linalg.norm(starts[0] - HAND) < 20  # the layer under it is the hand
    pushed = starts[-len(RESTART_PUSHES_MM) :]
    for push, p in zip(RESTART_PUSHES_MM, pushed):
        assert p[2] == pytest.approx(start[2] + push)
        np.testing.assert_allclose(p / p[2], start / start[2])  # the same ray


def test_a_walk_that_does_not_settle_is_replaced_by_one_that_finds_the_hand():
    depth = _scene()
    refiner = StubRefiner()
    start = estimate_hand_center(depth, CAM)[None]
    first = refiner.refine([depth], [CAM], start=start)
    out, report = restarted(refiner, [depth], [CAM], start, first)
    assert np.linalg.norm(first[0] - HAND) > 100 and np.linalg.norm(out[0] - HAND) < 5
    assert (report.walked, report.moved) == (1, 1)


def test_a_settled_walk_is_left_alone_and_a_better_settling_walk_needs_a_hand():
    depth = _scene()
    refiner = StubRefiner()
    start = (HAND + [50.0, 0.0, 0.0])[None]
    first = refiner.refine([depth], [CAM], start=start)  # on the hand: settled
    out, report = restarted(refiner, [depth], [CAM], start, first)
    np.testing.assert_array_equal(out, first)
    assert (report.walked, report.moved) == (0, 0)
    empty = np.zeros(CAM.shape, dtype=np.float32)
    _disc(empty, np.array([-150.0, 80.0, 200.0]), 40, 200.0)  # the hand is not there
    lost = estimate_hand_center(empty, CAM)[None]
    out, report = restarted(refiner, [empty], [CAM], lost, refiner.refine([empty], [CAM],
                            start=lost))  # fmt: skip
    assert report.walked == 1 and report.moved == 0  # nothing with a hand at it to take


def test_the_shipped_refiner_finds_a_hand_behind_a_near_forearm():
    # Egocentric test frame 259: a forearm 6 cm from the camera covers the image centre
    # and the first walk ends 338 mm from the hand; a restart finds it.
    from handsearch.data.builtin import synthetic_set
    from handsearch.localize.reference import reference_point

    frame = synthetic_set("ego", "test")[259]
    truth = reference_point(frame.joints)
    single = RefinedCenters(restarts=False).centers([frame], [259])[0]
    source = RefinedCenters()
    again = source.centers([frame], [259])[0]
    assert np.linalg.norm(single - truth) > 100
    assert np.linalg.norm(again - truth) < 30
    assert (source.restarts.walked, source.restarts.moved) == (1, 1)


def test_restarts_serve_a_batch_of_frames_of_two_cameras():
    # Centres of frames of different image sizes in one batch, as the refiner takes them.
    from handsearch.data.frame import Frame

    nyu = Camera.preset("nyu")
    small = _scene()
    large = np.zeros(nyu.shape, dtype=np.float32)
    u, v, _ = nyu.xyz_to_uvd(HAND[None])[0]
    vv, uu = np.mgrid[: nyu.height, : nyu.width]
    large[(uu - u) ** 2 + (vv - v) ** 2 < 28**2] = HAND[2]
    frames = [Frame(depth=small, camera=CAM), Frame(depth=large, camera=nyu)]
    out = RefinedCenters().centers(frames, None)
    assert out.shape == (2, 3) and np.all(np.isfinite(out))
