"""The epoch loop both network trainers share (regressors/fit_loop.py), and their layer errors."""

import numpy as np
import pytest
import torch
from torch import nn

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand.skeleton import LAYERS
from handsearch.metrics import joint_errors
from handsearch.regressors import CropBatch
from handsearch.regressors.fit_loop import TrainLog, fit_epochs
from handsearch.regressors.training import layer_errors_mm

torch.set_num_threads(1)


def _assert_same_state(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def _linear_problem(seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(12, 3, generator=gen)
    y = x @ torch.tensor([[1.0], [-2.0], [0.5]])
    torch.manual_seed(seed)
    net = nn.Linear(3, 1)

    def batch_loss(idx):
        return nn.functional.mse_loss(net(x[idx]), y[idx])

    return net, batch_loss, gen


def test_the_loop_stops_after_patience_and_keeps_the_best_weights():
    net, batch_loss, gen = _linear_problem()
    scores = iter([3.0, 2.0, 2.5, 1.0, 4.0, 5.0, 0.5])
    snapshots, epochs_seen = {}, []

    def validate():
        return next(scores), np.arange(4.0)

    def on_improvement():
        snapshots[len(epochs_seen)] = {k: v.clone() for k, v in net.state_dict().items()}

    log = fit_epochs(
        net, torch.optim.SGD(net.parameters(), lr=0.05), batch_loss, validate, frames=12,
        epochs=10, batch_size=4, patience=2, generator=gen, log=TrainLog(),
        on_improvement=on_improvement, progress=lambda e, loss, mm: epochs_seen.append(e),
    )  # fmt: skip
    assert epochs_seen == [0, 1, 2, 3, 4, 5]  # two epochs without a lower score after epoch 3
    assert sorted(snapshots) == [0, 1, 3] and log.best_epoch == 3
    assert len(log.loss) == 6 and log.val_mm == [[0.0, 1.0, 2.0, 3.0]] * 6
    assert log.loss[-1] < log.loss[0]  # the loss of the linear problem falls
    _assert_same_state(net.state_dict(), snapshots[3])
    assert not net.training


def test_the_loop_clips_the_gradient_norm():
    moved = {}
    for clip in (None, 1e-3):
        net, batch_loss, gen = _linear_problem()
        start = torch.cat([p.detach().flatten().clone() for p in net.parameters()])
        fit_epochs(
            net, torch.optim.SGD(net.parameters(), lr=1.0), batch_loss, lambda: (0.0, np.zeros(4)),
            frames=12, epochs=1, batch_size=12, patience=1, generator=gen, log=TrainLog(),
            grad_clip=clip,
        )  # fmt: skip
        end = torch.cat([p.detach().flatten() for p in net.parameters()])
        moved[clip] = float(torch.linalg.norm(end - start))
    assert moved[1e-3] <= 1e-3 * (1 + 1e-4) < moved[None]  # float32 arithmetic


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"epochs": 0}, "epochs >= 1, got 0"),
        ({"batch_size": 0}, "batch_size >= 1, got 0"),
        ({"frames": 0}, "frames >= 1, got 0"),
        ({"score": float("nan")}, "diverged: no epoch of 3 gave a finite validation score"),
    ],
)
def test_the_loop_refuses_what_it_cannot_train(options, message):
    net, batch_loss, gen = _linear_problem()
    score = options.pop("score", 1.0)
    kwargs = {"frames": 12, "epochs": 3, "batch_size": 4, **options}
    with pytest.raises(ValueError, match=message):
        fit_epochs(net, torch.optim.SGD(net.parameters(), lr=0.1), batch_loss,
                   lambda: (score, np.zeros(4)), patience=5, generator=gen, log=TrainLog(),
                   **kwargs)  # fmt: skip


def test_layer_errors_are_the_metrics_joint_errors_and_nan_where_a_prediction_is():
    crops = CropBatch.from_frames(generate_frames(3, SyntheticConfig(view="third"), seed=5))
    pred = crops.joints + np.random.default_rng(0).normal(0, 0.05, crops.joints.shape)
    err = joint_errors(crops.to_xyz(pred), crops.to_xyz(crops.joints))
    expected = [err[:, list(ids)].mean() for ids in LAYERS]
    np.testing.assert_array_equal(layer_errors_mm(pred, crops), expected)
    pred[1, LAYERS[2][0], 0] = np.nan  # one diverged coordinate: its layer only
    got = layer_errors_mm(pred, crops)
    assert np.isnan(got[2]) and np.all(np.isfinite(got[[0, 1, 3]]))
    np.testing.assert_array_equal(got[[0, 1, 3]], np.array(expected)[[0, 1, 3]])
