"""HSO's draw spread: draws pulled towards their proposal's mean, plumbed to variants and CLI."""

import json

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.regressors import CropBatch, HierForest
from handsearch.regressors.proposals import Empirical, Gaussian
from handsearch.search import HSO, VARIANTS, build
from handsearch.search.variants import CMA_OPTIONS, CNN_SPREAD, FOREST_SPREAD


@pytest.fixture(scope="module")
def setup():
    frames = list(generate_frames(34, SyntheticConfig(view="third"), seed=23))
    model = HierForest(trees=1, depth=6, features=60).fit(CropBatch.from_frames(frames[:30]))
    return model, frames[30:]


def test_a_gaussian_drawn_at_spread_s_is_the_gaussian_of_s_times_its_std(setup):
    model, _ = setup
    rng = np.random.default_rng(0)
    mean, std = rng.normal(size=(2, 3, 6)), rng.uniform(0.1, 1.0, (2, 3, 6))
    for s in (0.25, 1.0, 2.0):
        drawn = HSO(model, "pso", spread=s)._draw(Gaussian(mean, std), 50, np.random.default_rng(7))
        expected = Gaussian(mean, s * std).sample(50, np.random.default_rng(7))
        np.testing.assert_allclose(drawn, expected, rtol=1e-6, atol=1e-6)


def test_any_proposal_is_pulled_to_its_mean_by_the_same_factor(setup):
    model, _ = setup
    points = np.random.default_rng(1).normal(size=(2, 4, 9))
    proposal = Empirical(points)
    full = HSO(model, "pso")._draw(proposal, 40, np.random.default_rng(3))
    half = HSO(model, "pso", spread=0.5)._draw(proposal, 40, np.random.default_rng(3))
    mean = proposal.mean[..., None, :]
    np.testing.assert_allclose(half - mean, 0.5 * (full - mean), atol=1e-12)


def test_tighter_draws_give_tighter_chains_and_the_same_seed_the_same_chains(setup):
    model, frames = setup
    spreads = {}
    for s in (0.2, 1.0):
        est = HSO(model, "naive", chains=8, samples=6, spread=s).estimate(frames, rng=4)
        again = HSO(model, "naive", chains=8, samples=6, spread=s).estimate(frames, rng=4)
        np.testing.assert_array_equal(est[0].chains, again[0].chains)
        spreads[s] = np.mean([e.chains.std(axis=0).mean() for e in est])
    assert spreads[0.2] < 0.6 * spreads[1.0]


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "1"])
def test_a_bad_spread_is_refused_naming_it(setup, bad):
    model, _ = setup
    with pytest.raises(ValueError, match="spread must be a positive number"):
        HSO(model, "pso", spread=bad)


def test_build_takes_the_variants_spread_unless_told(setup):
    model, _ = setup
    assert build("HS_FO_N")[0].spread == VARIANTS["HS_FO_N"].spread == FOREST_SPREAD
    assert build("HS_FO_N", spread=1.0)[0].spread == 1.0
    pipeline, _ = build(regressor=model, optimizer="pso", spread=0.3)
    assert pipeline.spread == 0.3
    # the CNN's golden-picked rows draw tight; recombination and the RL policy at 1
    for name in ("HS_CO_N", "HS_CO_P", "HS_CO_C", "HS_CO_PK"):
        assert VARIANTS[name].spread == CNN_SPREAD < 1
    for name in ("HS_FO_N", "HS_FO_P", "HS_FO_C"):
        assert VARIANTS[name].spread == FOREST_SPREAD < 1
    for name in ("HS_CO_P+R", "HS_CO_R", "HS_FO_R", "HS_FO_P+R", "HS_MO_P"):
        assert VARIANTS[name].spread == 1.0


def test_the_cma_rows_search_with_pso_s_population_unless_told(setup):
    assert dict(CMA_OPTIONS) == {"popsize": 30}  # 5 generations of the budget of 150
    for name in ("HS_FO_C", "HS_CO_C"):
        assert build(name)[0].optimizer_options == {"popsize": 30}
    assert build("HS_FO_C", options={"popsize": 12})[0].optimizer_options == {"popsize": 12}
    model, _ = setup
    assert build(regressor=model, optimizer="cma")[0].optimizer_options == {}


def test_run_records_the_spread_and_refuses_a_bad_one(tmp_path, monkeypatch, capsys):
    from handsearch.regressors.zoo import default_model_path

    if not default_model_path("forest").is_file():
        pytest.skip("no shipped forest model")
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "run"
    assert main(["run", "--variant", "HS_FO_N", "--frames", "2", "--N", "2", "--M", "4",
                 "--spread", "0.5", "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["config"]["spread"] == 0.5
    for bad in ("0", "nan", "11", "x"):
        assert main(["run", "--frames", "1", "--spread", bad, "--out", str(tmp_path / "b")]) == 2
        assert "--spread" in capsys.readouterr().err
