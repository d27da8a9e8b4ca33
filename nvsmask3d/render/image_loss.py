"""splatfacto's image loss, ``(1 - λ) · L1 + λ · (1 - SSIM)``, as one autograd function with a written-out backward.

The SSIM is pytorch_msssim's ``ssim(X, Y, data_range=1, size_average=True, win_size=11, win_sigma=1.5,
K=(0.01, 0.03))`` (the one splatfacto trains with): the mean over images, channels and valid pixels of the SSIM map
of a separable Gaussian filtering without padding (a dimension shorter than the window is not filtered, as
pytorch_msssim does). The L1 is ``mean(|gt - pred|)`` over the images as given. Same function, fewer passes:

- forward: the five maps (pred, gt, pred², gt², pred·gt) are filtered as one grouped separable convolution (two
  launches), and the per-pixel partial derivatives the backward needs are computed with the SSIM map;
- backward: only the three maps that depend on the prediction (d/dμ_pred, d/dσ²_pred, d/dσ_pred,gt) are filtered
  back (the transposed convolution, again two launches), instead of autograd's fifteen-channel
  transposed convolutions and the chain of elementwise backward kernels;
- the elementwise parts (building the stack, the SSIM map and its partials, the final gradient) are three plain
  functions; :class:`L1SSIMLoss` runs them through ``torch.compile`` on CUDA, which fuses each into one or two
  kernels. They are the same Python code either way, and eager on CPU or when compiling is unavailable.

No gradient flows to the target (``gt``); use :func:`l1_ssim_loss_reference` (plain autograd) for that.
"""

from __future__ import annotations

import functools
from typing import Callable, Dict, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor

WIN_SIZE = 11
WIN_SIGMA = 1.5
K1, K2 = 0.01, 0.03
DATA_RANGE = 1.0
C1 = (K1 * DATA_RANGE) ** 2
C2 = (K2 * DATA_RANGE) ** 2


def gaussian_window(size: int = WIN_SIZE, sigma: float = WIN_SIGMA) -> Tensor:
    """[size] float32 Gaussian weights summing to one, computed as pytorch_msssim's ``_fspecial_gauss_1d``."""
    coords = torch.arange(size, dtype=torch.float)
    coords -= size // 2
    g = torch.exp(-(coords**2) / (2 * sigma**2))
    g /= g.sum()
    return g


@functools.lru_cache(maxsize=64)
def _weights(device: torch.device, dtype: torch.dtype, groups: int) -> Tensor:
    """[groups, 1, 1, WIN_SIZE] conv weights along W (``.transpose(2, 3)``: along H), pytorch_msssim's layout; made
    once per device, dtype and channel count (a copy to the GPU every call would wait for the GPU)."""
    return gaussian_window().to(device, dtype).reshape(1, 1, 1, -1).repeat(groups, 1, 1, 1)


def gaussian_filter(x: Tensor) -> Tensor:
    """Valid separable Gaussian filtering of each channel of x [B, G, H, W]: along H, then along W; a dimension
    shorter than the window is left unfiltered (pytorch_msssim's ``gaussian_filter``)."""
    w = _weights(x.device, x.dtype, x.shape[1])
    out = x
    if x.shape[2] >= WIN_SIZE:
        out = F.conv2d(out, w.transpose(2, 3), groups=x.shape[1])
    if x.shape[3] >= WIN_SIZE:
        out = F.conv2d(out, w, groups=x.shape[1])
    return out


def gaussian_filter_transposed(y: Tensor, height: int, width: int) -> Tensor:
    """The adjoint of :func:`gaussian_filter` for an input of size (height, width): [B, G, h, w] -> [B, G, H, W]."""
    # The window is symmetric, so the adjoint of a valid correlation is the full correlation: the same depthwise
    # conv2d with WIN_SIZE - 1 zeros of padding (cuDNN's fast depthwise forward kernel; its transposed
    # convolution was measured three times slower on an H100).
    w = _weights(y.device, y.dtype, y.shape[1])
    out = y
    if width >= WIN_SIZE:
        out = F.conv2d(out, w, padding=(0, WIN_SIZE - 1), groups=y.shape[1])
    if height >= WIN_SIZE:
        out = F.conv2d(out, w.transpose(2, 3), padding=(WIN_SIZE - 1, 0), groups=y.shape[1])
    return out


def valid_length(size: int) -> int:
    """Length of a dimension of ``size`` after :func:`gaussian_filter`."""
    return size - WIN_SIZE + 1 if size >= WIN_SIZE else size


def _channels_first(img: Tensor) -> Tensor:
    """[H, W, C] or [B, H, W, C] -> [B, C, H, W] (a view)."""
    return (img[None] if img.ndim == 3 else img).permute(0, 3, 1, 2)


# ------------------------------------------------------------------ the elementwise parts (compiled on CUDA)
def stack_maps(pred: Tensor, gt: Tensor) -> Tuple[Tensor, Tensor]:
    """(the [B, 5C, H, W] stack pred, gt, pred², gt², pred·gt; the L1 term mean |gt - pred|) of channel-last
    images."""
    X, Y = _channels_first(pred), _channels_first(gt)
    return torch.cat([X, Y, X * X, Y * Y, X * Y], dim=1), torch.abs(gt - pred).mean()


def ssim_terms(filtered: Tensor, channels: int, with_partials: bool) -> Tuple[Tensor, Optional[Tensor]]:
    """(mean SSIM, [B, 3C, h, w] partial derivatives of the SSIM map w.r.t. μ_pred, E[pred²] and E[pred·gt], or
    None) from the filtered stack. The SSIM map is pytorch_msssim's expression term for term (its X is gt, Y is
    pred; every sum and product here is commutative, so the values are the same)."""
    mu1, mu2, xx, yy, xy = filtered.split(channels, dim=1)  # 1: pred, 2: gt
    mu1_sq, mu2_sq, mu1_mu2 = mu1.pow(2), mu2.pow(2), mu1 * mu2
    sigma1_sq, sigma2_sq, sigma12 = xx - mu1_sq, yy - mu2_sq, xy - mu1_mu2
    a2 = 2 * sigma12 + C2
    b2 = sigma1_sq + sigma2_sq + C2
    a1 = 2 * mu1_mu2 + C1
    b1 = mu1_sq + mu2_sq + C1
    cs_map = a2 / b2
    lum = a1 / b1
    ssim_map = lum * cs_map
    ssim = torch.flatten(ssim_map, 2).mean(-1).mean()
    if not with_partials:
        return ssim, None
    # ssim_map = (a1 / b1)(a2 / b2); a1 = 2 μ1 μ2 + C1, b1 = μ1² + μ2² + C1, a2 = 2 (E[xy] - μ1 μ2) + C2,
    # b2 = (E[x²] - μ1²) + (E[y²] - μ2²) + C2, with x = pred:
    d_mu1 = 2 * (mu2 * cs_map - mu1 * ssim_map) / b1 + 2 * (mu1 * ssim_map - mu2 * lum) / b2
    d_xx = -ssim_map / b2
    d_xy = 2 * lum / b2
    return ssim, torch.cat([d_mu1, d_xx, d_xy], dim=1)


def pred_gradient(back: Tensor, pred: Tensor, gt: Tensor, k_ssim: Tensor, k_l1: Tensor) -> Tensor:
    """d loss / d pred (channel-last, pred's shape) from the back-filtered partials [B, 3C, H, W]:
    ``k_ssim · (G'[d_μ] + 2 pred G'[d_xx] + gt G'[d_xy]) + k_l1 · sign(pred - gt)``."""
    channels = pred.shape[-1]
    f_mu, f_xx, f_xy = back.permute(0, 2, 3, 1).split(channels, dim=-1)  # channel-last views
    if pred.ndim == 3:
        f_mu, f_xx, f_xy = f_mu[0], f_xx[0], f_xy[0]
    return k_ssim * (f_mu + 2 * pred * f_xx + gt * f_xy) + k_l1 * torch.sign(pred - gt)


_PARTS: Dict[str, Callable] = {"stack": stack_maps, "ssim": ssim_terms, "grad": pred_gradient}


class _L1SSIM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, pred: Tensor, gt: Tensor, ssim_lambda: float, parts: Dict[str, Callable]) -> Tensor:  # type: ignore[override]
        stack, l1 = parts["stack"](pred, gt)
        C, H, W = pred.shape[-1], stack.shape[2], stack.shape[3]
        filtered = gaussian_filter(stack)
        del stack
        ssim, partials = parts["ssim"](filtered, C, ctx.needs_input_grad[0])
        del filtered
        if partials is not None:
            ctx.save_for_backward(pred, gt, partials)
            ctx.meta = (ssim_lambda, parts, H, W)
        return (1 - ssim_lambda) * l1 + ssim_lambda * (1 - ssim)  # splatfacto's expression

    @staticmethod
    def backward(ctx, grad: Tensor):  # type: ignore[override]
        pred, gt, partials = ctx.saved_tensors
        ssim_lambda, parts, H, W = ctx.meta
        back = gaussian_filter_transposed(partials, H, W)
        del partials
        # The SSIM is a mean over B·C·h·w map values, the L1 a mean over every value of pred.
        n_ssim = back.shape[0] * pred.shape[-1] * valid_length(H) * valid_length(W)
        k_ssim = grad * (-ssim_lambda / n_ssim)
        k_l1 = grad * (1 - ssim_lambda) / pred.numel()
        return parts["grad"](back, pred, gt, k_ssim, k_l1), None, None, None


def l1_ssim_loss(pred: Tensor, gt: Tensor, ssim_lambda: float, parts: Optional[Dict[str, Callable]] = None) -> Tensor:
    """splatfacto's image loss ``(1 - λ) · mean|gt - pred| + λ · (1 - SSIM(gt, pred))`` of channel-last images.

    Args:
        pred: [H, W, C] or [B, H, W, C] rendered image(s), values in [0, 1].
        gt: The target(s), pred's shape; it receives no gradient (when it requires one, the loss is
            :func:`l1_ssim_loss_reference`'s, through autograd).
        ssim_lambda: λ.
        parts: The elementwise functions to use (default: this module's, eagerly; :class:`L1SSIMLoss` passes
            compiled ones).

    Returns:
        The scalar loss, differentiable w.r.t. ``pred``.
    """
    assert pred.shape == gt.shape and pred.ndim in (3, 4), (pred.shape, gt.shape)
    if gt.requires_grad:
        return l1_ssim_loss_reference(pred, gt, ssim_lambda)
    return _L1SSIM.apply(pred, gt, float(ssim_lambda), parts or _PARTS)


def l1_ssim_loss_reference(pred: Tensor, gt: Tensor, ssim_lambda: float) -> Tensor:
    """The same loss through plain autograd (both images receive gradients)."""
    assert pred.shape == gt.shape and pred.ndim in (3, 4), (pred.shape, gt.shape)
    stack, l1 = stack_maps(pred, gt)
    ssim, _ = ssim_terms(gaussian_filter(stack), pred.shape[-1], False)
    return (1 - ssim_lambda) * l1 + ssim_lambda * (1 - ssim)


class L1SSIMLoss:
    """:func:`l1_ssim_loss` with its elementwise parts ``torch.compile``d on CUDA (dynamic shapes: one compilation
    per part for every image size). A part that fails to compile on its first call (no Triton, no compiler) runs
    eagerly, and so do all parts from then on, after one notice. On CPU the parts always run eagerly.

    Args:
        ssim_lambda: λ.
        compile: Compile on the devices of ``compile_devices`` (True) or never (False).
        notice: Called with one line when compiling fails.
        compile_devices: Device types whose calls use the compiled parts (CUDA; the tests add "cpu").
    """

    def __init__(self, ssim_lambda: float, compile: bool = True, notice: Optional[Callable[[str], None]] = None,
                 compile_devices: Tuple[str, ...] = ("cuda",)) -> None:
        self.ssim_lambda = float(ssim_lambda)
        self.compile = compile
        self.compile_devices = tuple(compile_devices)
        self.notice = notice
        self.failed = False
        """True once a compilation failed: every call is eager from then on."""
        self._compiled: Optional[Dict[str, Callable]] = None
        self._ok: set = set()

    def _guarded(self, name: str) -> Callable:
        eager = _PARTS[name]
        compiled = torch.compile(eager, dynamic=True, fullgraph=True)

        def call(*args):
            if self.failed:
                return eager(*args)
            if name in self._ok:
                return compiled(*args)
            try:  # the first call compiles; the parts are pure functions, so a failed one just runs eagerly
                out = compiled(*args)
            except Exception as err:  # inductor, Triton or the C++ compiler
                self.failed = True
                if self.notice is not None:
                    self.notice(f"torch.compile of the image loss is unavailable ({type(err).__name__}: "
                                f"{str(err).splitlines()[0] if str(err) else ''}); the loss runs eagerly (the same "
                                "function)")
                return eager(*args)
            self._ok.add(name)
            return out

        return call

    def parts(self, device: torch.device) -> Optional[Dict[str, Callable]]:
        """The parts a call on ``device`` uses (None: the eager ones)."""
        if not (self.compile and device.type in self.compile_devices and not self.failed):
            return None
        if self._compiled is None:
            self._compiled = {name: self._guarded(name) for name in _PARTS}
        return self._compiled

    def __call__(self, pred: Tensor, gt: Tensor) -> Tensor:
        return l1_ssim_loss(pred, gt, self.ssim_lambda, self.parts(pred.device))
