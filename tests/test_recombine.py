"""Finger-wise recombination of HSO's chains (issue 17): the greedy and consensus forms."""

import numpy as np
import pytest

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy
from handsearch.hand.skeleton import FINGERS
from handsearch.metrics.selection import selection_gap
from handsearch.regressors import HierForest
from handsearch.regressors.inputs import CropBatch
from handsearch.search import HSO
from handsearch.search.recombine import RECOMBINE_AVERAGE, recombine, recombine_mean
from handsearch.search.variants import VARIANTS, build


def _distance_to(target):
    """A stand-in golden energy: the mean joint distance to ``target``, per pose."""
    return lambda poses: np.linalg.norm(np.asarray(poses) - target, axis=-1).mean(axis=-1)


def test_each_finger_right_in_another_chain_is_put_together_exactly():
    rng = np.random.default_rng(0)
    target = rng.normal(0.0, 50.0, (21, 3))
    chains = np.repeat(target[None], 6, axis=0) + rng.normal(0.0, 20.0, (6, 21, 3))
    palm = [0, *[f[0] for f in FINGERS]]
    chains[0, palm] = target[palm]  # chain 0: the palm and wrist right, fingers wrong
    for k, finger in enumerate(FINGERS, start=1):  # chain k: finger k-1 right
        chains[k, list(finger[1:])] = target[list(finger[1:])]
        chains[k, finger[0]] = target[finger[0]]
    pose, energy = recombine(_distance_to(target), chains, 0)
    np.testing.assert_allclose(pose, target)
    assert energy == pytest.approx(0.0, abs=1e-12)


def test_the_energy_never_rises_and_one_chain_is_the_chain_itself():
    rng = np.random.default_rng(1)
    target = rng.normal(0.0, 50.0, (21, 3))
    chains = target + rng.normal(0.0, 15.0, (30, 21, 3))
    golden = _distance_to(target)
    energies = golden(chains)
    start = int(np.argmin(energies))
    for passes in (1, 2, 3):
        _, energy = recombine(golden, chains, start, passes=passes, energies=energies)
        assert energy <= energies[start] + 1e-12
    pose, energy = recombine(golden, chains[:1], 0)
    np.testing.assert_array_equal(pose, chains[0])
    with pytest.raises(ValueError, match="passes must be >= 1"):
        recombine(golden, chains, 0, passes=0)
    with pytest.raises(ValueError, match="start chain 30 out of range"):
        recombine(golden, chains, 30)
    with pytest.raises(ValueError, match=r"chains must have shape \(N, 21, 3\)"):
        recombine(golden, chains[:, :20], 0)


@pytest.fixture(scope="module")
def forest_and_frames():
    frames = list(generate_frames(24, SyntheticConfig(view="third"), seed=17))
    model = HierForest(trees=2, depth=8, seed=0).fit(CropBatch.from_frames(frames[:20]))
    return model, frames[20:]


def test_hso_recombination_lowers_the_golden_energy_of_the_pick(forest_and_frames):
    model, frames = forest_and_frames
    golden = {"tau_mm": 25.0, "background_mm": 15.0}  # HSO's, its thickness not fitted
    kwargs = {"chains": 12, "samples": 8, "center": "depth", "crop_scale": "fixed",
              "golden_options": {**golden, "thickness": "default"}}  # fmt: skip
    picked = HSO(model, "naive", **kwargs).estimate(frames, rng=3)
    mixed = HSO(model, "naive", select="recombine", recombine_average=1, **kwargs).estimate(
        frames, rng=3
    )
    consensus = HSO(model, "naive", select="recombine", **kwargs).estimate(frames, rng=3)
    for a, c, frame in zip(picked, consensus, frames):  # the same chains, averaged
        np.testing.assert_array_equal(a.chains, c.chains)
        energy = GoldenEnergy(frame, crop=CropBatch.from_frames([frame]).crops[0], **golden)
        expected, _ = recombine_mean(energy, a.chains, k=RECOMBINE_AVERAGE, passes=2)
        np.testing.assert_allclose(c.pose, expected)
    for a, b, frame in zip(picked, mixed, frames):
        np.testing.assert_array_equal(a.chains, b.chains)  # the same search, another answer
        assert a.best == b.best
        energy = GoldenEnergy(frame, crop=CropBatch.from_frames([frame]).crops[0], **golden)
        assert energy(b.pose[None])[0] <= energy(a.pose[None])[0] + 1e-9
    with pytest.raises(ValueError, match="unknown selection 'vote'"):
        HSO(model, "naive", select="vote")
    with pytest.raises(ValueError, match="recombine_average must be an integer >= 1"):
        HSO(model, "naive", select="recombine", recombine_average=0)


def test_the_consensus_averages_the_best_chains_and_candidates_exactly():
    """Chains in pairs ``target ± e`` (|e| growing): the two best of each average to the target."""
    rng = np.random.default_rng(3)
    target = rng.normal(0.0, 50.0, (21, 3))
    offsets = [rng.normal(0.0, 1.0, (21, 3)) * s for s in (1.0, 4.0, 9.0, 16.0)]
    chains = np.stack([target + sign * e for e in offsets for sign in (1, -1)])
    pose, energy = recombine_mean(_distance_to(target), chains, k=2)
    np.testing.assert_allclose(pose, target, atol=1e-9)
    assert energy == pytest.approx(0.0, abs=1e-9)
    # k = 1 and no fingers to improve: the best chain itself
    alone, _ = recombine_mean(_distance_to(target), chains[:1], k=1)
    np.testing.assert_array_equal(alone, chains[0])
    # k larger than N averages all of them
    everything, _ = recombine_mean(_distance_to(target), chains, k=100, passes=2)
    np.testing.assert_allclose(everything, target, atol=1e-9)


def test_the_consensus_beats_the_pick_when_the_energy_is_noisy():
    """An energy that ranks well but picks poorly: the mean of its top k is closer."""
    rng = np.random.default_rng(4)
    target = rng.normal(0.0, 50.0, (21, 3))
    err = _distance_to(target)

    def noisy(poses):
        return err(poses) + rng.normal(0.0, 2.0, len(poses))

    gains = []
    for _ in range(20):
        chains = target + rng.normal(0.0, 10.0, (60, 21, 3))
        energies = noisy(chains)
        pick = chains[int(np.argmin(energies))]
        pose, _ = recombine_mean(noisy, chains, k=10, energies=energies)
        gains.append(err(pick[None])[0] - err(pose[None])[0])
    assert np.mean(gains) > 5.0


def test_the_consensus_refuses_bad_arguments():
    chains = np.zeros((5, 21, 3))
    golden = lambda poses: np.zeros(len(poses))  # noqa: E731
    with pytest.raises(ValueError, match="k must be an integer >= 1"):
        recombine_mean(golden, chains, k=0)
    with pytest.raises(ValueError, match="passes must be >= 1"):
        recombine_mean(golden, chains, passes=0)
    with pytest.raises(ValueError, match=r"5 chains but energies of shape \(4,\)"):
        recombine_mean(golden, chains, energies=np.zeros(4))
    with pytest.raises(ValueError, match=r"chains must have shape \(N, 21, 3\)"):
        recombine_mean(golden, chains[:, :20])
    nan_first = np.array([np.nan, 3.0, 1.0, 2.0, 5.0])
    pose, _ = recombine_mean(golden, np.arange(5.0)[:, None, None] * np.ones((5, 21, 3)),
                             k=1, energies=nan_first)  # fmt: skip
    np.testing.assert_array_equal(pose[:, 0][:1], [2.0])  # NaN energies rank last


def test_the_recombining_variants_are_the_thesis_rows_plus_selection():
    for name, base in (("HS_CO_P+R", "HS_CO_P"), ("HS_FO_P+R", "HS_FO_P")):
        spec, thesis = VARIANTS[name], VARIANTS[base]
        assert (spec.regressor, spec.optimizer, spec.select) == (
            thesis.regressor, thesis.optimizer, "recombine")  # fmt: skip
        assert thesis.select == "golden"
    model = HierForest(trees=1, depth=2)
    pipeline, _ = build(regressor=model, optimizer="pso", select="recombine", center="depth")
    assert pipeline.select == "recombine"


def test_the_selection_gap_orders_its_oracles():
    rng = np.random.default_rng(2)
    truths = [rng.normal(0.0, 50.0, (21, 3)) for _ in range(4)]
    chains = [t + rng.normal(0.0, 10.0, (20, 21, 3)) for t in truths]
    picks = [3, 0, 7, 19]
    gap = selection_gap(chains, picks, [c[p] for c, p in zip(chains, picks)], truths)
    assert gap["answer"] == pytest.approx(gap["pick"])
    assert gap["best_joints"] <= gap["best_fingers"] <= gap["pick"]
    assert gap["best_joints"] <= gap["best_chain"] <= gap["median_chain"]
    labelled = np.zeros(21, dtype=bool)
    labelled[:6] = True  # the palm only: the fingers' oracle leaves it as the pick's
    palm = selection_gap(chains, picks, [c[p] for c, p in zip(chains, picks)], truths, labelled)
    assert palm["best_fingers"] == pytest.approx(palm["pick"])


def test_the_command_line_selection_choices_are_the_pipeline_ones():
    from handsearch.cli.parsers.run import DEFAULT_PAIR_SELECT
    from handsearch.cli.parsers.run import SELECTIONS as CLI_SELECTIONS
    from handsearch.search.recombine import SELECTIONS

    assert CLI_SELECTIONS == SELECTIONS and DEFAULT_PAIR_SELECT in SELECTIONS
    from handsearch.cli.parsers.run import RECOMBINE_AVERAGE as CLI_AVERAGE

    assert CLI_AVERAGE == RECOMBINE_AVERAGE
