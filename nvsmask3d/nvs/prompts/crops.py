"""Crops: boxes cut out of images and resized to the square CLIP input, batched; OpenMask3D's multi-level boxes.

Decisions (docs/method.md#prompts):
    * Crop aspect: by default (``clip_input`` 'stretch') a crop is resized to the S × S CLIP input directly
      (stretched): CLIP's own resize-shorter-side + centre-crop would cut an elongated object (a sofa, a shelf) in
      half, while a stretch keeps all of it; the box is tight around the object so the distortion is the object's
      own aspect. 'center-crop' is CLIP's preprocess as OpenMask3D runs it: the box's centred square of side
      min(w, h) (offset (w − side) // 2, (h − side) // 2, :func:`center_square_boxes`), resized to S × S, which is
      resizing the shorter side to S and cutting the centre S × S out of it (up to the half-pixel rounding of the
      cut).
      Resizing is bilinear from the box's own pixels only (no bleeding of neighbours) and anti-aliased like
      roi_align: each output pixel averages ``ss × ss`` bilinear samples, ss = ceil(box side / S) ≤ 8,
      computed as two batched matrix products per chunk of crops.
    * Multi-level crops (OpenMask3D): level l grows the tight box by int(0.1·w)·l and int(0.1·h)·l on each side,
      w = x1 − x0 and h = y1 − y0 of the exclusive box, clamped to the image. OpenMask3D measures w as
      (right − left) of its inclusive box, one pixel less; we use the box's width. Applied to the "crop" prompts
      only: blur prompts have their own square context and a segmented-Gaussian crop has only the uniform
      background around the object, so extra levels would add nothing but copies.

Images are channels-last ``[V, H, W, 3]`` floats in 0..1 (or uint8); crops come out channels-first
``[P, 3, S, S]`` floats in 0..1, not CLIP-normalised (the encoder does that). Pixels and boxes as in
:mod:`nvsmask3d.nvs.prompts.masks` (docs/method.md#conventions).
"""

from __future__ import annotations

from typing import Literal, Optional, Tuple, Union

import numpy as np
import torch
from jaxtyping import Float, Int
from torch import Tensor

from nvsmask3d.nvs.prompts.batch import DEFAULT_MAX_CHUNK_BYTES
from nvsmask3d.nvs.prompts.masks import box_wh, unit_float

_MAX_SUPERSAMPLE = 8


def multi_level_boxes(
    boxes: Int[Tensor, "v 4"], W: int, H: int, levels: int = 3, expansion: float = 0.1
) -> Int[Tensor, "v l 4"]:
    """OpenMask3D's multi-level crop boxes.

    Level l grows the box by dx = int(expansion·w)·l left and right and dy = int(expansion·h)·l up and down
    (w, h of the exclusive box, int() truncation exactly as Python's on the float64 product), clamped to the
    image [0, W] × [0, H]. Level 0 is the box itself (clamped).

    Returns:
        [V, levels, 4] long.
    """
    assert boxes.ndim == 2 and boxes.shape[1] == 4, tuple(boxes.shape)
    assert levels >= 1, levels
    b = boxes.to(torch.long)
    w, h = box_wh(b)
    dx = torch.floor(w.to(torch.float64) * float(expansion)).to(torch.long)  # == int(expansion * w), w >= 0
    dy = torch.floor(h.to(torch.float64) * float(expansion)).to(torch.long)
    lv = torch.arange(levels, device=b.device, dtype=torch.long)
    gx, gy = dx[:, None] * lv, dy[:, None] * lv  # [V, L]
    x0 = (b[:, 0:1] - gx).clamp(0, int(W))
    y0 = (b[:, 1:2] - gy).clamp(0, int(H))
    x1 = (b[:, 2:3] + gx).clamp(0, int(W))
    y1 = (b[:, 3:4] + gy).clamp(0, int(H))
    return torch.stack([x0, y0, x1, y1], dim=-1)


ClipInput = Literal["stretch", "center-crop"]
"""How a crop becomes the square CLIP input: stretched whole, or its centred square (CLIP's preprocess)."""


def center_square_boxes(boxes: Int[Tensor, "p 4"]) -> Int[Tensor, "p 4"]:
    """The centred square of every box: side s = min(w, h), (x0 + (w − s) // 2, y0 + (h − s) // 2, ... + s).

    Returns:
        [P, 4] long, inside the boxes.
    """
    b = boxes.to(torch.long)
    w, h = box_wh(b)
    side = torch.minimum(w, h)
    x0 = b[:, 0] + torch.div(w - side, 2, rounding_mode="floor")
    y0 = b[:, 1] + torch.div(h - side, 2, rounding_mode="floor")
    return torch.stack([x0, y0, x0 + side, y0 + side], dim=1)


def crop_and_resize(
    images: Union[Float[Tensor, "v h w 3"], Int[Tensor, "v h w 3"]],
    boxes: Union[Int[Tensor, "v 4"], Int[Tensor, "v l 4"], Int[Tensor, "p 4"]],
    size: int,
    *,
    image_index: Optional[Int[Tensor, " p"]] = None,
    antialias: bool = True,
    max_chunk_bytes: Optional[int] = DEFAULT_MAX_CHUNK_BYTES,
    clip_input: ClipInput = "stretch",
) -> Float[Tensor, "p 3 size size"]:
    """Crop boxes out of images and resize every crop to ``size × size`` (the CLIP input), batched.

    Aspect: the crop is stretched to the square (not centre-cropped, which would cut elongated objects; not
    padded). Bilinear, reading only the box's own pixels: output sample j of n along x sits at
    x = x0 + (j + 0.5)·w / n (continuous coordinates), interpolated between the pixels around x − 0.5 with the
    indices clamped to [x0, x1 − 1] (exactly ``F.interpolate(crop, mode="bilinear", align_corners=False)`` of the
    cropped region), so a constant-colour box gives that colour and nothing bleeds in from outside. With
    ``antialias``, every output pixel averages ss × ss such samples (roi_align-like),
    ss = min(8, ceil(max(w, h) / size)), so strong downscaling does not alias.

    Args:
        images: [V, H, W, 3] float (0..1) or uint8 (divided by 255).
        boxes: [V, 4] or [V, L, 4] boxes per image (output order: image-major, then level), or [P, 4] with
            ``image_index``. Integer (x0, y0, x1, y1), exclusive, non-empty, inside the image.
        size: output side S.
        image_index: [P] long, the image of every box (then boxes is [P, 4]).
        antialias: supersample when a box is larger than the output.
        max_chunk_bytes: working-memory budget (crops are processed in chunks).
        clip_input: 'stretch' the box to the square, or 'center-crop' its centred square
            (:func:`center_square_boxes`, CLIP's preprocess).

    Returns:
        [P, 3, S, S] float (float32 for uint8 images, else the images' dtype) on the images' device.

    Raises:
        ValueError: an empty box or one outside the image.
    """
    assert images.ndim == 4 and images.shape[-1] == 3, tuple(images.shape)
    V, H, W, _ = images.shape
    dev = images.device
    if image_index is None:
        if boxes.ndim == 2:
            boxes = boxes[:, None]
        assert boxes.ndim == 3 and boxes.shape[0] == V and boxes.shape[2] == 4, (tuple(boxes.shape), V)
        L = boxes.shape[1]
        image_index = torch.arange(V, device=dev).repeat_interleave(L)
        boxes = boxes.reshape(-1, 4)
    else:
        assert boxes.ndim == 2 and boxes.shape[1] == 4, tuple(boxes.shape)
        image_index = image_index.to(device=dev, dtype=torch.long)
        assert image_index.shape == (boxes.shape[0],), (tuple(image_index.shape), tuple(boxes.shape))
    boxes = boxes.to(device=dev, dtype=torch.long)
    if clip_input not in ("stretch", "center-crop"):
        raise ValueError(f"clip_input must be 'stretch' or 'center-crop', got {clip_input!r}")
    if clip_input == "center-crop":
        boxes = center_square_boxes(boxes)
    out_dtype = images.dtype if images.dtype.is_floating_point else torch.float32
    P = boxes.shape[0]
    out = torch.empty((P, 3, size, size), dtype=out_dtype, device=dev)
    if P == 0:
        return out
    # The boxes are read to the host once: the checks, the supersampling factors and the chunks are host
    # arithmetic, so the crops cost no further host sync.
    hb = boxes.cpu().numpy()
    w, h = hb[:, 2] - hb[:, 0], hb[:, 3] - hb[:, 1]
    bad = (w <= 0) | (h <= 0) | (hb[:, 0] < 0) | (hb[:, 1] < 0) | (hb[:, 2] > W) | (hb[:, 3] > H)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"crop_and_resize: box {i} {hb[i].tolist()} is empty or outside the {W}x{H} image")
    side = np.maximum(w, h)
    if antialias:
        ss = np.clip((side + size - 1) // size, 1, _MAX_SUPERSAMPLE)
    else:
        ss = np.ones_like(w)
    flat = images.reshape(-1, 3)
    elem = torch.finfo(out_dtype).bits // 8
    budget = (1 << 62) if max_chunk_bytes is None else int(max_chunk_bytes)
    for s in np.unique(ss).tolist():
        sel = np.flatnonzero(ss == s)
        sel = sel[np.argsort(-side[sel], kind="stable")]  # similar sizes share a chunk
        sides = side[sel]
        c0 = 0
        while c0 < len(sel):
            m = int(sides[c0])  # the largest box of the chunk bounds every crop's working memory
            per_crop = m * m * 3 * elem + 2 * size * s * m * 8 + 2 * size * m * 3 * elem + size * size * 3 * elem
            step = max(1, budget // per_crop)
            host_idx = sel[c0 : c0 + step]
            idx = torch.from_numpy(host_idx).to(dev)
            patch_hw = (min(H, int(h[host_idx].max())), min(W, int(w[host_idx].max())))
            out[idx] = _crop_chunk(flat, image_index[idx], boxes[idx], H, W, size, s, out_dtype, patch_hw)
            c0 += step
    return out


def _resample_matrix(lo: Tensor, hi: Tensor, length: int, size: int, ss: int, dtype: torch.dtype) -> Tensor:
    """[c, size, length] weights resampling [lo, hi) (each [c] long, patch coordinates) to ``size`` samples.

    Row j averages the bilinear weights of the ss samples x = lo + (j·ss + k + 0.5)·(hi − lo)/(size·ss),
    k < ss, each interpolating between the pixels around x − 0.5 with indices clamped to [lo, hi − 1]
    (``F.interpolate(..., align_corners=False)``'s rule). Weights outside the box are exactly zero.
    """
    c = lo.shape[0]
    n = size * ss
    t = (torch.arange(n, device=lo.device, dtype=torch.float64) + 0.5) / n
    lo_, hi_ = lo[:, None].to(torch.float64), hi[:, None].to(torch.float64)
    src = torch.minimum(torch.maximum(lo_ + t * (hi_ - lo_) - 0.5, lo_), hi_ - 1)  # [c, n]
    i0 = src.floor().to(torch.long)
    i1 = torch.minimum(i0 + 1, hi[:, None] - 1)
    f = src - i0
    M = torch.zeros((c, n, length), dtype=torch.float64, device=lo.device)
    M.scatter_add_(2, i0[..., None], (1 - f)[..., None])
    M.scatter_add_(2, i1[..., None], f[..., None])
    return M.view(c, size, ss, length).mean(dim=2).to(dtype)


def gather_patches(flat: Tensor, img: Tensor, boxes: Tensor, H: int, W: int,
                   patch_hw: Optional[Tuple[int, int]] = None) -> Tuple[Tensor, Tensor, Tensor]:
    """Gather one patch per box, all of the largest box's size, each shifted to stay inside its image.

    Args:
        flat: [V·H·W, ...] pixels of V images; img: [c] image indices; boxes: [c, 4] long inside the images.
        patch_hw: the patch size (min(H, largest box height), min(W, largest box width)) when the caller knows it
            (no read of the boxes from the device); None: computed here.

    Returns:
        (patches [c, hm, wm, ...], ox [c], oy [c]) with patch pixel (i, j) = image pixel (oy + i, ox + j); every
        box lies inside its patch, and a patch edge is an image edge wherever its box reaches that image edge.
    """
    x0, y0, x1, y1 = boxes.unbind(1)
    if patch_hw is None:
        hm, wm = min(H, int((y1 - y0).max())), min(W, int((x1 - x0).max()))
    else:
        hm, wm = patch_hw
    oy = torch.minimum(y0, torch.full_like(y0, H - hm)).clamp_(min=0)
    ox = torch.minimum(x0, torch.full_like(x0, W - wm)).clamp_(min=0)
    rows = oy[:, None] + torch.arange(hm, device=boxes.device)  # [c, hm]
    cols = ox[:, None] + torch.arange(wm, device=boxes.device)  # [c, wm]
    index = (img * (H * W))[:, None, None] + rows[:, :, None] * W + cols[:, None, :]
    return flat[index], ox, oy


def _crop_chunk(
    flat: Tensor, img: Tensor, boxes: Tensor, H: int, W: int, size: int, ss: int, dtype: torch.dtype,
    patch_hw: Optional[Tuple[int, int]] = None,
) -> Tensor:
    """flat [V·H·W, 3] pixels, img [c] image indices, boxes [c, 4] -> [c, 3, size, size].

    Every box is gathered into a patch of the chunk's largest box size (shifted to stay inside the image), then
    resampled separably with two batched matrix products (fast on CPU and GPU alike).
    """
    c = boxes.shape[0]
    patch, ox, oy = gather_patches(flat, img, boxes, H, W, patch_hw)
    hm, wm = patch.shape[1], patch.shape[2]
    # only the crop's pixels are converted (uint8 images stay uint8)
    patch = patch.to(dtype) if flat.dtype.is_floating_point else unit_float(patch, dtype)
    x0, y0, x1, y1 = boxes.unbind(1)
    Ry = _resample_matrix(y0 - oy, y1 - oy, hm, size, ss, dtype)  # [c, S, hm]
    Rx = _resample_matrix(x0 - ox, x1 - ox, wm, size, ss, dtype)  # [c, S, wm]
    tmp = torch.bmm(Ry, patch.reshape(c, hm, wm * 3)).view(c, size, wm, 3)  # rows resampled
    tmp = tmp.permute(0, 2, 1, 3).reshape(c, wm, size * 3)
    res = torch.bmm(Rx, tmp).view(c, size, size, 3)  # [c, x, y, 3]
    return res.permute(0, 3, 2, 1)

