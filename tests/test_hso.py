import numpy as np
import pytest

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.regressors import CropBatch, HierForest, HolisticForest
from handsearch.search import HSO


@pytest.fixture(scope="module")
def setup():
    frames = list(generate_frames(44, SyntheticConfig(view="third"), seed=21))
    model = HierForest(trees=2, depth=8, features=80).fit(CropBatch.from_frames(frames[:40]))
    return model, frames[40:]


def test_hso_picks_the_golden_best_chain(setup):
    model, frames = setup
    estimates = HSO(model, "pso", chains=5, samples=12, center="depth").estimate(frames, rng=0)
    assert len(estimates) == 4
    for est, frame in zip(estimates, frames):
        assert est.chains.shape == (5, 21, 3) and est.pose.shape == (21, 3)
        assert est.best == int(np.argmin(est.golden))
        np.testing.assert_array_equal(est.pose, est.chains[est.best])
        assert np.all(np.isfinite(est.silver))
        assert set(est.seconds) == {"crop", "propose", "search", "golden"}
        assert np.linalg.norm(est.pose - frame.joints, axis=1).mean() < 80


def test_deterministic_mode_is_the_chained_mean(setup):
    model, frames = setup
    # in the 250 mm cube (crop_scale="palm" may cut a hand again in another: test_crop_scale)
    estimates = HSO(model, None, center="depth", crop_scale="fixed").estimate(frames, rng=0)
    batch = CropBatch.from_frames(frames)
    expected = batch.to_xyz(model.predict(batch))
    np.testing.assert_allclose(np.stack([e.pose for e in estimates]), expected, atol=1e-9)
    assert all(e.chains.shape == (1, 21, 3) for e in estimates)


def test_same_seed_same_estimate(setup):
    model, frames = setup
    a = HSO(model, "pso", chains=3, samples=12).estimate(frames[:2], rng=5)
    b = HSO(model, "pso", chains=3, samples=12).estimate(frames[:2], rng=5)
    c = HSO(model, "pso", chains=3, samples=12).estimate(frames[:2], rng=6)
    np.testing.assert_array_equal(a[0].chains, b[0].chains)
    assert not np.array_equal(a[0].chains, c[0].chains)
    assert np.all(a[0].silver >= 0)


def test_holistic_regressor_and_no_silver_mode(setup):
    _, frames = setup
    holistic = HolisticForest(trees=2, depth=6, features=60).fit(
        CropBatch.from_frames(generate_frames(30, SyntheticConfig(view="third"), seed=2))
    )
    est = HSO(holistic, "pso", chains=4, samples=8, silver=False).estimate(frames[:2], rng=1)
    assert np.all(np.isnan(est[0].silver)) and est[0].chains.shape == (4, 21, 3)
    with pytest.raises(ValueError, match="chains and samples"):
        HSO(holistic, "pso", chains=0)


def test_named_variants_and_pairs(setup):
    from handsearch.search import VARIANTS, build

    model, frames = setup
    assert list(VARIANTS)[:8] == ["HolisticForest", "HierForest", "HolisticCNN", "HierCNN",
                                  "HS_FO_N", "HS_FO_P", "HS_CO_N", "HS_CO_P"]  # fmt: skip
    assert VARIANTS["HS_CO_P"].optimizer == "pso" and VARIANTS["HierCNN"].optimizer is None
    assert VARIANTS["HolisticForest"].decomposition == "Holistic"
    pipeline, spec = build(regressor=model, optimizer="random", chains=2, samples=6)
    assert spec.name == "forest+random" and spec.sampling
    assert len(pipeline.estimate(frames[:1], rng=0)) == 1
    with pytest.raises(ValueError, match="known variants"):
        build("HS_XX")
    with pytest.raises(ValueError, match="not both"):
        build("HierCNN", optimizer="pso")


@pytest.mark.parametrize("bone_samples", ["proposal", "prior"])
def test_bone_space_search_is_seeded_and_finite(setup, bone_samples):
    model, frames = setup
    hso = HSO(model, "pso", chains=3, samples=12, space="bones", bone_samples=bone_samples)
    a = hso.estimate(frames[:2], rng=1)
    b = hso.estimate(frames[:2], rng=1)
    np.testing.assert_array_equal(np.stack([e.chains for e in a]), np.stack([e.chains for e in b]))
    for e, frame in zip(a, frames):
        assert np.all(np.isfinite(e.chains)) and np.isfinite(e.golden).all()
        assert np.linalg.norm(e.pose - frame.joints, axis=1).mean() < 80


def test_unknown_search_space_is_refused(setup):
    model, _ = setup
    with pytest.raises(ValueError, match="unknown search space 'angles'"):
        HSO(model, "pso", space="angles")
    with pytest.raises(ValueError, match="unknown bone_samples"):
        HSO(model, "pso", space="bones", bone_samples="uniform")


def test_hso_draws_only_the_samples_the_optimizer_reads(setup):
    model, _ = setup
    assert HSO(model, "pso", samples=150).draw == 30  # the swarm
    assert HSO(model, "pso", samples=150, optimizer_options={"swarm_size": 50}).draw == 50
    assert HSO(model, "pso", samples=10).draw == 10
    assert HSO(model, "naive", samples=150).draw == 150  # naive scores every sample
    assert HSO(model, "random", samples=150).draw == 30  # popsize 10, but >= 30 for the scale
    with pytest.raises(ValueError, match="swarm_size"):
        HSO(model, "pso", optimizer_options={"swarm_size": 0})
