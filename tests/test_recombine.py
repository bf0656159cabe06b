"""Finger-wise recombination of HSO's chains (issue 17): properties of the greedy form."""

import numpy as np
import pytest

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import GoldenEnergy
from handsearch.hand.skeleton import FINGERS
from handsearch.metrics.selection import selection_gap
from handsearch.regressors import HierForest
from handsearch.regressors.inputs import CropBatch
from handsearch.search import HSO
from handsearch.search.recombine import recombine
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
    kwargs = {"chains": 12, "samples": 8, "center": "depth"}
    picked = HSO(model, "naive", **kwargs).estimate(frames, rng=3)
    mixed = HSO(model, "naive", select="recombine", **kwargs).estimate(frames, rng=3)
    for a, b, frame in zip(picked, mixed, frames):
        np.testing.assert_array_equal(a.chains, b.chains)  # the same search, another answer
        assert a.best == b.best
        energy = GoldenEnergy(frame, crop=CropBatch.from_frames([frame]).crops[0])
        assert energy(b.pose[None])[0] <= energy(a.pose[None])[0] + 1e-9
    with pytest.raises(ValueError, match="unknown selection 'vote'"):
        HSO(model, "naive", select="vote")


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
