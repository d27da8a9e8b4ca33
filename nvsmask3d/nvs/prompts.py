"""Hard visual prompts (paper, "Hard visual prompts"; REFERENCE.md, "Prompts"): crops, blur reverse mask and
segmented-Gaussian crops, for reference (dataset) views and interpolated (rendered) views.

Plain tensor functions: no nerfstudio import, no model; the device follows the inputs (CPU and GPU alike). The
orchestration renders (full scene and object-only, with :meth:`NVSMask3DModel.render_subset`) and passes the
renders here as tensors.

Conventions:
    * Images are channels-last ``[V, H, W, 3]`` floats in 0..1 (``crop_and_resize`` also takes uint8); prompts
      come out channels-first ``[P, 3, S, S]`` floats in 0..1, *not* CLIP-normalised (the encoder does that).
    * Pixels follow the continuous convention of :mod:`nvsmask3d.nvs.cameras`: pixel (i, j) covers
      [j, j + 1) × [i, i + 1), so a projected point (u, v) lands in pixel (floor(v), floor(u)).
    * Boxes are integer pixel boxes ``(x0, y0, x1, y1)`` with exclusive x1, y1 (width x1 − x0).

Decisions (documented here once; the functions repeat the part that concerns them):
    * Crop aspect: a crop is resized to the S × S CLIP input directly (stretched), never centre-cropped: CLIP's
      own resize-shorter-side + centre-crop would cut an elongated object (a sofa, a shelf) in half, while a
      stretch keeps all of it; the box is tight around the object so the distortion is the object's own aspect.
      Resizing is bilinear from the box's own pixels only (no bleeding of neighbours) and anti-aliased like
      roi_align: each output pixel averages ``ss × ss`` bilinear samples, ss = ceil(box side / S) ≤ 8,
      computed as two batched matrix products per chunk of crops.
    * Multi-level crops (OpenMask3D): level l grows the tight box by int(0.1·w)·l and int(0.1·h)·l on each side,
      w = x1 − x0 and h = y1 − y0 of the exclusive box, clamped to the image. OpenMask3D measures w as
      (right − left) of its inclusive box, one pixel less; the brief asks for the box's width. Applied to the
      "crop" prompts only: blur prompts have their own square context and a segmented-Gaussian crop has only
      the uniform background around the object, so extra levels would add nothing but copies.
    * Blur reverse mask: the pixel mask is closed (5×5 max-pool dilation, then erosion as −maxpool(−x); outside
      the image counts as background for the dilation and as foreground for the erosion, so the closing never
      shrinks the mask); the whole image is Gaussian-blurred (41×41, σ = 5, reflect-101 border like OpenCV's
      default) and kept sharp (bit-identical) inside the closed mask; the prompt is the square of side
      int(max(w, h) / 0.7) centred on the tight box (top-left = floor((x0 + x1 − side) / 2)), clamped to the
      image (a square clipped by the border becomes a rectangle and is then stretched like a crop).
      :func:`build_prompts` closes and blurs only the square plus a margin, with the full image's result.
    * Occlusion in interpolated views. Two rules, chosen by ``PromptConfig.occlusion``:
        - "object-render" (default): pixel p is the object's iff object_alpha(p) > 0.5 and
          object_depth(p) ≤ scene_depth(p) + tol(scene_depth(p)), from an object-only render and a full-scene
          render at the same pose. Chosen as default because it is the more robust: the mask is dense and
          exactly the silhouette the render shows (no holes from sparse points, no dependence on point
          density or distance, so ``min_mask_pixels`` means the same thing near and far), and it compares like
          with like (expected depths of the same Gaussians), so a surface is never "occluded by itself" by the
          spread of its own Gaussians. Its cost is one object-only render per view, which the
          segmented-Gaussian prompt needs anyway.
        - "points": project the object's points; a point is visible iff inside the image, z > 0,
          scene_alpha(floor(u), floor(v)) > 0.5 and z ≤ scene_depth + tol(scene_depth). No extra render, but
          the mask is as sparse as the points (then closed only for blur prompts).
      The tolerance is tol(d) = max(abs_tol, rel_tol·d) with abs_tol = 5 cm and rel_tol = 5 %: absolute near
      the camera (Gaussians have a few-cm extent whatever the distance), relative far away (rendered depth
      errors grow with distance).
    * Minimum mask: a view (reference or interpolated) whose pixel mask has fewer than ``min_mask_pixels``
      (default 10; never fewer than 1) pixels is dropped, and recorded in the batch (instance, camera, flag).
      The same rule for reference views: a 3-pixel crop of a top-k view gives CLIP nothing to recognise.
    * Segmented Gaussians on reference views: not defined by the paper for dataset images (the paper uses the
      dataset image, never a re-render, for reference views, and calls blur / crop / segmented Gaussian applied
      on interpolated views "secondary visual prompts" that enhance "the original top-k cropped images").
      So ``PromptConfig.kind`` is the prompt of the interpolated views and reference views use
      ``PromptConfig.reference_kind`` ("crop" by default, or "blur"), always on the dataset image.
    * Segmented-Gaussian prompt: the object-only render (background :data:`SEGMENTED_BACKGROUND`, splatfacto's
      eval background) cropped on the tight box of the object's own silhouette in that render (``object_masks``,
      i.e. object_alpha > 0.5) united with the visible mask: the object-only render shows the occluded parts
      too, and cutting them off at the occluder's edge would only remove object pixels. The drop decision still
      uses the occlusion-aware mask, so every prompt kind sees the same views.

Typical use (per camera-size group; the lead's orchestration)::

    cfg = PromptConfig(kind="segmented-gaussian")
    ref_masks = object_pixel_masks(uv_ref, visible_ref, H, W)                 # depth-validated points
    int_masks = interpolated_view_masks(cfg, scene_depth=d, scene_alpha=a, object_alpha=oa, object_depth=od)
    batch = build_prompts(images, masks, is_interp, instance, camera, cfg,
                          object_images=object_rgb, object_masks=oa[..., 0] > cfg.alpha_threshold)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Literal, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor

PromptKind = Literal["crop", "blur", "segmented-gaussian"]
OcclusionRule = Literal["object-render", "points"]

#: Prompt kinds, in the order of the integer codes stored in :attr:`PromptBatch.kind`.
PROMPT_KINDS: Tuple[str, ...] = ("crop", "blur", "segmented-gaussian")
KIND_CROP, KIND_BLUR, KIND_SEGMENTED = 0, 1, 2

#: splatfacto's eval background (``nvsmask3d.model.EVAL_BACKGROUND``; repeated here because the core does not import
#: nerfstudio). The colour behind the object in segmented-Gaussian renders.
SEGMENTED_BACKGROUND: Tuple[float, float, float] = (0.1490, 0.1647, 0.2157)

DEFAULT_MAX_CHUNK_BYTES = 1 << 29  # working memory of one chunk of views / crops (about 0.5 GB)
_MAX_SUPERSAMPLE = 8


# ----------------------------------------------------------------------------------------------------------
# Configuration and result
# ----------------------------------------------------------------------------------------------------------


@dataclass
class PromptConfig:
    """How every view of a proposal is turned into the image(s) CLIP is shown."""

    kind: PromptKind = "crop"
    """Prompt of the interpolated (rendered) views: 'crop' (tight box of the visible object, optionally
    multi-level), 'blur' (blur reverse mask + square crop) or 'segmented-gaussian' (object-only render, cropped;
    the paper's best)."""
    reference_kind: Literal["crop", "blur"] = "crop"
    """Prompt of the reference (dataset) views, always on the dataset image. Segmented Gaussians are not defined
    for dataset images (the paper's reference views are the original top-k crops)."""
    multi_level: bool = False
    """OpenMask3D's multi-level crops for the 'crop' prompts (reference and interpolated)."""
    levels: int = 3
    """Number of crop levels when multi_level (level 0 = tight box)."""
    level_expansion: float = 0.1
    """Level l grows the box by int(level_expansion·w)·l and int(level_expansion·h)·l on each side."""
    min_mask_pixels: int = 10
    """Views whose object pixel mask has fewer pixels are dropped (and counted); at least 1 is always required."""
    clip_size: int = 336
    """Side of the square CLIP input (ViT-L-14-336: 336)."""
    blur_kernel: int = 41
    """Gaussian blur kernel size (odd) of the blur reverse mask."""
    blur_sigma: float = 5.0
    """Gaussian blur sigma (pixels)."""
    blur_square_scale: float = 0.7
    """The blur prompt is the square of side int(max(w, h) / blur_square_scale) centred on the box."""
    closing_kernel: int = 5
    """Max-pool kernel (odd) of the morphological closing of the blur mask."""
    occlusion: OcclusionRule = "object-render"
    """Occlusion rule of interpolated views: 'object-render' (object-only alpha/depth against the scene depth;
    default, dense and robust) or 'points' (projected points against the rendered scene depth and alpha)."""
    occlusion_rel_tol: float = 0.05
    """Relative depth tolerance: visible iff depth <= scene_depth + max(abs_tol, rel_tol·scene_depth)."""
    occlusion_abs_tol: float = 0.05
    """Absolute depth tolerance in metres (see occlusion_rel_tol)."""
    alpha_threshold: float = 0.5
    """Alpha above which a rendered pixel counts as covered (scene alpha for 'points', object alpha otherwise)."""
    background: Tuple[float, float, float] = SEGMENTED_BACKGROUND
    """Background colour the orchestration passes to the object-only render (splatfacto's eval background)."""
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES
    """Working-memory budget of one chunk of views or crops."""

    def __post_init__(self) -> None:
        if self.kind not in PROMPT_KINDS:
            raise ValueError(f"PromptConfig.kind must be one of {PROMPT_KINDS}, got {self.kind!r}")
        if self.reference_kind not in ("crop", "blur"):
            raise ValueError(f"PromptConfig.reference_kind must be 'crop' or 'blur', got {self.reference_kind!r}")
        if self.occlusion not in ("object-render", "points"):
            raise ValueError(f"PromptConfig.occlusion must be 'object-render' or 'points', got {self.occlusion!r}")
        if self.levels < 1:
            raise ValueError(f"PromptConfig.levels must be >= 1, got {self.levels}")
        if self.clip_size < 1:
            raise ValueError(f"PromptConfig.clip_size must be >= 1, got {self.clip_size}")
        for name in ("blur_kernel", "closing_kernel"):
            k = getattr(self, name)
            if k < 1 or k % 2 == 0:
                raise ValueError(f"PromptConfig.{name} must be an odd number >= 1, got {k}")
        if not (self.blur_sigma > 0 and self.blur_square_scale > 0 and self.level_expansion >= 0):
            raise ValueError("PromptConfig.blur_sigma and blur_square_scale must be > 0, level_expansion >= 0")
        if self.occlusion_rel_tol < 0 or self.occlusion_abs_tol < 0:
            raise ValueError("PromptConfig occlusion tolerances must be >= 0")

    @property
    def num_levels(self) -> int:
        """Crop levels actually produced for 'crop' prompts (1 unless multi_level)."""
        return self.levels if self.multi_level else 1


@dataclass
class PromptBatch:
    """The images to encode for a batch of views, each carrying its own membership.

    Reference vs interpolated is a flag stored with every image (``is_interpolated``), never inferred from its
    position. ``camera`` indexes the camera list of the call that built the batch (the caller's convention).
    Views dropped for a too small mask are listed in the ``dropped_*`` tensors (one entry per dropped view).
    """

    images: Float[Tensor, "p 3 s s"]
    """Prompt images, channels-first, 0..1, not CLIP-normalised."""
    is_interpolated: Bool[Tensor, " p"]
    """True for a rendered (interpolated) view, False for a dataset (reference) view."""
    instance: Int[Tensor, " p"]
    """Proposal id of every image."""
    camera: Int[Tensor, " p"]
    """Camera index (into the building call's camera list) of every image."""
    level: Int[Tensor, " p"]
    """Multi-level crop level (0 = tight box; always 0 for blur and segmented-Gaussian prompts)."""
    kind: Int[Tensor, " p"]
    """Prompt kind code, an index into :data:`PROMPT_KINDS`."""
    dropped_instance: Int[Tensor, " d"]
    """Proposal id of every dropped view."""
    dropped_camera: Int[Tensor, " d"]
    """Camera index of every dropped view."""
    dropped_is_interpolated: Bool[Tensor, " d"]
    """Whether every dropped view was interpolated."""

    def __post_init__(self) -> None:
        p = self.images.shape[0]
        assert self.images.ndim == 4 and self.images.shape[1] == 3, tuple(self.images.shape)
        assert self.images.shape[2] == self.images.shape[3], tuple(self.images.shape)
        assert self.is_interpolated.shape == (p,) and self.is_interpolated.dtype == torch.bool
        for name in ("instance", "camera", "level", "kind"):
            t = getattr(self, name)
            assert t.shape == (p,) and t.dtype == torch.long, (name, tuple(t.shape), t.dtype)
        d = self.dropped_instance.shape[0]
        assert self.dropped_instance.shape == (d,) and self.dropped_instance.dtype == torch.long
        assert self.dropped_camera.shape == (d,) and self.dropped_camera.dtype == torch.long
        assert self.dropped_is_interpolated.shape == (d,) and self.dropped_is_interpolated.dtype == torch.bool

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def size(self) -> int:
        """Side S of the square prompt images."""
        return int(self.images.shape[-1])

    @property
    def num_dropped(self) -> int:
        """Number of views dropped for a too small mask."""
        return int(self.dropped_instance.shape[0])

    @property
    def device(self) -> torch.device:
        return self.images.device

    @classmethod
    def empty(cls, size: int, device: Union[str, torch.device] = "cpu", dtype: torch.dtype = torch.float32):
        """A batch with no prompts and nothing dropped."""
        long0 = torch.zeros(0, dtype=torch.long, device=device)
        bool0 = torch.zeros(0, dtype=torch.bool, device=device)
        return cls(
            images=torch.zeros((0, 3, size, size), dtype=dtype, device=device),
            is_interpolated=bool0,
            instance=long0,
            camera=long0.clone(),
            level=long0.clone(),
            kind=long0.clone(),
            dropped_instance=long0.clone(),
            dropped_camera=long0.clone(),
            dropped_is_interpolated=bool0.clone(),
        )

    @classmethod
    def cat(cls, batches: Sequence["PromptBatch"]) -> "PromptBatch":
        """Concatenate batches (same image size and device) in order. Camera indices are kept as they are."""
        assert len(batches) > 0, "nothing to concatenate"
        sizes = {b.size for b in batches}
        assert len(sizes) == 1, f"prompt sizes differ: {sorted(sizes)}"
        names = [f for f in cls.__dataclass_fields__]
        return cls(**{n: torch.cat([getattr(b, n) for b in batches]) for n in names})

    def for_instance(self, instance: int) -> "PromptBatch":
        """The prompts and dropped views of one proposal."""
        keep = self.instance == int(instance)
        dkeep = self.dropped_instance == int(instance)
        return PromptBatch(
            images=self.images[keep],
            is_interpolated=self.is_interpolated[keep],
            instance=self.instance[keep],
            camera=self.camera[keep],
            level=self.level[keep],
            kind=self.kind[keep],
            dropped_instance=self.dropped_instance[dkeep],
            dropped_camera=self.dropped_camera[dkeep],
            dropped_is_interpolated=self.dropped_is_interpolated[dkeep],
        )

    def to(self, device: Union[str, torch.device]) -> "PromptBatch":
        names = [f for f in self.__dataclass_fields__]
        return PromptBatch(**{n: getattr(self, n).to(device) for n in names})


# ----------------------------------------------------------------------------------------------------------
# Pixel masks, closing, boxes
# ----------------------------------------------------------------------------------------------------------


def _pixel_index(uv: Tensor, H: int, W: int, extra: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """(inside [V, n] bool, flat index [V, n] long into a [V, H, W] grid; 0 where not inside)."""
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
    inside, flat = _pixel_index(uv, H, W, valid.to(uv.device))
    out = torch.zeros(V * H * W + 1, dtype=torch.bool, device=uv.device)
    dump = V * H * W  # points that are not inside all write into this extra slot
    out[torch.where(inside, flat, dump).reshape(-1)] = True
    return out[:-1].view(V, H, W)


def _views_per_chunk(bytes_per_view: int, max_chunk_bytes: Optional[int]) -> int:
    if max_chunk_bytes is None:
        return 1 << 62
    return max(1, int(max_chunk_bytes) // max(1, int(bytes_per_view)))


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
    step = _views_per_chunk(3 * 4 * (H + 2 * pad) * (W + 2 * pad), max_chunk_bytes)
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


def _box_wh(boxes: Tensor) -> Tuple[Tensor, Tensor]:
    return boxes[..., 2] - boxes[..., 0], boxes[..., 3] - boxes[..., 1]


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
    w, h = _box_wh(b)
    dx = torch.floor(w.to(torch.float64) * float(expansion)).to(torch.long)  # == int(expansion * w), w >= 0
    dy = torch.floor(h.to(torch.float64) * float(expansion)).to(torch.long)
    lv = torch.arange(levels, device=b.device, dtype=torch.long)
    gx, gy = dx[:, None] * lv, dy[:, None] * lv  # [V, L]
    x0 = (b[:, 0:1] - gx).clamp(0, int(W))
    y0 = (b[:, 1:2] - gy).clamp(0, int(H))
    x1 = (b[:, 2:3] + gx).clamp(0, int(W))
    y1 = (b[:, 3:4] + gy).clamp(0, int(H))
    return torch.stack([x0, y0, x1, y1], dim=-1)


def blur_crop_boxes(boxes: Int[Tensor, "v 4"], W: int, H: int, scale: float = 0.7) -> Int[Tensor, "v 4"]:
    """The blur prompt's square: side int(max(w, h) / scale), centred on the box, clamped to the image.

    The square's top-left corner is floor((x0 + x1 − side) / 2), floor((y0 + y1 − side) / 2) (the box centre minus
    half the side, rounded down); the corners are then clamped to [0, W] × [0, H].

    Returns:
        [V, 4] long (x0, y0, x1, y1), exclusive.
    """
    assert boxes.ndim == 2 and boxes.shape[1] == 4, tuple(boxes.shape)
    b = boxes.to(torch.long)
    w, h = _box_wh(b)
    side = torch.floor(torch.maximum(w, h).to(torch.float64) / float(scale)).to(torch.long)  # == int(m / scale)
    x0 = torch.div(b[:, 0] + b[:, 2] - side, 2, rounding_mode="floor")
    y0 = torch.div(b[:, 1] + b[:, 3] - side, 2, rounding_mode="floor")
    out = torch.stack([x0, y0, x0 + side, y0 + side], dim=1)
    lim = torch.tensor([int(W), int(H), int(W), int(H)], device=b.device)
    return torch.minimum(out.clamp(min=0), lim)


# ----------------------------------------------------------------------------------------------------------
# Crops
# ----------------------------------------------------------------------------------------------------------


def crop_and_resize(
    images: Union[Float[Tensor, "v h w 3"], Int[Tensor, "v h w 3"]],
    boxes: Union[Int[Tensor, "v 4"], Int[Tensor, "v l 4"], Int[Tensor, "p 4"]],
    size: int,
    *,
    image_index: Optional[Int[Tensor, " p"]] = None,
    antialias: bool = True,
    max_chunk_bytes: Optional[int] = DEFAULT_MAX_CHUNK_BYTES,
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
    out_dtype = images.dtype if images.dtype.is_floating_point else torch.float32
    P = boxes.shape[0]
    out = torch.empty((P, 3, size, size), dtype=out_dtype, device=dev)
    if P == 0:
        return out
    w, h = _box_wh(boxes)
    bad = (w <= 0) | (h <= 0) | (boxes[:, 0] < 0) | (boxes[:, 1] < 0) | (boxes[:, 2] > W) | (boxes[:, 3] > H)
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0])
        raise ValueError(f"crop_and_resize: box {i} {boxes[i].tolist()} is empty or outside the {W}x{H} image")
    side = torch.maximum(w, h)
    if antialias:
        ss = torch.div(side + size - 1, size, rounding_mode="floor").clamp_(1, _MAX_SUPERSAMPLE)
    else:
        ss = torch.ones_like(w)
    flat = images.reshape(-1, 3)
    elem = torch.finfo(out_dtype).bits // 8
    budget = (1 << 62) if max_chunk_bytes is None else int(max_chunk_bytes)
    for s in torch.unique(ss).tolist():
        sel = torch.nonzero(ss == s).flatten()
        sel = sel[torch.argsort(side[sel], descending=True, stable=True)]  # similar sizes share a chunk
        sides = side[sel].tolist()
        c0 = 0
        while c0 < len(sel):
            m = sides[c0]  # the largest box of the chunk bounds every crop's working memory
            per_crop = m * m * 3 * elem + 2 * size * s * m * 8 + 2 * size * m * 3 * elem + size * size * 3 * elem
            step = max(1, budget // per_crop)
            idx = sel[c0 : c0 + step]
            out[idx] = _crop_chunk(flat, image_index[idx], boxes[idx], H, W, size, s, out_dtype)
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


def _gather_patches(flat: Tensor, img: Tensor, boxes: Tensor, H: int, W: int) -> Tuple[Tensor, Tensor, Tensor]:
    """Gather one patch per box, all of the largest box's size, each shifted to stay inside its image.

    Args:
        flat: [V·H·W, ...] pixels of V images; img: [c] image indices; boxes: [c, 4] long inside the images.

    Returns:
        (patches [c, hm, wm, ...], ox [c], oy [c]) with patch pixel (i, j) = image pixel (oy + i, ox + j); every
        box lies inside its patch, and a patch edge is an image edge wherever its box reaches that image edge.
    """
    x0, y0, x1, y1 = boxes.unbind(1)
    hm, wm = min(H, int((y1 - y0).max())), min(W, int((x1 - x0).max()))
    oy = torch.minimum(y0, torch.full_like(y0, H - hm)).clamp_(min=0)
    ox = torch.minimum(x0, torch.full_like(x0, W - wm)).clamp_(min=0)
    rows = oy[:, None] + torch.arange(hm, device=boxes.device)  # [c, hm]
    cols = ox[:, None] + torch.arange(wm, device=boxes.device)  # [c, wm]
    index = (img * (H * W))[:, None, None] + rows[:, :, None] * W + cols[:, None, :]
    return flat[index], ox, oy


def _crop_chunk(
    flat: Tensor, img: Tensor, boxes: Tensor, H: int, W: int, size: int, ss: int, dtype: torch.dtype
) -> Tensor:
    """flat [V·H·W, 3] pixels, img [c] image indices, boxes [c, 4] -> [c, 3, size, size].

    Every box is gathered into a patch of the chunk's largest box size (shifted to stay inside the image), then
    resampled separably with two batched matrix products (fast on CPU and GPU alike).
    """
    c = boxes.shape[0]
    patch, ox, oy = _gather_patches(flat, img, boxes, H, W)
    hm, wm = patch.shape[1], patch.shape[2]
    patch = patch.to(dtype)
    if not flat.dtype.is_floating_point:
        patch = patch / 255.0
    x0, y0, x1, y1 = boxes.unbind(1)
    Ry = _resample_matrix(y0 - oy, y1 - oy, hm, size, ss, dtype)  # [c, S, hm]
    Rx = _resample_matrix(x0 - ox, x1 - ox, wm, size, ss, dtype)  # [c, S, wm]
    tmp = torch.bmm(Ry, patch.reshape(c, hm, wm * 3)).view(c, size, wm, 3)  # rows resampled
    tmp = tmp.permute(0, 2, 1, 3).reshape(c, wm, size * 3)
    res = torch.bmm(Rx, tmp).view(c, size, size, 3)  # [c, x, y, 3]
    return res.permute(0, 3, 2, 1)


# ----------------------------------------------------------------------------------------------------------
# Blur reverse mask
# ----------------------------------------------------------------------------------------------------------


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
    x = F.pad(x, (r, r, r, r), mode="reflect" if (H > r and W > r) else "replicate")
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


# ----------------------------------------------------------------------------------------------------------
# Occlusion-aware masks of interpolated (rendered) views
# ----------------------------------------------------------------------------------------------------------


def _hw(t: Tensor, name: str) -> Tensor:
    if t.ndim == 4 and t.shape[-1] == 1:
        t = t[..., 0]
    assert t.ndim == 3, f"{name} must be [V, H, W] or [V, H, W, 1], got {tuple(t.shape)}"
    return t


def _tolerance(d: Tensor, rel_tol: float, abs_tol: float) -> Tensor:
    return torch.clamp(d * float(rel_tol), min=float(abs_tol))


def visible_in_render(
    uv: Float[Tensor, "v n 2"],
    z: Float[Tensor, "v n"],
    scene_depth: Float[Tensor, "v h w"],
    scene_alpha: Float[Tensor, "v h w"],
    *,
    rel_tol: float = 0.05,
    abs_tol: float = 0.05,
    alpha_threshold: float = 0.5,
) -> Bool[Tensor, "v n"]:
    """Occlusion test of projected points against a full-scene render ('points' rule).

    Point (u, v, z) is visible iff it is inside the image, z > 0, and at pixel (floor(v), floor(u)) the scene alpha
    is > ``alpha_threshold`` and z <= d + max(abs_tol, rel_tol·d), d the rendered (expected) depth.

    Args:
        uv, z: [V, n] projections of the object's points into the V rendered views.
        scene_depth, scene_alpha: [V, H, W] (or [V, H, W, 1]) full-scene render.

    Returns:
        [V, n] bool.
    """
    d = _hw(scene_depth, "scene_depth")
    a = _hw(scene_alpha, "scene_alpha")
    V, H, W = d.shape
    assert a.shape == d.shape, (tuple(a.shape), tuple(d.shape))
    assert uv.shape[0] == V and uv.shape[-1] == 2 and z.shape == uv.shape[:2], (tuple(uv.shape), tuple(z.shape))
    inside, flat = _pixel_index(uv, H, W, z > 0)
    ds = d.reshape(-1)[flat].to(z.dtype)
    al = a.reshape(-1)[flat]
    return inside & (al > alpha_threshold) & (z <= ds + _tolerance(ds, rel_tol, abs_tol))


def object_render_masks(
    object_alpha: Float[Tensor, "v h w"],
    object_depth: Float[Tensor, "v h w"],
    scene_depth: Float[Tensor, "v h w"],
    *,
    rel_tol: float = 0.05,
    abs_tol: float = 0.05,
    alpha_threshold: float = 0.5,
) -> Bool[Tensor, "v h w"]:
    """Occlusion-aware object pixel masks from an object-only render ('object-render' rule).

    Pixel p belongs to the visible object iff object_alpha(p) > ``alpha_threshold``, object_depth(p) > 0 and
    object_depth(p) <= scene_depth(p) + max(abs_tol, rel_tol·scene_depth(p)). (Alpha of the full scene is at least
    the object's, so no scene-alpha test is needed.)

    Args:
        object_alpha, object_depth: [V, H, W] (or [V, H, W, 1]) render of the object's Gaussians only.
        scene_depth: [V, H, W] (or [V, H, W, 1]) render of the whole scene at the same cameras.

    Returns:
        [V, H, W] bool.
    """
    oa = _hw(object_alpha, "object_alpha")
    od = _hw(object_depth, "object_depth")
    sd = _hw(scene_depth, "scene_depth").to(od.dtype)
    assert oa.shape == od.shape == sd.shape, (tuple(oa.shape), tuple(od.shape), tuple(sd.shape))
    return (oa > alpha_threshold) & (od > 0) & (od <= sd + _tolerance(sd, rel_tol, abs_tol))


def interpolated_view_masks(
    config: PromptConfig,
    *,
    scene_depth: Float[Tensor, "v h w"],
    scene_alpha: Optional[Float[Tensor, "v h w"]] = None,
    object_alpha: Optional[Float[Tensor, "v h w"]] = None,
    object_depth: Optional[Float[Tensor, "v h w"]] = None,
    uv: Optional[Float[Tensor, "v n 2"]] = None,
    z: Optional[Float[Tensor, "v n"]] = None,
) -> Bool[Tensor, "v h w"]:
    """Occlusion-aware object pixel masks of rendered views, by ``config.occlusion``.

    'object-render' needs object_alpha, object_depth and scene_depth; 'points' needs uv, z (the object's points
    projected into the views), scene_depth and scene_alpha. See the module docstring for the choice.
    """
    kw = dict(
        rel_tol=config.occlusion_rel_tol, abs_tol=config.occlusion_abs_tol, alpha_threshold=config.alpha_threshold
    )
    if config.occlusion == "object-render":
        if object_alpha is None or object_depth is None:
            raise ValueError("occlusion='object-render' needs the object-only render's alpha and depth")
        return object_render_masks(object_alpha, object_depth, scene_depth, **kw)
    if uv is None or z is None or scene_alpha is None:
        raise ValueError("occlusion='points' needs the projected points (uv, z) and the scene render's alpha")
    d = _hw(scene_depth, "scene_depth")
    visible = visible_in_render(uv, z, d, scene_alpha, **kw)
    return object_pixel_masks(uv, visible, d.shape[1], d.shape[2])


# ----------------------------------------------------------------------------------------------------------
# Building the prompts of a batch of views
# ----------------------------------------------------------------------------------------------------------


def _kind_code(kind: str) -> int:
    return PROMPT_KINDS.index(kind)


def _blur_prompts(images: Tensor, masks: Tensor, idx: Tensor, boxes: Tensor, config: PromptConfig) -> Tensor:
    """Blur-reverse-mask prompts of views ``idx`` (tight boxes ``boxes``) -> [n, 3, S, S].

    Equal to ``crop_and_resize(blur_reverse_mask(images, close_mask(masks)), blur_crop_boxes(boxes))`` on the full
    images, but only the square plus a margin (the blur radius, and the closing's reach) is closed and blurred: a
    pixel of the square depends on image pixels within the blur radius and mask pixels within 2·(closing // 2),
    and where the margin is cut by the image border the patch edge is that image edge, so the border rules
    (reflect-101 for the blur, no erosion from outside for the closing) are the full image's.
    """
    V, H, W, _ = images.shape
    S = config.clip_size
    sq = blur_crop_boxes(boxes, W, H, config.blur_square_scale)  # [n, 4]
    margin = max(config.blur_kernel // 2, 2 * (config.closing_kernel // 2))
    lim = torch.tensor([W, H, W, H], device=sq.device)
    region = torch.minimum((sq + torch.tensor([-margin, -margin, margin, margin], device=sq.device)).clamp(min=0), lim)
    rw, rh = _box_wh(region)
    side = torch.maximum(rw, rh)
    order = torch.argsort(side, descending=True, stable=True)  # similar sizes share a chunk
    sides = side[order].tolist()
    elem = torch.finfo(images.dtype).bits // 8
    pad = config.blur_kernel // 2
    flat_img = images.reshape(-1, 3)
    flat_mask = masks.reshape(-1, 1)
    out = torch.empty((idx.numel(), 3, S, S), dtype=images.dtype, device=images.device)
    c0 = 0
    while c0 < len(order):
        per_view = (12 * elem + 16) * (sides[c0] + 2 * pad) ** 2  # the chunk's largest patch, padded
        step = _views_per_chunk(per_view, config.max_chunk_bytes)
        sel = order[c0 : c0 + step]
        img_patch, ox, oy = _gather_patches(flat_img, idx[sel], region[sel], H, W)
        mask_patch, _, _ = _gather_patches(flat_mask, idx[sel], region[sel], H, W)
        closed = close_mask(mask_patch[..., 0], config.closing_kernel, max_chunk_bytes=config.max_chunk_bytes)
        blurred = blur_reverse_mask(img_patch, closed, config.blur_kernel, config.blur_sigma)
        local = sq[sel] - torch.stack([ox, oy, ox, oy], dim=1)
        out[sel] = crop_and_resize(blurred, local, S, max_chunk_bytes=config.max_chunk_bytes)
        c0 += step
    return out


def build_prompts(
    images: Float[Tensor, "v h w 3"],
    masks: Bool[Tensor, "v h w"],
    is_interpolated: Bool[Tensor, " v"],
    instance: Int[Tensor, " v"],
    camera: Int[Tensor, " v"],
    config: PromptConfig,
    *,
    object_images: Optional[Float[Tensor, "v h w 3"]] = None,
    object_masks: Optional[Bool[Tensor, "v h w"]] = None,
) -> PromptBatch:
    """Turn V views (of any number of proposals, one image size) into the prompts CLIP is shown.

    Every view is one (proposal, camera) pair. Reference views (``is_interpolated`` False) get
    ``config.reference_kind`` on their image (the dataset image); interpolated views get ``config.kind`` on their
    image (the full-scene render) or, for 'segmented-gaussian', on ``object_images``. Views whose mask has fewer than
    max(1, ``config.min_mask_pixels``) pixels are dropped and listed in the batch. Output order: view order, then
    level.

    Args:
        images: [V, H, W, 3] float 0..1: dataset images for reference views, full-scene renders for interpolated
            (unused at segmented-Gaussian views: any image will do there).
        masks: [V, H, W] bool, the object's visible pixels in every view (reference: :func:`object_pixel_masks` of
            the depth-validated points; interpolated: :func:`interpolated_view_masks`). Gives the crop box, the blur
            mask (closed here) and the drop decision.
        is_interpolated: [V] bool.
        instance: [V] long proposal ids.
        camera: [V] long camera indices (the caller's camera list).
        config: the prompt settings.
        object_images: [V, H, W, 3] object-only renders; needed (at least at the interpolated views) when
            config.kind is 'segmented-gaussian', ignored otherwise.
        object_masks: optional [V, H, W] bool silhouettes of the object in ``object_images`` (object_alpha >
            threshold); the segmented-Gaussian crop is the tight box of ``masks | object_masks``.

    Returns:
        :class:`PromptBatch` of [P, 3, S, S] images, S = config.clip_size.
    """
    assert images.ndim == 4 and images.shape[-1] == 3 and images.dtype.is_floating_point, (
        tuple(images.shape),
        images.dtype,
    )
    V, H, W, _ = images.shape
    dev = images.device
    assert masks.shape == (V, H, W) and masks.dtype == torch.bool, (tuple(masks.shape), masks.dtype)
    masks = masks.to(dev)
    is_interpolated = is_interpolated.to(dev)
    assert is_interpolated.shape == (V,) and is_interpolated.dtype == torch.bool, tuple(is_interpolated.shape)
    instance = instance.to(device=dev, dtype=torch.long).reshape(-1)
    camera = camera.to(device=dev, dtype=torch.long).reshape(-1)
    assert instance.shape == (V,) and camera.shape == (V,), (tuple(instance.shape), tuple(camera.shape))
    S = config.clip_size

    counts = masks.flatten(1).sum(dim=1) if V > 0 else torch.zeros(0, dtype=torch.long, device=dev)
    keep = counts >= max(1, int(config.min_mask_pixels))
    kinds = torch.where(
        is_interpolated,
        torch.full((V,), _kind_code(config.kind), device=dev),
        torch.full((V,), _kind_code(config.reference_kind), device=dev),
    )
    boxes, _ = mask_boxes(masks)

    parts: List[Tuple[Tensor, Tensor, Tensor]] = []  # (view index [n], level [n], images [n, 3, S, S])

    # Crops: the view's own image, tight (or multi-level) box of the mask.
    idx = torch.nonzero(keep & (kinds == KIND_CROP)).flatten()
    if idx.numel() > 0:
        L = config.num_levels
        b = multi_level_boxes(boxes[idx], W, H, L, config.level_expansion) if L > 1 else boxes[idx][:, None]
        imgs = crop_and_resize(
            images,
            b.reshape(-1, 4),
            S,
            image_index=idx.repeat_interleave(L),
            max_chunk_bytes=config.max_chunk_bytes,
        )
        levels = torch.arange(L, device=dev).repeat(idx.numel())
        parts.append((idx.repeat_interleave(L), levels, imgs))

    # Blur reverse mask: closed mask, blurred outside, square crop around the box.
    idx = torch.nonzero(keep & (kinds == KIND_BLUR)).flatten()
    if idx.numel() > 0:
        parts.append((idx, torch.zeros_like(idx), _blur_prompts(images, masks, idx, boxes[idx], config)))

    # Segmented Gaussian: the object-only render, cropped on the object's box.
    idx = torch.nonzero(keep & (kinds == KIND_SEGMENTED)).flatten()
    if idx.numel() > 0:
        if object_images is None:
            raise ValueError("kind='segmented-gaussian' needs object_images (object-only renders of the views)")
        assert object_images.shape == images.shape, (tuple(object_images.shape), tuple(images.shape))
        b = boxes[idx]
        if object_masks is not None:
            assert object_masks.shape == (V, H, W) and object_masks.dtype == torch.bool, tuple(object_masks.shape)
            b, _ = mask_boxes(object_masks.to(dev)[idx] | masks[idx])
        src = object_images.to(device=dev, dtype=images.dtype)
        imgs = crop_and_resize(src, b, S, image_index=idx, max_chunk_bytes=config.max_chunk_bytes)
        parts.append((idx, torch.zeros_like(idx), imgs))

    dropped = ~keep
    if parts:
        view = torch.cat([p[0] for p in parts])
        level = torch.cat([p[1] for p in parts])
        imgs = torch.cat([p[2] for p in parts])
        order = torch.argsort(view * (config.num_levels + 1) + level, stable=True)
        view, level, imgs = view[order], level[order], imgs[order]
    else:
        view = torch.zeros(0, dtype=torch.long, device=dev)
        level = view.clone()
        imgs = torch.zeros((0, 3, S, S), dtype=images.dtype, device=dev)
    return PromptBatch(
        images=imgs,
        is_interpolated=is_interpolated[view],
        instance=instance[view],
        camera=camera[view],
        level=level.to(torch.long),
        kind=kinds[view].to(torch.long),
        dropped_instance=instance[dropped],
        dropped_camera=camera[dropped],
        dropped_is_interpolated=is_interpolated[dropped],
    )
