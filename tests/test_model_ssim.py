"""StackedSSIM is pytorch_msssim's SSIM (the training loss and the eval metric), with fewer convolution launches."""

from __future__ import annotations

import pytest
import torch

from nvsmask3d.model import StackedSSIM

pytorch_msssim = pytest.importorskip("pytorch_msssim")


@pytest.mark.parametrize("shape,seed", [((1, 3, 48, 64), 0), ((2, 3, 37, 53), 1), ((1, 3, 120, 160), 2)])
def test_stacked_ssim_is_pytorch_msssim(shape, seed) -> None:
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(*shape, generator=g)
    Y = (X + 0.2 * torch.randn(*shape, generator=g)).clamp(0, 1)
    ref = pytorch_msssim.SSIM(data_range=1.0, size_average=True, channel=3)
    xa, xb = X.clone().requires_grad_(True), X.clone().requires_grad_(True)
    a, b = ref(xa, Y), StackedSSIM(channel=3, data_range=1.0)(xb, Y)
    assert torch.equal(a, b)  # the same operations per map: bit-equal values
    a.backward()
    b.backward()
    assert torch.allclose(xa.grad, xb.grad, rtol=0, atol=1e-9)
    assert 0.0 < float(a) < 1.0


def test_model_uses_stacked_ssim(tiny_trained_demo) -> None:
    model, _ = tiny_trained_demo
    assert isinstance(model.ssim, StackedSSIM)
