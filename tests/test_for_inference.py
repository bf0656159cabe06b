"""for_inference: a network switched to eval mode once, not walked again on every call."""

import torch
from torch import nn

from handsearch.regressors.inference import for_inference


def test_a_training_network_is_switched_and_an_evaluating_one_left_alone(monkeypatch):
    net = nn.Sequential(nn.Linear(3, 4), nn.Dropout(0.5), nn.BatchNorm1d(4))
    assert net.training
    assert for_inference(net) is net
    assert not any(m.training for m in net.modules())
    x = torch.randn(6, 3)
    assert torch.equal(net(x), net(x))  # no dropout, running statistics
    calls = []
    monkeypatch.setattr(nn.Module, "eval", lambda self: calls.append(self) or self)
    for_inference(net)
    assert calls == []  # already evaluating: no walk over the modules
    net.train()
    for_inference(net)
    assert calls == [net]
