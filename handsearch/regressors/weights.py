"""Network weights as the CNN and density model files store them: float16, rounded on a copy.

Weights are stored as float16 (half the file size). Saving rounds a copy only: the
network in hand keeps its float32 weights, so a training run that writes a checkpoint
after every improvement goes on from exactly the weights it had. Loading gives the
rounded values back as float32, so a loaded model is exactly the model on disk and
saving it again writes the same weights.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["loaded_state", "rounded_state", "stored_state"]


def stored_state(net: nn.Module) -> dict[str, torch.Tensor]:
    """What a model file stores of ``net``: its state with float tensors as float16 copies."""
    return {
        k: v.detach().half() if v.is_floating_point() else v.detach().clone()
        for k, v in net.state_dict().items()
    }


def loaded_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A stored state as the network loads it: float tensors as float32 (exactly the stored
    values)."""
    return {k: v.float() if v.is_floating_point() else v for k, v in state.items()}


def rounded_state(net: nn.Module) -> dict[str, torch.Tensor]:
    """The state a model loaded from ``net``'s file has: ``loaded_state(stored_state(net))``."""
    return loaded_state(stored_state(net))
