"""The blur reverse mask prompt: the object kept sharp, everything else Gaussian-blurred, a square around it.

Decisions (docs/method.md#prompts): the pixel mask is closed (5×5 max-pool dilation, then erosion as
−maxpool(−x); outside the image counts as background for the dilation and as foreground for the erosion, so the
closing never shrinks the mask); the whole image is Gaussian-blurred (41×41, σ = 5, reflect-101 border like
OpenCV's default) and kept sharp (bit-identical) inside the closed mask; the prompt is the square of side
int(max(w, h) / 0.7) centred on the tight box (top-left = floor((x0 + x1 − side) / 2)), clamped to the image (a
square clipped by the border becomes a rectangle and is then stretched like a crop). :func:`blur_prompts` closes
and blurs only the square plus a margin, with the full image's result.
"""

from __future__ import annotations

from typing import Optional, Protocol

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.nvs.prompts.batch import views_per_chunk
from nvsmask3d.nvs.prompts.crops import ClipInput, crop_and_resize, gather_patches
from nvsmask3d.nvs.prompts.masks import box_wh, close_mask, unit_float


class BlurSettings(Protocol):
    """What the blur prompts read of the prompt settings (:class:`~nvsmask3d.nvs.prompts.config.PromptConfig` is
    one; declared here because the settings import the kinds table, which holds this prompt's builder)."""

    clip_size: int
    """Side of the square prompt image."""
    blur_kernel: int
    """Gaussian blur kernel size (odd)."""
    blur_sigma: float
    """Gaussian blur sigma (pixels)."""
    blur_square_scale: float
    """The square's side is int(max(w, h) / blur_square_scale)."""
    closing_kernel: int
    """Max-pool kernel (odd) of the mask's closing."""
    max_chunk_bytes: int
    clip_input: ClipInput
    """'stretch' or 'center-crop' (:func:`~nvsmask3d.nvs.prompts.crops.crop_and_resize`)."""
    """Working-memory budget of one chunk."""


def blur_crop_boxes(boxes: Int[Tensor, "v 4"], W: int, H: int, scale: float = 0.7) -> Int[Tensor, "v 4"]:
    """The blur prompt's square: side int(max(w, h) / scale), centred on the box, clamped to the image.

    The square's top-left corner is floor((x0 + x1 − side) / 2), floor((y0 + y1 − side) / 2) (the box centre minus
    half the side, rounded down); the corners are then clamped to [0, W] × [0, H].

    Returns:
        [V, 4] long (x0, y0, x1, y1), exclusive.
    """
    assert boxes.ndim == 2 and boxes.shape[1] == 4, tuple(boxes.shape)
    b = boxes.to(torch.long)
    w, h = box_wh(b)
    side = torch.floor(torch.maximum(w, h).to(torch.float64) / float(scale)).to(torch.long)  # == int(m / scale)
    x0 = torch.div(b[:, 0] + b[:, 2] - side, 2, rounding_mode="floor")
    y0 = torch.div(b[:, 1] + b[:, 3] - side, 2, rounding_mode="floor")
    out = torch.stack([x0, y0, x0 + side, y0 + side], dim=1)
    lim = torch.tensor([int(W), int(H), int(W), int(H)], device=b.device)
    return torch.minimum(out.clamp(min=0), lim)


def gaussian_kernel1d(kernel: int, sigma: float, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """Normalised 1-D Gaussian taps exp(−x²/2σ²), x = −k//2 .. k//2 (computed in float64, like OpenCV)."""
    assert kernel >= 1 and kernel % 2 == 1, kernel
    x = torch.arange(kernel, dtype=torch.float64, device=device) - kernel // 2
    g = torch.exp(-(x * x) / (2.0 * float(sigma) ** 2))
    return (g / g.sum()).to(dtype)


def gaussian_blur(images: Float[Tensor, "v h w 3"], kernel: int = 41, sigma: float = 5.0) -> Float[Tensor, "v h w 3"]:
    """Separable Gaussian blur of channels-last images, reflect-101 border (OpenCV's default; replicate when
    the image is not larger than half the kernel)."""
    assert images.ndim == 4 and images.shape[-1] == 3 and images.dtype.is_floating_point, (
        tuple(images.shape),
        images.dtype,
    )
    V, H, W, _ = images.shape
    r = kernel // 2
    if r == 0 or V == 0:
        return images.clone()
    g = gaussian_kernel1d(kernel, sigma, images.dtype, images.device)
    x = images.permute(0, 3, 1, 2)
    x = F.pad(x, (r, r, r, r), mode="reflect" if (r < H and r < W) else "replicate")
    x = F.conv2d(x, g.view(1, 1, 1, kernel).expand(3, 1, 1, kernel), groups=3)
    x = F.conv2d(x, g.view(1, 1, kernel, 1).expand(3, 1, kernel, 1), groups=3)
    return x.permute(0, 2, 3, 1)


def blur_reverse_mask(
    images: Float[Tensor, "v h w 3"],
    masks: Bool[Tensor, "v h w"],
    kernel: int = 41,
    sigma: float = 5.0,
) -> Float[Tensor, "v h w 3"]:
    """Blur everything outside the mask: the whole image Gaussian-blurred, the masked pixels left bit-identical.

    ``masks`` is used as given: close it first (:func:`close_mask`) as the paper's blur prompt does
    (:func:`build_prompts` does).
    """
    assert masks.shape == images.shape[:3] and masks.dtype == torch.bool, (tuple(masks.shape), tuple(images.shape))
    blurred = gaussian_blur(images, kernel, sigma)
    return torch.where(masks[..., None], images, blurred)


def blur_prompts(
    images: Float[Tensor, "v h w 3"],
    masks: Bool[Tensor, "v h w"],
    idx: Int[Tensor, " n"],
    boxes: Int[Tensor, "n 4"],
    config: BlurSettings,
    image_index: Optional[Int[Tensor, " n"]] = None,
) -> Float[Tensor, "n 3 s s"]:
    """Blur-reverse-mask prompts of views ``idx`` (their tight mask boxes ``boxes``), S = config.clip_size.
    ``images`` float 0..1, or uint8 (each patch converted as ``image.float() / 255`` would convert it);
    ``image_index`` [n]: the image of each view (``images[image_index[k]]`` with mask ``masks[idx[k]]``), None:
    ``images[idx[k]]``.

    Equal to ``crop_and_resize(blur_reverse_mask(images, close_mask(masks)), blur_crop_boxes(boxes))`` on the full
    images, but only the square plus a margin (the blur radius, and the closing's reach) is closed and blurred: a
    pixel of the square depends on image pixels within the blur radius and mask pixels within 2·(closing // 2),
    and where the margin is cut by the image border the patch edge is that image edge, so the border rules
    (reflect-101 for the blur, no erosion from outside for the closing) are the full image's.
    """
    _, H, W, _ = images.shape
    S = config.clip_size
    img_of = idx if image_index is None else image_index.to(device=idx.device, dtype=torch.long)
    sq = blur_crop_boxes(boxes, W, H, config.blur_square_scale)  # [n, 4]
    margin = max(config.blur_kernel // 2, 2 * (config.closing_kernel // 2))
    lim = torch.tensor([W, H, W, H], device=sq.device)
    region = torch.minimum((sq + torch.tensor([-margin, -margin, margin, margin], device=sq.device)).clamp(min=0), lim)
    rw, rh = box_wh(region)
    side = torch.maximum(rw, rh)
    order = torch.argsort(side, descending=True, stable=True)  # similar sizes share a chunk
    sides = side[order].tolist()
    out_dtype = images.dtype if images.dtype.is_floating_point else torch.float32  # uint8 images: 0..255
    elem = torch.finfo(out_dtype).bits // 8
    pad = config.blur_kernel // 2
    flat_img = images.reshape(-1, 3)
    flat_mask = masks.reshape(-1, 1)
    out = torch.empty((idx.numel(), 3, S, S), dtype=out_dtype, device=images.device)
    c0 = 0
    while c0 < len(order):
        per_view = (12 * elem + 16) * (sides[c0] + 2 * pad) ** 2  # the chunk's largest patch, padded
        step = views_per_chunk(per_view, config.max_chunk_bytes)
        sel = order[c0 : c0 + step]
        img_patch, ox, oy = gather_patches(flat_img, img_of[sel], region[sel], H, W)
        if not images.dtype.is_floating_point:  # only the patch is converted, as the whole image would be
            img_patch = unit_float(img_patch, out_dtype)
        mask_patch, _, _ = gather_patches(flat_mask, idx[sel], region[sel], H, W)
        closed = close_mask(mask_patch[..., 0], config.closing_kernel, max_chunk_bytes=config.max_chunk_bytes)
        blurred = blur_reverse_mask(img_patch, closed, config.blur_kernel, config.blur_sigma)
        local = sq[sel] - torch.stack([ox, oy, ox, oy], dim=1)
        out[sel] = crop_and_resize(blurred, local, S, max_chunk_bytes=config.max_chunk_bytes,
                                   clip_input=config.clip_input)
        c0 += step
    return out
