"""Pixel masks of an object in a view: projected points scattered to pixels, morphological closing, tight boxes.

Pixels follow docs/method.md#conventions: pixel (i, j) covers [j, j + 1) × [i, i + 1), so a projected point
(u, v) lands in pixel (floor(v), floor(u)). Boxes are integer pixel boxes ``(x0, y0, x1, y1)`` with exclusive
x1, y1 (width x1 − x0).
"""

from __future__ import annotations

from typing import Optional, Tuple

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.nvs.prompts.batch import DEFAULT_MAX_CHUNK_BYTES, views_per_chunk


def view_maps(t: Tensor, name: str) -> Tensor:
    """A per-view map [V, H, W] from [V, H, W] or a render's [V, H, W, 1] layout."""
    if t.ndim == 4 and t.shape[-1] == 1:
        t = t[..., 0]
    assert t.ndim == 3, f"{name} must be [V, H, W] or [V, H, W, 1], got {tuple(t.shape)}"
    return t


def pixel_index(uv: Tensor, H: int, W: int, extra: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """Pixels of projected points [V, n, 2]: (inside [V, n] bool, flat index [V, n] long into a [V, H, W] grid,
    0 where not inside). A point is inside iff 0 <= u < W and 0 <= v < H (and ``extra``, when given)."""
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)  # NaN compares False
    if extra is not None:
        inside = inside & extra
    zero = torch.zeros((), dtype=uv.dtype, device=uv.device)
    ui = torch.where(inside, u, zero).floor().to(torch.long).clamp_(0, W - 1)
    vi = torch.where(inside, v, zero).floor().to(torch.long).clamp_(0, H - 1)
    views = torch.arange(uv.shape[0], device=uv.device)[:, None]
    flat = (views * H + vi) * W + ui
    return inside, flat


def object_pixel_masks(
    uv: Float[Tensor, "v n 2"], valid: Bool[Tensor, "v n"], H: int, W: int
) -> Bool[Tensor, "v h w"]:
    """Scatter the visible projected object points of V views into pixel masks.

    Point (u, v) marks pixel (floor(v), floor(u)) when ``valid`` and inside the image (0 <= u < W, 0 <= v < H).

    Args:
        uv: [V, n] projected points (e.g. :func:`~nvsmask3d.nvs.cameras.project_points` of the object's points).
        valid: [V, n] bool, the points that count (visible / depth-validated / unoccluded).
        H, W: image size.

    Returns:
        [V, H, W] bool on uv's device.
    """
    assert uv.ndim == 3 and uv.shape[-1] == 2, tuple(uv.shape)
    V, n = uv.shape[:2]
    assert valid.shape == (V, n) and valid.dtype == torch.bool, (tuple(valid.shape), valid.dtype)
    H, W = int(H), int(W)
    if not uv.dtype.is_floating_point:
        uv = uv.to(torch.float32)
    inside, flat = pixel_index(uv, H, W, valid.to(uv.device))
    out = torch.zeros(V * H * W + 1, dtype=torch.bool, device=uv.device)
    dump = V * H * W  # points that are not inside all write into this extra slot
    out[torch.where(inside, flat, dump).reshape(-1)] = True
    return out[:-1].view(V, H, W)



def close_mask(
    mask: Bool[Tensor, "v h w"], kernel: int = 5, *, max_chunk_bytes: Optional[int] = DEFAULT_MAX_CHUNK_BYTES
) -> Bool[Tensor, "v h w"]:
    """Morphological closing by max-pooling: dilate (max-pool), then erode (−max-pool(−x)), square kernel.

    Outside the image is background for the dilation and foreground for the erosion (max-pool padding), so the
    result always contains the input.

    Args:
        mask: [V, H, W] bool.
        kernel: odd kernel side (5 in the paper's blur prompt); 1 returns a copy.
        max_chunk_bytes: working-memory budget (views are processed in chunks).

    Returns:
        [V, H, W] bool.
    """
    assert mask.ndim == 3 and mask.dtype == torch.bool, (tuple(mask.shape), mask.dtype)
    assert kernel >= 1 and kernel % 2 == 1, kernel
    if kernel == 1 or mask.numel() == 0:
        return mask.clone()
    V, H, W = mask.shape
    pad = kernel // 2
    out = torch.empty_like(mask)
    step = views_per_chunk(3 * 4 * (H + 2 * pad) * (W + 2 * pad), max_chunk_bytes)
    for v0 in range(0, V, step):
        x = mask[v0 : v0 + step, None].to(torch.float32)
        x = F.max_pool2d(x, kernel, stride=1, padding=pad)
        x = -F.max_pool2d(-x, kernel, stride=1, padding=pad)
        out[v0 : v0 + step] = x[:, 0] > 0.5
    return out


def mask_boxes(mask: Bool[Tensor, "v h w"]) -> Tuple[Int[Tensor, "v 4"], Bool[Tensor, " v"]]:
    """Tight bounding boxes of pixel masks.

    Returns:
        boxes [V, 4] long (x0, y0, x1, y1), x1/y1 exclusive (all zeros for an empty mask), and empty [V] bool.
    """
    assert mask.ndim == 3 and mask.dtype == torch.bool, (tuple(mask.shape), mask.dtype)
    V, H, W = mask.shape
    cols = mask.any(dim=1)  # [V, W]
    rows = mask.any(dim=2)  # [V, H]
    empty = ~cols.any(dim=1)
    if V == 0 or H == 0 or W == 0:
        zeros = torch.zeros((V, 4), dtype=torch.long, device=mask.device)
        return zeros, torch.ones(V, dtype=torch.bool, device=mask.device)
    c8, r8 = cols.to(torch.uint8), rows.to(torch.uint8)
    x0 = c8.argmax(dim=1)  # first maximum
    y0 = r8.argmax(dim=1)
    x1 = W - c8.flip(1).argmax(dim=1)
    y1 = H - r8.flip(1).argmax(dim=1)
    boxes = torch.stack([x0, y0, x1, y1], dim=1).to(torch.long)
    boxes = torch.where(empty[:, None], torch.zeros_like(boxes), boxes)
    return boxes, empty


def box_wh(boxes: Int[Tensor, "... 4"]) -> Tuple[Int[Tensor, "..."], Int[Tensor, "..."]]:
    """Width x1 − x0 and height y1 − y0 of exclusive boxes."""
    return boxes[..., 2] - boxes[..., 0], boxes[..., 3] - boxes[..., 1]


def unit_float(image: Tensor, dtype: torch.dtype = torch.float32) -> Tensor:
    """uint8 pixels as ``dtype`` in 0..1, divided by 255 as an IEEE division on every device. (CUDA divides by a
    Python number as a product with its reciprocal, one rounding off the CPU's division: the same pixels would
    differ in their last bit between a crop converted on the GPU and an image converted on the host.)"""
    return image.to(dtype) / torch.full((), 255.0, dtype=dtype, device=image.device)
