"""The policy-gradient fine-tune of HierCNN (Chapter 7.2.1): chains, credit, baseline, loop."""

import json

import numpy as np
import pytest
import torch

from handsearch.cli import main
from handsearch.hand.skeleton import FINGERS
from handsearch.regressors.cnn import HierCNN
from handsearch.regressors.fit_loop import TrainLog, fit_epochs
from handsearch.regressors.reinforce import (
    ReinforceConfig,
    _advantages,
    _rewards,
    chain_validation,
    draw_chains,
    finetune_reinforce,
    policy_gradient_loss,
)

torch.set_num_threads(2)


def _images(batch):
    return torch.from_numpy(batch.images[:, None].astype(np.float32))


def test_chains_with_no_spread_are_the_hierarchys_mean(tiny_hiercnn, labelled_crops):
    model = HierCNN.load(tiny_hiercnn)
    batch = labelled_crops.subset(range(5))
    with torch.no_grad():
        chains, logps = draw_chains(model.net_, _images(batch), torch.full((21, 3), 1e-7), 3,
                                    torch.Generator().manual_seed(0))  # fmt: skip
    assert chains.shape == (5, 3, 21, 3)
    assert [lp.shape for lp in logps] == [(5, 3)] + [(5, 3, 5)] * 3
    np.testing.assert_allclose(chains.numpy(), np.repeat(model.predict(batch)[:, None], 3, 1),
                               atol=1e-4)  # fmt: skip


def test_a_draw_is_charged_only_the_joints_that_depend_on_it():
    gen = torch.Generator().manual_seed(1)
    truth = torch.randn(2, 21, 3, generator=gen)
    chains = truth[:, None].repeat(1, 4, 1, 1) + 0.1 * torch.randn(2, 4, 21, 3, generator=gen)
    moved = chains.clone()
    moved[:, :, FINGERS[2][3]] += 1.0  # one finger's tip only
    before, after = _rewards(chains, truth), _rewards(moved, truth)
    assert torch.all(after[0] < before[0])  # the palm answers for every joint
    for layer in (1, 2, 3):
        changed = (after[layer] != before[layer]).any(dim=(0, 1))
        assert changed.tolist() == [False, False, True, False, False]  # that finger only


def test_the_leave_one_out_baseline_sums_to_zero_per_crop():
    rewards = [torch.randn(3, 6), torch.randn(3, 6, 5)]
    for a in _advantages(rewards):
        np.testing.assert_allclose(a.sum(1).numpy(), 0.0, atol=1e-5)


def test_the_policy_gradient_moves_the_means_towards_better_draws(tiny_hiercnn, labelled_crops):
    """On one crop with a large spread, the surrogate's gradient step lowers the expected
    chain error: the estimator points the right way."""
    model = HierCNN.load(tiny_hiercnn)
    batch = labelled_crops.subset(range(4))
    x, y = _images(batch), torch.from_numpy(batch.joints.astype(np.float32))
    sigma = torch.from_numpy(model.std_.astype(np.float32))

    def expected_error():
        with torch.no_grad():
            chains, _ = draw_chains(model.net_, x, sigma, 64, torch.Generator().manual_seed(5))
        return float(torch.linalg.norm(chains - y[:, None], dim=-1).mean())

    before = expected_error()
    opt = torch.optim.SGD(model.net_.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(2)
    for _ in range(10):
        opt.zero_grad()
        policy_gradient_loss(model.net_, x, y, sigma, 32, gen).backward()
        opt.step()
    assert expected_error() < before


def test_fit_epochs_keeps_the_start_when_no_epoch_beats_it():
    net = torch.nn.Linear(2, 1)
    start = {k: v.clone() for k, v in net.state_dict().items()}
    opt = torch.optim.SGD(net.parameters(), lr=0.5)
    log = fit_epochs(net, opt, lambda idx: net(torch.ones(len(idx), 2)).pow(2).mean(),
                     lambda: (1.0, np.zeros(4)), frames=4, epochs=2, batch_size=2,
                     patience=5, generator=torch.Generator().manual_seed(0), log=TrainLog(),
                     start_score=0.5)  # fmt: skip
    assert log.best_epoch == -1
    for k, v in net.state_dict().items():
        torch.testing.assert_close(v, start[k])


def test_the_fine_tune_never_leaves_the_model_worse_on_its_validation_chains(
    tiny_hiercnn, labelled_crops
):
    model = HierCNN.load(tiny_hiercnn)
    val = labelled_crops.subset(range(24, 30))
    validate = chain_validation(model, val, 4)  # the starting spread, fixed draws
    before, _ = validate()
    log = finetune_reinforce(
        model,
        labelled_crops.subset(range(24)),
        val=val,
        config=ReinforceConfig(epochs=2, batch_size=8, samples=4),
        seed=0,
    )
    assert len(log.start_mm) == 4 and log.best_epoch in (-1, 0, 1)
    assert log.start_score == pytest.approx(before)
    assert validate()[0] <= before + 1e-9  # the kept weights: the start or better
    with pytest.raises(ValueError, match="samples must be >= 2"):
        ReinforceConfig(samples=1)
    with pytest.raises(ValueError, match="starts from a trained HierCNN"):
        finetune_reinforce(HierCNN(), labelled_crops)


def test_cli_train_cnn_pg_writes_a_hiercnn_with_its_card(tiny_hiercnn, tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["data", "synth", "--frames", "24", "--out", str(data), "--quiet"]) == 0
    out = tmp_path / "pg.pt"
    args = ["train", "cnn-pg", "--data", str(data), "--frames", "0", "--epochs", "1",
            "--samples", "4", "--init", str(tiny_hiercnn), "--center", "depth",
            "--quiet"]  # fmt: skip
    assert main([*args, "--out", str(out)]) == 0
    assert HierCNN.load(out).net_ is not None
    card = json.loads((tmp_path / "pg.pt.card.json").read_text())
    assert card["regressor"] == "cnn-pg" and card["options"]["init"] == str(tiny_hiercnn)
    chains = card["chain_validation_mm_per_layer"]
    assert card["options"]["samples"] == 4 and len(chains["start"]) == 4
    assert len(chains["epochs"]) == 1 and card["best_epoch"] in (0, 1)
    capsys.readouterr()
    bad = {("--init", str(tmp_path / "none.pt")): "--init: no model file at",
           ("--samples", "1"): "--samples >= 2",
           ("--draw-scale", "0"): "--draw-scale > 0"}  # fmt: skip
    for extra, message in bad.items():
        assert main([*args, *extra, "--out", str(tmp_path / "x.pt")]) == 2
        assert message in capsys.readouterr().err
    assert (
        main(["train", "forest", "--init", str(tiny_hiercnn), "--out", str(tmp_path / "y.pt")]) == 2
    )
    assert "--init is an option of cnn, cnn-ego" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists() and not (tmp_path / "y.pt").exists()
