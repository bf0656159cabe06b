"""Networks switched to inference: ``eval()`` only when a network is not in it already."""

from __future__ import annotations

from torch import nn

__all__ = ["for_inference"]


def for_inference(net: nn.Module) -> nn.Module:
    """``net`` in eval mode.

    ``Module.eval()`` walks every submodule and sets an attribute on each, which costs
    more than a small forward pass: with the hierarchical CNN behind
    ``HierarchicalPose-v0`` it was 8 % of an environment step, called on every proposal.
    Training sets the whole network's mode (``net.train()``), so the top module's flag
    tells.
    """
    if net.training:
        net.eval()
    return net
