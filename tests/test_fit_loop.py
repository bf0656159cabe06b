"""The shared epoch loop: the learning-rate schedules and their checks."""

import math

import numpy as np
import pytest
import torch

from handsearch.regressors.fit_loop import COSINE_FLOOR, TrainLog, fit_epochs
from handsearch.regressors.training import TrainConfig


def _fit(schedule: str, epochs: int = 4, frames: int = 20, batch_size: int = 8):
    """A one-weight regression; returns the learning rate seen at every minibatch."""
    torch.manual_seed(0)
    net = torch.nn.Linear(1, 1)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    x = torch.linspace(-1, 1, frames)[:, None]
    y = 3 * x
    rates: list[float] = []

    def batch_loss(idx):
        rates.append(opt.param_groups[0]["lr"])
        return ((net(x[idx]) - y[idx]) ** 2).mean()

    def validate():
        with torch.no_grad():
            error = float(((net(x) - y) ** 2).mean())
        return error, np.array([error])

    fit_epochs(net, opt, batch_loss, validate, frames=frames, epochs=epochs,
               batch_size=batch_size, patience=epochs, generator=torch.Generator().manual_seed(0),
               log=TrainLog(), lr_schedule=schedule)  # fmt: skip
    return np.array(rates)


def test_constant_keeps_the_rate_and_cosine_anneals_it_to_its_floor():
    assert np.all(_fit("constant") == 0.1)
    rates = _fit("cosine")
    steps = 4 * math.ceil(20 / 8)
    assert len(rates) == steps and rates[0] == pytest.approx(0.1)
    assert np.all(np.diff(rates) < 0)  # falls at every minibatch
    floor = 0.1 * COSINE_FLOOR
    expected = floor + (0.1 - floor) * 0.5 * (1 + np.cos(np.pi * np.arange(steps) / steps))
    np.testing.assert_allclose(rates, expected, rtol=1e-9)


def test_an_unknown_schedule_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown lr_schedule 'step'"):
        _fit("step")
    with pytest.raises(ValueError, match="unknown lr_schedule 'linear'"):
        TrainConfig(lr_schedule="linear")
    assert TrainConfig().lr_schedule == "cosine"
