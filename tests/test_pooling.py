"""The 2×2 max pooling of the CNNs gives exactly torch's numbers, in either memory format."""

import contextlib

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from handsearch.regressors.pooling import MaxPool2x2, max_pool2x2


@contextlib.contextmanager
def _compiled_min(value: int):
    """Stacks of at least ``value`` numbers take the compiled pass inside the block."""
    import handsearch.regressors.pooling as pooling

    before, pooling.COMPILED_MIN = pooling.COMPILED_MIN, value
    try:
        yield
    finally:
        pooling.COMPILED_MIN = before


@pytest.mark.parametrize("compiled_min", [0, 1 << 30], ids=["compiled", "strided"])
@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 3), c=st.integers(1, 4), h=st.integers(2, 19), w=st.integers(2, 19),
       channels_last=st.booleans(), seed=st.integers(0, 2**16))  # fmt: skip
def test_max_pool2x2_is_torchs_max_pool(compiled_min, n, c, h, w, channels_last, seed):
    x = torch.randn(n, c, h, w, generator=torch.Generator().manual_seed(seed))
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    with _compiled_min(compiled_min):
        assert torch.equal(max_pool2x2(x), F.max_pool2d(x, 2))
        assert torch.equal(MaxPool2x2()(x), F.max_pool2d(x, 2))
        if h >= 4 and w >= 4:
            assert torch.equal(max_pool2x2(x, times=2), F.max_pool2d(x, 4))


def test_the_gradient_reaches_each_window_maximum_only():
    x = torch.randn(2, 3, 6, 8, generator=torch.Generator().manual_seed(0), requires_grad=True)
    max_pool2x2(x).sum().backward()
    ref = x.detach().clone().requires_grad_(True)
    F.max_pool2d(ref, 2).sum().backward()
    assert torch.equal(x.grad, ref.grad)  # distinct values: no ties


@pytest.mark.parametrize("times", [0, 1])
def test_no_window_is_made_from_a_dropped_odd_row(times):
    x = torch.arange(15.0).view(1, 1, 3, 5)
    out = max_pool2x2(x, times=times)
    assert out.shape == ((1, 1, 3, 5) if times == 0 else (1, 1, 1, 2))


def test_training_uses_torchs_kernel_and_inference_the_maxima(monkeypatch):
    import handsearch.regressors.pooling as pooling

    calls = []
    monkeypatch.setattr(pooling, "max_pool2x2", lambda x, times=1: calls.append(times) or x)
    x = torch.randn(1, 2, 4, 4, requires_grad=True)
    assert pooling.max_pool(x).shape == (1, 2, 2, 2) and calls == []  # training: torch's
    with torch.no_grad():
        pooling.max_pool(x, times=2)
    assert calls == [2]


def test_nan_propagates_as_in_torchs_pooling_on_both_paths():
    x = torch.randn(2, 3, 6, 6, generator=torch.Generator().manual_seed(3))
    x[0, 1, 2, 3] = float("nan")
    x[1, 2, 0, 0] = float("nan")
    with _compiled_min(0):
        for y in (x, x.contiguous(memory_format=torch.channels_last)):  # compiled / strided
            torch.testing.assert_close(max_pool2x2(y), F.max_pool2d(y, 2), equal_nan=True,
                                       rtol=0, atol=0)  # fmt: skip
