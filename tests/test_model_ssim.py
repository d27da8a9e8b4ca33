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


@pytest.mark.parametrize("step", [100_001, 100_000])  # without and with splatfacto's scale regularisation
def test_fused_and_autograd_image_losses_agree(tiny_trained_demo, step) -> None:
    model, _ = tiny_trained_demo
    g = torch.Generator().manual_seed(0)
    gt = torch.rand(48, 64, 3, generator=g)
    saved = model.step, model.config.fused_loss
    model.step = step  # past the resolution schedule: full-size images
    losses, grads = {}, {}
    try:
        for fused in (True, False):
            model.config.fused_loss = fused
            pred = (gt + 0.1 * torch.randn(48, 64, 3, generator=torch.Generator().manual_seed(1))).clamp(0, 1)
            pred.requires_grad_(True)
            out = model.get_loss_dict({"rgb": pred, "background": torch.zeros(3)}, {"image": gt})
            losses[fused] = out
            out["main_loss"].backward()
            grads[fused] = pred.grad
    finally:
        model.step, model.config.fused_loss = saved
    assert set(losses[True]) == set(losses[False])
    for key in losses[True]:
        assert torch.allclose(losses[True][key], losses[False][key], rtol=0, atol=1e-6), key
    assert torch.allclose(grads[True], grads[False], rtol=0, atol=1e-5 * float(grads[False].abs().max()))
