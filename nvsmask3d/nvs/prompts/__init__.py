"""Hard visual prompts (paper, "Hard visual prompts"; docs/method.md#prompts): crops, blur reverse mask and
segmented-Gaussian crops, for reference (dataset) views and interpolated (rendered) views.

Plain tensor functions: no nerfstudio import, no model; the device follows the inputs (CPU and GPU alike). The
orchestration (:mod:`nvsmask3d.nvs.views`) renders (full scene and object-only) and passes the renders here as
tensors. One module per concern:

* :mod:`~nvsmask3d.nvs.prompts.kinds`: the prompt kinds, one :class:`PromptKindSpec` each in :data:`PROMPT_KINDS`
  (the renders it needs, its builder, its name in the paper's tables);
* :mod:`~nvsmask3d.nvs.prompts.batch`: the result, :class:`PromptBatch`, and chunking;
* :mod:`~nvsmask3d.nvs.prompts.config`: the settings, :class:`PromptConfig`;
* :mod:`~nvsmask3d.nvs.prompts.masks`: pixel masks of projected points, closing, tight boxes;
* :mod:`~nvsmask3d.nvs.prompts.occlusion`: the masks of interpolated views (the paper's, or occlusion-aware);
* :mod:`~nvsmask3d.nvs.prompts.crops`: crop-and-resize and multi-level boxes;
* :mod:`~nvsmask3d.nvs.prompts.blur`: the blur reverse mask prompt;
* :mod:`~nvsmask3d.nvs.prompts.build`: :func:`build_prompts`, every view's prompt into one batch.

Conventions (docs/method.md#conventions):
    * Images are channels-last ``[V, H, W, 3]`` floats in 0..1 (``crop_and_resize`` also takes uint8); prompts
      come out channels-first ``[P, 3, S, S]`` floats in 0..1, *not* CLIP-normalised (the encoder does that).
    * Pixel (i, j) covers [j, j + 1) × [i, i + 1), its centre is (j + 0.5, i + 0.5) (as in gsplat and
      nerfstudio), so a projected point (u, v) lands in pixel (floor(v), floor(u)).
    * Boxes are integer pixel boxes ``(x0, y0, x1, y1)`` with exclusive x1, y1 (width x1 − x0).

Typical use (per camera-size group; :mod:`nvsmask3d.nvs.views` does this)::

    cfg = PromptConfig(kind="segmented-gaussian")
    ref_masks = object_pixel_masks(uv_ref, visible_ref, H, W)                 # depth-validated points
    int_masks = interpolated_prompt_masks(cfg, H=H, W=W, object_alpha=oa)     # the paper's: the silhouette
    batch = build_prompts(images, masks, is_interp, instance, camera, cfg,
                          object_images=object_rgb, object_masks=oa[..., 0] > cfg.alpha_threshold)
"""

from nvsmask3d.nvs.prompts.batch import DEFAULT_MAX_CHUNK_BYTES, PromptBatch, views_per_chunk
from nvsmask3d.nvs.prompts.blur import (
    blur_crop_boxes,
    blur_prompts,
    blur_reverse_mask,
    gaussian_blur,
    gaussian_kernel1d,
)
from nvsmask3d.nvs.prompts.build import build_prompts
from nvsmask3d.nvs.prompts.config import SEGMENTED_BACKGROUND, OcclusionRule, PromptConfig
from nvsmask3d.nvs.prompts.crops import crop_and_resize, gather_patches, multi_level_boxes
from nvsmask3d.nvs.prompts.kinds import (
    KIND_BLUR,
    KIND_CROP,
    KIND_SEGMENTED,
    PROMPT_KINDS,
    KindInputs,
    PromptKindSpec,
    ReferenceKind,
    SheetSection,
    kind_code,
    prompt_kind,
)
from nvsmask3d.nvs.prompts.masks import (
    box_wh,
    close_mask,
    mask_boxes,
    object_pixel_masks,
    pixel_index,
    unit_float,
    view_maps,
)
from nvsmask3d.nvs.prompts.occlusion import (
    interpolated_prompt_masks,
    interpolated_view_masks,
    object_render_masks,
    object_silhouettes,
    projected_object_masks,
    visible_in_render,
)

__all__ = [
    "unit_float",
    "DEFAULT_MAX_CHUNK_BYTES",
    "KIND_BLUR",
    "KIND_CROP",
    "KIND_SEGMENTED",
    "PROMPT_KINDS",
    "SEGMENTED_BACKGROUND",
    "KindInputs",
    "OcclusionRule",
    "PromptBatch",
    "PromptConfig",
    "PromptKindSpec",
    "ReferenceKind",
    "SheetSection",
    "blur_crop_boxes",
    "blur_prompts",
    "blur_reverse_mask",
    "box_wh",
    "build_prompts",
    "close_mask",
    "crop_and_resize",
    "gather_patches",
    "gaussian_blur",
    "gaussian_kernel1d",
    "interpolated_prompt_masks",
    "interpolated_view_masks",
    "kind_code",
    "mask_boxes",
    "multi_level_boxes",
    "object_pixel_masks",
    "object_render_masks",
    "object_silhouettes",
    "pixel_index",
    "projected_object_masks",
    "prompt_kind",
    "view_maps",
    "views_per_chunk",
    "visible_in_render",
]
