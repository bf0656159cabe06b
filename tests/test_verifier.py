"""The learned verifier: renders, scores, model files, training, selection and its command."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from handsearch.cli import main
from handsearch.data.sources import load_frames
from handsearch.regressors.inputs import CropBatch
from handsearch.verify import Verifier, render_hypotheses
from handsearch.verify.hypotheses import Hypotheses, collect_hypotheses
from handsearch.verify.training import VerifierConfig, pick_errors, train_verifier

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def frames():
    return list(load_frames("synthetic:third:test", 3))


@pytest.fixture(scope="module")
def hypotheses(frames):
    return collect_hypotheses(frames, chains=6, samples=8, seed=0)


def _trained(seed: int = 0) -> Verifier:
    verifier = Verifier(width=4, seed=seed)
    verifier.net_ = verifier.build().eval()
    return verifier


def test_render_hypotheses_draws_the_poses_into_the_crop_as_its_image_is(frames):
    batch = CropBatch.from_frames(frames[:1])
    rendered = render_hypotheses(frames[0].joints[None], batch.crops[0])
    assert rendered.shape == (1, 64, 64) and rendered.dtype == np.float32
    hand = rendered[0] < 1
    assert hand.sum() > 100  # the true pose covers the observed hand...
    observed = batch.images[0]
    assert np.median(np.abs(rendered[0][hand] - observed[hand])) < 0.1  # ...at its depth
    with pytest.raises(ValueError, match=r"finite poses \(N, 21, 3\)"):
        render_hypotheses(np.zeros((2, 20, 3)), batch.crops[0])
    with pytest.raises(ValueError, match="finite poses"):
        render_hypotheses(np.full((1, 21, 3), np.nan), batch.crops[0])


def test_collect_hypotheses_keeps_every_chain_with_its_true_error(frames, hypotheses):
    assert hypotheses.observed.shape == (3, 64, 64)
    assert hypotheses.rendered.shape == (3, 6, 64, 64) and hypotheses.rendered.dtype == np.float16
    assert hypotheses.errors.shape == hypotheses.golden.shape == (3, 6)
    assert np.all(hypotheses.errors > 0) and np.all(np.isfinite(hypotheses.golden))
    again = collect_hypotheses(frames, chains=6, samples=8, seed=0)  # seeded
    np.testing.assert_array_equal(again.errors, hypotheses.errors)
    unlabelled = dataclasses.replace(frames[1], joints=None)
    with pytest.raises(ValueError, match="frame 1 has no joint labels"):
        collect_hypotheses([frames[0], unlabelled], chains=2, samples=2)


def test_score_checks_its_input_and_needs_a_trained_network(hypotheses):
    with pytest.raises(RuntimeError, match="not trained"):
        Verifier().score(hypotheses.observed[0], hypotheses.rendered[0])
    verifier = _trained()
    scores = verifier.score(hypotheses.observed[0], hypotheses.rendered[0])
    assert scores.shape == (6,) and np.all(np.isfinite(scores))
    with pytest.raises(ValueError, match=r"reads a \(64, 64\) crop"):
        verifier.score(hypotheses.observed[0][:32], hypotheses.rendered[0])
    bad = hypotheses.rendered[0].astype(np.float32)
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite depth"):
        verifier.score(hypotheses.observed[0], bad)
    with pytest.raises(ValueError, match="width must be an integer >= 1"):
        Verifier(width=0)


def test_a_model_file_round_trips_and_bad_files_are_refused_by_name(tmp_path, hypotheses):
    verifier, path = _trained(), tmp_path / "v.pt"
    verifier.save(path)
    loaded = Verifier.load(path)
    loaded.save(tmp_path / "again.pt")  # the stored (float16) weights, exactly
    obs, ren = hypotheses.observed[0], hypotheses.rendered[0]
    np.testing.assert_array_equal(loaded.score(obs, ren), Verifier.load(tmp_path / "again.pt")
                                  .score(obs, ren))  # fmt: skip
    np.testing.assert_allclose(loaded.score(obs, ren), verifier.score(obs, ren), atol=1e-2)
    assert loaded.width == 4
    truncated = tmp_path / "cut.pt"
    truncated.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ValueError, match=r"cut\.pt: not a readable handsearch verifier file"):
        Verifier.load(truncated)
    other = tmp_path / "other.pt"
    torch.save({"meta": {"format": "handsearch-localizer"}, "state": {}}, other)
    with pytest.raises(ValueError, match=r"other\.pt: not a handsearch verifier file"):
        Verifier.load(other)
    torch.save({"meta": {**verifier.meta(), "width": 8}, "state": {}}, other)
    with pytest.raises(ValueError, match="weights do not fit the verifier network"):
        Verifier.load(other)


def test_training_learns_to_rank_hypotheses_by_how_far_their_render_is():
    """Renders that differ from the observation in proportion to their error: learnable."""
    rng = np.random.default_rng(0)
    frames, chains = 24, 8
    observed = rng.uniform(0.2, 0.8, (frames, 64, 64)).astype(np.float32)
    errors = rng.uniform(2, 30, (frames, chains)).astype(np.float32)
    blob = np.zeros((64, 64), np.float32)
    blob[20:44, 20:44] = 1
    rendered = observed[:, None] + errors[..., None, None] / 60 * blob
    data = Hypotheses(observed, rendered.astype(np.float16), errors,
                      rng.normal(size=(frames, chains)))  # fmt: skip
    config = VerifierConfig(epochs=25, batch_size=32, width=4, val_fraction=0.25, patience=25)
    _, log, held = train_verifier(data, config, seed=0)
    assert held["frames"] == 6
    assert held["verifier_pick_mm"] < held["median_mm"] - 5  # it ranks, not guesses
    assert held["verifier_pick_mm"] == pytest.approx(min(v[0] for v in log.val_mm))
    with pytest.raises(ValueError, match=">= 2 frames of >= 2 hypotheses"):
        train_verifier(data.subset(np.arange(1)), config)
    with pytest.raises(ValueError, match=r"val_fraction must be in \(0, 1\)"):
        VerifierConfig(val_fraction=1.0)


def test_pick_errors_reads_the_golden_pick_from_the_golden_energies(hypotheses):
    picks = pick_errors(_trained(), hypotheses)
    rows = np.arange(3)
    golden = hypotheses.errors[rows, np.argmin(hypotheses.golden, axis=1)].mean()
    assert picks["golden_pick_mm"] == pytest.approx(golden)
    assert picks["best_mm"] <= picks["verifier_pick_mm"] and picks["best_mm"] <= golden


def test_train_verifier_command_writes_a_model_and_its_card(tmp_path, capsys):
    out = tmp_path / "v.pt"
    assert main(["train", "verifier", "--frames", "4", "--epochs", "1", "--quiet",
                 "--out", str(out)]) == 0  # fmt: skip
    card = json.loads((tmp_path / "v.pt.card.json").read_text())
    assert card["training_data"]["frames"] == 4 and card["command"] == ""
    assert card["validation"]["frames"] == 1 and Verifier.load(out).width == 16
    assert "its pick is" in capsys.readouterr().out
    for extra, words in ((["--init", str(out)], "--init is not an option of the verifier"),
                         (["--center", "gt"], "--center has no effect here")):  # fmt: skip
        assert main(["train", "verifier", "--frames", "4", "--quiet", "--out",
                     str(tmp_path / "w.pt"), *extra]) == 2  # fmt: skip
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "w.pt").exists()


class _Fixed(Verifier):
    """A verifier whose scores are set by the test (a function of the chains' golden energy)."""

    def __init__(self, scores):
        super().__init__(width=4)
        self.scores = scores

    def score_poses(self, observed, poses_mm, crop):
        assert observed.shape == (64, 64) and poses_mm.shape[1:] == (21, 3)
        return self.scores(len(poses_mm))


def _hso(select, scores):
    from handsearch.regressors.zoo import load_regressor
    from handsearch.search import HSO

    return HSO(load_regressor("cnn"), "naive", chains=5, samples=4, select=select,
               verifier=_Fixed(scores))  # fmt: skip


def test_the_verifier_picks_its_own_first_chain(frames):
    estimates = _hso("verifier", lambda n: -np.arange(n, dtype=np.float32)).estimate(frames[:2], 0)
    for est in estimates:
        assert est.best == 4 and np.array_equal(est.pose, est.chains[4])


def test_verifier_plus_golden_sums_the_two_ranks_and_breaks_ties_by_golden(frames):
    # equal scores everywhere: every rank sum ties, so the golden pick wins
    for est in _hso("verifier+golden", lambda n: np.zeros(n, np.float32)).estimate(frames[:2], 0):
        assert est.best == int(np.argmin(est.golden))
    # the verifier's order reversed against the golden energy's: again all sums tie
    hso = _hso("verifier+golden", lambda n: np.zeros(n, np.float32))
    est = hso.estimate(frames[:1], 0)[0]
    hso.verifier.scores = lambda n: -np.argsort(np.argsort(est.golden)).astype(np.float32)
    again = hso.estimate(frames[:1], 0)[0]
    assert again.best == int(np.argmin(again.golden))


def test_a_verifier_is_refused_where_the_selection_does_not_use_it(tmp_path, capsys):
    from handsearch.regressors.zoo import load_regressor
    from handsearch.search import HSO

    with pytest.raises(ValueError, match="used by select='verifier' or 'verifier\\+golden'"):
        HSO(load_regressor("cnn"), select="golden", verifier=_Fixed(np.zeros))
    with pytest.raises(FileNotFoundError, match=r"no verifier model at .*nowhere\.pt; check"):
        HSO(load_regressor("cnn"), select="verifier", verifier=tmp_path / "nowhere.pt")
    for args, words in ((["--verifier", "x.pt"], "--verifier is used by --select verifier"),
                        (["--select", "verifier", "--verifier", str(tmp_path / "none.pt")],
                         "no verifier model at")):  # fmt: skip
        assert main(["run", "--frames", "1", "--N", "2", "--M", "2", "--quiet", "--out",
                     str(tmp_path / "run"), *args]) != 0  # fmt: skip
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err


def test_the_shipped_verifier_loads_and_ranks_the_true_pose_above_a_far_one(frames):
    from handsearch.verify import load_verifier

    verifier = load_verifier()
    batch = CropBatch.from_frames(frames[:1])
    far = frames[0].joints + np.array([0.0, 40.0, 0.0])  # the whole hand 40 mm off
    scores = verifier.score_poses(batch.images[0], np.stack([frames[0].joints, far]),
                                  batch.crops[0])  # fmt: skip
    assert np.all(np.isfinite(scores)) and scores[0] < scores[1]


def test_rank_sum_pick_sums_the_two_rankings_and_breaks_ties_by_golden():
    from handsearch.verify import rank_sum_pick

    assert rank_sum_pick(np.array([0.0, 5.0, 1.0]), np.array([1.0, 0.0, 2.0])) == 0
    assert rank_sum_pick(np.array([0.0, 1.0, 2.0]), np.array([2.0, 1.0, 0.0])) == 2  # all tie
    # equal scores share a rank, so they leave the golden order alone (not the index order)
    assert rank_sum_pick(np.zeros(4), np.array([3.0, 1.0, 2.0, 0.0])) == 3
    assert rank_sum_pick(np.array([1.0, 0.0, 0.0]), np.array([0.0, 2.0, 1.0])) == 2
