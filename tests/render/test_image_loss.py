"""The fused image loss is splatfacto's (1 - λ) L1 + λ (1 - SSIM) with pytorch_msssim's SSIM: values and gradients."""

from __future__ import annotations

import pytest
import torch

from nvsmask3d.render.image_loss import (
    L1SSIMLoss,
    gaussian_filter,
    gaussian_filter_transposed,
    l1_ssim_loss,
    l1_ssim_loss_reference,
)

pytorch_msssim = pytest.importorskip("pytorch_msssim")

LAMBDA = 0.2  # splatfacto's ssim_lambda


def splatfacto_loss(pred: torch.Tensor, gt: torch.Tensor, lam: float = LAMBDA) -> torch.Tensor:
    """splatfacto's get_loss_dict main_loss for [H, W, 3] (or [B, H, W, 3]) images."""
    to_bchw = (lambda x: x.permute(2, 0, 1)[None]) if pred.ndim == 3 else (lambda x: x.permute(0, 3, 1, 2))
    l1 = torch.abs(gt - pred).mean()
    sim = 1 - pytorch_msssim.ssim(to_bchw(gt), to_bchw(pred), data_range=1.0, size_average=True)
    return (1 - lam) * l1 + lam * sim


def _images(shape, seed):
    g = torch.Generator().manual_seed(seed)
    gt = torch.rand(*shape, generator=g)
    pred = (gt + 0.2 * torch.randn(*shape, generator=g)).clamp(0, 1)
    return pred, gt


def _assert_same(pred, gt, fn, lam=LAMBDA):
    a, b = pred.clone().requires_grad_(True), pred.clone().requires_grad_(True)
    ref, ours = splatfacto_loss(a, gt, lam), fn(b, gt, lam)
    r, o = float(ref.detach()), float(ours.detach())
    assert abs(r - o) <= 1e-5 * max(1.0, abs(r)), (r, o)
    ref.backward()
    ours.backward()
    # Per-pixel gradients of a mean are ~1 / #pixels: compared relative to their largest magnitude.
    scale = float(a.grad.abs().max())
    assert scale > 0
    assert float((a.grad - b.grad).abs().max()) <= 1e-5 * scale, float((a.grad - b.grad).abs().max()) / scale


@pytest.mark.filterwarnings("ignore:Skipping Gaussian Smoothing")  # pytorch_msssim, on the short dimensions
@pytest.mark.parametrize(
    "shape,seed",
    [
        ((48, 64, 3), 0),
        ((37, 53, 3), 1),  # odd sizes
        ((11, 11, 3), 2),  # exactly one window
        ((9, 30, 3), 3),  # shorter than the window in H: that dimension is not filtered (pytorch_msssim's rule)
        ((30, 7, 3), 4),
        ((170, 300, 3), 5),  # the 680x1200 Replica frames at a quarter of their size
        ((2, 41, 33, 3), 6),  # a batch
    ],
)
def test_fused_loss_is_splatfacto_loss(shape, seed) -> None:
    pred, gt = _images(shape, seed)
    _assert_same(pred, gt, l1_ssim_loss)
    _assert_same(pred, gt, l1_ssim_loss_reference)


@pytest.mark.parametrize("lam", [0.0, 0.2, 1.0])
def test_every_lambda(lam) -> None:
    pred, gt = _images((40, 52, 3), 7)
    _assert_same(pred, gt, l1_ssim_loss, lam)


def test_values_without_gradient_and_equal_images() -> None:
    pred, gt = _images((40, 52, 3), 8)
    assert torch.equal(l1_ssim_loss(pred, gt, LAMBDA), l1_ssim_loss(pred.clone().requires_grad_(True), gt, LAMBDA).detach())
    same = l1_ssim_loss(gt.clone().requires_grad_(True), gt, LAMBDA)
    assert abs(float(same.detach())) < 1e-6
    # a target that requires grad gets its gradient through the autograd reference
    g = gt.clone().requires_grad_(True)
    l1_ssim_loss(pred, g, LAMBDA).backward()
    assert g.grad is not None and float(g.grad.abs().max()) > 0


def test_filter_transposed_is_the_adjoint() -> None:
    g = torch.Generator().manual_seed(9)
    for H, W in [(37, 53), (9, 30), (11, 12)]:
        x = torch.randn(2, 4, H, W, generator=g, dtype=torch.float64)
        fx = gaussian_filter(x)
        y = torch.randn(fx.shape, generator=g, dtype=torch.float64)
        gty = gaussian_filter_transposed(y, H, W)
        assert gty.shape == x.shape
        assert torch.allclose((fx * y).sum(), (x * gty).sum(), rtol=1e-12)


def test_loss_object_is_eager_on_cpu() -> None:
    loss = L1SSIMLoss(LAMBDA)
    assert loss.parts(torch.device("cpu")) is None
    assert loss.parts(torch.device("cuda")) is not None  # compiled lazily: nothing is compiled here
    assert L1SSIMLoss(LAMBDA, compile=False).parts(torch.device("cuda")) is None
    pred, gt = _images((40, 52, 3), 10)
    assert torch.equal(loss(pred, gt), l1_ssim_loss(pred, gt, LAMBDA))


@pytest.mark.slow
def test_compiled_parts_are_the_same_function() -> None:
    """The parts torch.compile runs on CUDA, compiled here for the CPU (the same graphs, other code generation)."""
    notices = []
    loss = L1SSIMLoss(LAMBDA, notice=notices.append, compile_devices=("cpu",))
    for shape, seed in [((48, 64, 3), 11), ((37, 53, 3), 12)]:  # two sizes, one compilation (dynamic shapes)
        pred, gt = _images(shape, seed)
        _assert_same(pred, gt, lambda p, t, lam: loss(p, t))
    if loss.failed:  # no C++ compiler for inductor here: the fallback ran, with its notice
        assert len(notices) == 1 and "eagerly" in notices[0]
    else:
        assert not notices
