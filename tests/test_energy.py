import numpy as np
import pytest

from handsearch.data.frame import Frame
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy, KinematicEnergy, Observation, SilverEnergy
from handsearch.hand import LAYERS, LayerParameterization


@pytest.fixture(scope="module")
def frames():
    return list(generate_frames(12, SyntheticConfig(view="third"), seed=31))


@pytest.mark.parametrize("space", ["crop", "sensor"])
def test_truth_beats_noisy_poses(frames, space):
    """Ground truth scores lower than itself with 10 mm noise per joint in >= 95 % of trials."""
    rng = np.random.default_rng(0)
    silver_wins = golden_wins = trials = 0
    for frame in frames:
        silver = SilverEnergy(frame, space=space, shape=frame.shape)
        golden = GoldenEnergy(frame, space=space, shape=frame.shape)
        truth = frame.joints.astype(np.float64)
        poses = np.concatenate([truth[None], truth + rng.normal(0, 10, (10, 21, 3))])
        es, eg = silver(poses, range(21)), golden(poses)
        silver_wins += int(np.sum(es[0] < es[1:]))
        golden_wins += int(np.sum(eg[0] < eg[1:]))
        trials += 10
    assert silver_wins / trials >= 0.95
    assert golden_wins / trials >= 0.95


@pytest.mark.parametrize("space", ["crop", "sensor"])
def test_golden_minimum_along_x_is_at_the_truth(frames, space):
    for frame in frames[:3]:
        golden = GoldenEnergy(frame, space=space, shape=frame.shape)
        dx = np.arange(-20.0, 20.01, 0.5)
        poses = frame.joints[None] + np.stack([dx, 0 * dx, 0 * dx], axis=1)[:, None, :]
        assert abs(dx[np.argmin(golden(poses))]) <= 2.0


@pytest.mark.parametrize("space", ["crop", "sensor"])
def test_fused_golden_equals_the_render_then_compare_reference(frames, space):
    rng = np.random.default_rng(1)
    frame = frames[0]
    golden = GoldenEnergy(frame, space=space)
    poses = frame.joints + rng.normal(0, 8, (6, 21, 3))
    poses[5] += [400.0, 0.0, 0.0]  # entirely out of view: cost of the empty rendering
    fused = golden(poses)
    np.testing.assert_allclose(fused, golden.reference(poses), atol=1e-4)
    np.testing.assert_allclose(fused, golden.reference(poses, method="fast"), atol=1e-4)
    n = golden.observation.depth.size
    assert fused[5] == pytest.approx(golden.tau_mm * golden.observation.foreground.sum() / n)


@pytest.mark.parametrize(
    "shift", [(60.0, 0.0), (0.0, 60.0), (60.0, 60.0)], ids=["right", "bottom", "corner"]
)
def test_golden_at_the_image_border_equals_the_reference(frames, shift):
    # The kernels visit pixel rows in whole blocks of LANES past each box: a hand cut by
    # the crop's right or bottom edge must still score as the rendered images do.
    rng = np.random.default_rng(5)
    frame = frames[0]
    golden = GoldenEnergy(frame, tau_mm=25.0, background_mm=15.0)
    poses = frame.joints + rng.normal(0, 8, (8, 21, 3)) + [*shift, 0.0]
    fused = golden(poses)
    np.testing.assert_allclose(fused, golden.reference(poses), atol=1e-4)
    finger = [2, 9, 10, 11]
    swapped = golden.swapped(poses[0], finger, poses[1:, finger])
    whole = np.repeat(poses[:1], 7, axis=0)
    whole[:, finger] = poses[1:, finger]
    np.testing.assert_allclose(swapped, golden.reference(whole), atol=1e-4)


def test_silver_terms_behave(frames):
    frame = frames[1]
    silver = SilverEnergy(frame, shape=frame.shape)
    truth = frame.joints.astype(np.float64)
    tip = [8]
    base = silver(truth[None, tip], tip)[0]
    # far in front of the surface: depth term grows linearly
    front = truth[tip].copy()
    front[0, 2] -= 60
    assert silver(front[None], tip)[0] > base + 40
    # far outside the silhouette (and the image): background term grows with distance
    away = truth[tip] + [[300.0, 0.0, 0.0]]
    further = truth[tip] + [[600.0, 0.0, 0.0]]
    assert silver(further[None], tip)[0] > silver(away[None], tip)[0] > base + 50
    # deep behind the surface: capped
    deep = truth[tip] + [[0.0, 0.0, 500.0]]
    _, depth = silver.terms(deep[None], tip)
    assert depth[0, 0] <= silver.behind_cap_mm + 1e-9


def test_a_hole_neither_rewards_nor_punishes(frames):
    """A joint over a sensor hole scores like the same joint with the hole filled."""
    frame = frames[2]
    joints = frame.joints.astype(np.float64)
    silver = SilverEnergy(frame, space="sensor")
    u, v = np.rint(frame.camera.xyz_to_uvd(joints[12])[:2]).astype(int)
    holed = frame.depth.copy()
    holed[v - 1 : v + 2, u - 1 : u + 2] = 0.0
    hole_frame = Frame(holed, frame.camera)
    holed_silver = SilverEnergy(hole_frame, space="sensor", crop=silver.crop)
    assert holed_silver.observation.holes[v, u]
    a = silver(joints[None, [12]], [12])[0]
    b = holed_silver(joints[None, [12]], [12])[0]
    assert abs(a - b) < 3.0
    golden_a = GoldenEnergy(frame, space="sensor", crop=silver.crop)(joints)
    golden_b = GoldenEnergy(hole_frame, space="sensor", crop=silver.crop)(joints)
    assert golden_b[0] <= golden_a[0] + 1e-9  # holes are not compared


def test_partial_energy_of_flat_vectors(frames):
    frame = frames[0]
    silver = SilverEnergy(frame)
    ids = list(LAYERS[1])
    x = np.repeat(frame.joints[ids].reshape(1, -1), 4, axis=0).astype(np.float64)
    np.testing.assert_allclose(silver.partial(ids)(x), silver(x.reshape(4, 5, 3), ids))


def test_kinematic_energy_prefers_the_truth_and_keeps_bone_lengths(frames):
    rng = np.random.default_rng(3)
    frame = frames[3]
    truth = frame.joints.astype(np.float64)
    silver = SilverEnergy(frame, shape=frame.shape)
    codec = LayerParameterization(frame.shape)
    for layer in (0, 1, 2):
        energy = KinematicEnergy(silver, layer, truth, codec=codec)
        samples = energy.sample(200, rng)
        e = energy(np.concatenate([energy.mean[None], samples]))
        assert e.shape == (201,)
        assert np.mean(e[0] < e[1:]) > 0.95
        joints = energy.joints(samples)
        # the stored float32 truth is rigid to about 1e-5 mm
        np.testing.assert_allclose(
            energy.joints(energy.mean[None])[0], truth[list(LAYERS[layer])], atol=1e-3
        )
        if layer:
            parents = truth[[j - 1 for j in LAYERS[layer]]] if layer > 1 else truth[[1, 2, 3, 4, 5]]
            lengths = np.linalg.norm(joints - parents, axis=2)
            np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape))


def test_bad_inputs(frames):
    frame = frames[0]
    with pytest.raises(ValueError, match="known spaces: crop, sensor"):
        SilverEnergy(frame, space="world")
    empty = Frame(np.zeros_like(frame.depth), frame.camera)
    with pytest.raises(ValueError, match="depth image is empty"):
        GoldenEnergy(empty)
    silver = SilverEnergy(frame)
    with pytest.raises(ValueError, match=r"shape \(P, K, 3\) with K = 2"):
        silver(np.zeros((3, 5, 3)), [1, 2])
    with pytest.raises(ValueError, match="NaN"):
        silver(np.full((1, 1, 3), np.nan), [3])
    with pytest.raises(ValueError, match="joint ids"):
        silver(np.ones((1, 1, 3)), [21])
    with pytest.raises(ValueError, match=r"shape \(P, 21, 3\)"):
        GoldenEnergy(frame)(np.zeros((2, 20, 3)))
    with pytest.raises(ValueError, match="tau_mm"):
        GoldenEnergy(frame, tau_mm=0)
    far = Frame(np.where(frame.depth > 0, 5000.0, 0.0).astype(np.float32), frame.camera)
    with pytest.raises(ValueError, match="cube"):
        Observation.from_frame(far, crop=SilverEnergy(frame).crop)


@pytest.mark.parametrize("space", ["crop", "sensor"])
def test_silver_from_crop_coordinates_equals_silver_of_mm(frames, space):
    rng = np.random.default_rng(4)
    frame = frames[4]
    silver = SilverEnergy(frame, space=space)
    ids = list(LAYERS[2])
    joints = frame.joints[ids] + rng.normal(0, 15, (40, 5, 3))
    uvd_n = silver.crop.xyz_to_crop(joints)
    np.testing.assert_allclose(silver.from_crop(uvd_n, ids), silver(joints, ids), atol=1e-6)


@pytest.mark.parametrize("space", ["crop", "sensor"])
def test_silver_kernel_equals_its_numpy_twin(frames, space):
    from handsearch.energy import SilverEnergy

    rng = np.random.default_rng(3)
    frame = frames[0]
    silver = SilverEnergy(frame, space=space)
    width, height = silver._cam[4], silver._cam[5]
    assert silver._bg_px.shape == (height, width)
    # pixels inside, on the border and far outside the image, depths in front and behind
    u = rng.uniform(-20, width + 20, (50, 5))
    v = rng.uniform(-20, height + 20, (50, 5))
    u[0, 0], v[0, 0] = 2.5, 3.5  # exact halves: rint rounds half to even in both
    depth = rng.uniform(-10, 900, (50, 5))
    ids = np.array([1, 6, 7, 8, 9])
    for a, b in zip(silver._terms_at(u, v, depth, ids), silver.reference_terms(u, v, depth, ids)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)


def test_silver_of_many_frames_in_one_call_equals_each_frame_s_own(frames):
    from handsearch.camera import Crop

    rng = np.random.default_rng(5)
    picked = frames[:4]
    base = [SilverEnergy(f).crop for f in picked]
    # crops of different cubes (sized for the hand), both occlusion modes, other caps
    crops = [Crop(c.camera, c.center, cube_mm=cube, size=c.size)
             for c, cube in zip(base, (250.0, 200.0, 310.0, 250.0))]  # fmt: skip
    modes = zip(("cap", "aware", "cap", "aware"), (40.0, 40.0, 5.0, np.inf))
    energies = [SilverEnergy(f, crop=c, occlusion=occ, behind_cap_mm=cap)
                for f, c, (occ, cap) in zip(picked, crops, modes)]  # fmt: skip
    ids = list(LAYERS[1])
    uvd = rng.uniform(-1.3, 1.3, (4, 7, len(ids), 3))  # inside and outside the crop
    together = SilverEnergy.from_crop_frames(energies, uvd, ids)
    each = np.stack([e.from_crop(x, ids) for e, x in zip(energies, uvd)])
    np.testing.assert_array_equal(together, each)
    with pytest.raises(ValueError, match=r"shape \(4, P, K, 3\)"):
        SilverEnergy.from_crop_frames(energies, uvd[:3], ids)
    with pytest.raises(ValueError, match="NaN or inf"):
        SilverEnergy.from_crop_frames(energies, np.full_like(uvd, np.nan), ids)
    with pytest.raises(ValueError, match="crop-space energies"):
        SilverEnergy.from_crop_frames([SilverEnergy(picked[0], space="sensor")], uvd[:1], ids)


def test_silver_kernel_on_threads_equals_the_serial_one(frames):
    from handsearch.energy import silver as module

    rng = np.random.default_rng(8)
    silver = SilverEnergy(frames[2], occlusion="aware")
    width, height = silver._cam[4], silver._cam[5]
    shape = (module.PARALLEL_JOINTS // 4 + 7, 4)  # above the threshold: the threaded kernel
    u = rng.uniform(-20, width + 20, shape)
    v = rng.uniform(-20, height + 20, shape)
    depth = rng.uniform(-10, 900, shape)
    ids = np.array([1, 2, 3, 4])
    threaded = silver._terms_at(u, v, depth, ids)
    serial = module._terms_kernel(u, v, depth, silver.shape.thickness[ids], silver._bg_px,
                                  silver._surface, float(silver._cam[0]), silver.behind_cap_mm,
                                  True)  # fmt: skip
    for a, b in zip(threaded, serial):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(threaded, silver.reference_terms(u, v, depth, ids)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("occlusion", ["cap", "aware"])
@pytest.mark.parametrize("chains", [3, 2000])  # serial and threaded kernels
def test_silver_from_crop_is_the_sum_of_its_crop_terms(frames, occlusion, chains):
    rng = np.random.default_rng(9)
    silver = SilverEnergy(frames[5], occlusion=occlusion, behind_cap_mm=20.0)
    ids = list(LAYERS[3])
    uvd = rng.uniform(-1.3, 1.3, (chains, len(ids), 3))  # inside and outside the crop
    background, depth = silver.crop_terms(uvd, ids)
    np.testing.assert_array_equal(silver.from_crop(uvd, ids), (background + depth).sum(axis=1))
    with pytest.raises(ValueError, match="NaN or inf"):
        silver.from_crop(np.full_like(uvd, np.nan), ids)
