"""The prompt settings, :class:`PromptConfig` (docs/method.md#prompts).

Which prompt each view gets, the drop rule of interpolated views, the occlusion test used when that rule asks for
one, and the sizes of blur, closing, crop levels and CLIP input.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Tuple

from nvsmask3d.nvs.prompts.batch import DEFAULT_MAX_CHUNK_BYTES
from nvsmask3d.nvs.prompts.crops import ClipInput
from nvsmask3d.nvs.prompts.kinds import PROMPT_KINDS, PromptKindSpec, ReferenceKind
from nvsmask3d.settings.prompt_kinds import PromptKind

OcclusionRule = Literal["object-render", "points"]

#: splatfacto's eval background (``nvsmask3d.model.EVAL_BACKGROUND``; repeated here because the core does not import
#: nerfstudio). The colour behind the object in segmented-Gaussian renders.
SEGMENTED_BACKGROUND: Tuple[float, float, float] = (0.1490, 0.1647, 0.2157)


@dataclass
class PromptConfig:
    """How every view of a proposal is turned into the image(s) CLIP is shown."""

    kind: PromptKind = "crop"
    """Prompt of the interpolated (rendered) views: 'crop' (tight box of the visible object, optionally
    multi-level), 'blur' (blur reverse mask + square crop) or 'segmented-gaussian' (object-only render, cropped;
    the paper's best)."""
    reference_kind: ReferenceKind = "crop"
    """Prompt of the reference (dataset) views, always on the dataset image. Segmented Gaussians are not defined
    for dataset images (the paper's reference views are the original top-k crops)."""
    multi_level: bool = False
    """OpenMask3D's multi-level crops for the 'crop' prompts (reference and interpolated)."""
    levels: int = 3
    """Number of crop levels when multi_level (level 0 = tight box)."""
    level_expansion: float = 0.1
    """Level l grows the box by int(level_expansion·w)·l and int(level_expansion·h)·l on each side."""
    drop_occluded_views: bool = False
    """Interpolated views: False (the paper's protocol, default): a view is kept whenever its object renders at
    all, and its mask is the object without any occlusion test, so every proposal gets λ = N_interp·(k − 1)
    interpolated views. The mask is the object's silhouette (object alpha > alpha_threshold) in the object-only
    render for 'segmented-gaussian', which shows the object whatever stands in front of it, and the projected 3D
    mask (the object's points in front of the camera, inside the image) for 'crop' and 'blur'; no full-scene
    occlusion render is made for 'segmented-gaussian'. True: the occlusion-aware masks of ``occlusion`` and the
    ``min_mask_pixels`` drop, for views the rendered scene hides (a crop or blur prompt of an object behind a
    wall shows the wall) at the price of fewer views per proposal and the full-scene renders."""
    min_mask_pixels: int = 10
    """Views whose object pixel mask has fewer pixels are dropped (and counted): always for reference views, and
    for interpolated views only with drop_occluded_views (otherwise 1 pixel keeps them). At least 1 pixel is
    always required. Neither the paper nor the authors drop interpolated views; the reference-view rule is ours
    (a 3-pixel crop of a top-k view gives CLIP nothing to recognise)."""
    clip_size: int = 336
    """Side of the square CLIP input (ViT-L-14-336: 336)."""
    clip_input: ClipInput = "stretch"
    """How every crop becomes that square: 'stretch' (ours) or 'center-crop' (its centred square, CLIP's
    preprocess as OpenMask3D runs it)."""
    blur_kernel: int = 41
    """Gaussian blur kernel size (odd) of the blur reverse mask."""
    blur_sigma: float = 5.0
    """Gaussian blur sigma (pixels)."""
    blur_square_scale: float = 0.7
    """The blur prompt is the square of side int(max(w, h) / blur_square_scale) centred on the box."""
    closing_kernel: int = 5
    """Max-pool kernel (odd) of the morphological closing of the blur mask."""
    occlusion: OcclusionRule = "object-render"
    """Occlusion rule of interpolated views with drop_occluded_views: 'object-render' (object-only alpha/depth
    against the scene depth; default, dense and robust) or 'points' (projected points against the rendered scene
    depth and alpha)."""
    occlusion_rel_tol: float = 0.05
    """Relative depth tolerance: visible iff depth <= scene_depth + max(abs_tol, rel_tol·scene_depth)."""
    occlusion_abs_tol: float = 0.05
    """Absolute depth tolerance in metres (see occlusion_rel_tol)."""
    alpha_threshold: float = 0.5
    """Alpha above which a rendered pixel counts as covered (scene alpha for 'points', object alpha otherwise;
    also the silhouette of segmented-Gaussian views)."""
    background: Tuple[float, float, float] = SEGMENTED_BACKGROUND
    """Background colour the orchestration passes to the object-only render (splatfacto's eval background)."""
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES
    """Working-memory budget of one chunk of views or crops."""

    def __post_init__(self) -> None:
        if self.kind not in PROMPT_KINDS:
            raise ValueError(f"PromptConfig.kind must be one of {tuple(PROMPT_KINDS)}, got {self.kind!r}")
        on_images = [k for k, spec in PROMPT_KINDS.items() if spec.dataset_image]
        if self.reference_kind not in on_images:
            names = " or ".join(repr(k) for k in on_images)
            raise ValueError(f"PromptConfig.reference_kind must be {names}, got {self.reference_kind!r}")
        if self.occlusion not in ("object-render", "points"):
            raise ValueError(f"PromptConfig.occlusion must be 'object-render' or 'points', got {self.occlusion!r}")
        if self.clip_input not in ("stretch", "center-crop"):
            raise ValueError(f"PromptConfig.clip_input must be 'stretch' or 'center-crop', got {self.clip_input!r}")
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
    def spec(self) -> PromptKindSpec:
        """The record of the interpolated views' prompt kind (``kind``)."""
        return PROMPT_KINDS[self.kind]

    @property
    def num_levels(self) -> int:
        """Crop levels actually produced for 'crop' prompts (1 unless multi_level)."""
        return self.levels if self.multi_level else 1

    def min_view_pixels(self, interpolated: bool) -> int:
        """The fewest mask pixels that keep a view: max(1, min_mask_pixels) for reference views and, with
        drop_occluded_views, for interpolated views; 1 for interpolated views otherwise."""
        if interpolated and not self.drop_occluded_views:
            return 1
        return max(1, int(self.min_mask_pixels))
