"""The hard visual prompt kinds, one record each (paper, "Hard visual prompts"; docs/method.md#prompts).

Every question about a kind (which renders its interpolated views need, whether it applies to a dataset image, how
its images are built, what the paper's tables call it, which rows of the benchmark's Table 2 it has, where its
prompts go on the contact sheets) is answered by its :class:`PromptKindSpec` in :data:`PROMPT_KINDS`, so adding a
kind is one record here. :data:`PromptKind` is the same keys as a ``Literal`` for
the command-line choices (a test checks they agree).

* **crop**: the tight box of the mask, optionally OpenMask3D's multi-level boxes, on the view's own image (the
  dataset image, or the full-scene render of an interpolated view).
* **blur** (blur reverse mask): the mask closed, the image blurred outside it, then a square crop of side
  int(max(w, h) / 0.7) centred on the box, on the view's own image.
* **segmented-gaussian**: the object-only render (the proposal's Gaussians alone) cropped on the box of the
  object's silhouette in it; only defined for rendered views. Its mask under the paper's protocol is that
  silhouette, so it needs no full-scene render.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Literal, Optional, Protocol, Tuple

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.nvs.prompts.blur import BlurSettings, blur_prompts
from nvsmask3d.nvs.prompts.crops import crop_and_resize, multi_level_boxes
from nvsmask3d.nvs.prompts.masks import mask_boxes

#: The kinds defined on a dataset image (``PromptConfig.reference_kind``); those with ``dataset_image``.
ReferenceKind = Literal["crop", "blur"]


@dataclass(frozen=True)
class KindInputs:
    """The views one :func:`~nvsmask3d.nvs.prompts.build_prompts` call turns into prompts (one image size)."""

    images: Float[Tensor, "v h w 3"]
    """Every view's own image: dataset images for reference views, full-scene renders for interpolated ones."""
    masks: Bool[Tensor, "v h w"]
    """The object's pixels in every view."""
    boxes: Int[Tensor, "v 4"]
    """Tight boxes of ``masks``."""
    object_images: Optional[Float[Tensor, "v h w 3"]] = None
    """Object-only renders (kinds with ``object_render``)."""
    object_masks: Optional[Bool[Tensor, "v h w"]] = None
    """The object's silhouettes in ``object_images`` (object alpha above the threshold), when known."""
    image_index: Optional[Int[Tensor, " v"]] = None
    """The image of every view (view v shows ``images[image_index[v]]``); None: ``images[v]``."""

    def image_of(self, idx: Tensor) -> Tensor:
        """The images (indices into ``images``) of views ``idx``."""
        return idx if self.image_index is None else self.image_index[idx]


class BuildSettings(BlurSettings, Protocol):
    """What the builders read of the prompt settings (:class:`~nvsmask3d.nvs.prompts.config.PromptConfig` is one;
    declared here because the settings import this table, which must not import them back)."""

    level_expansion: float
    """Growth of the multi-level crop boxes per level."""

    @property
    def num_levels(self) -> int:
        """Crop levels to make (1: the tight box only)."""
        ...


#: ``build(views, idx, config) -> (view index [n], level [n], images [n, 3, S, S])``: the prompts of views ``idx``
#: (all kept, all of this kind), several per view for multi-level crops, S = config.clip_size.
Builder = Callable[[KindInputs, Int[Tensor, " k"], BuildSettings], Tuple[Tensor, Tensor, Tensor]]


@dataclass(frozen=True)
class SheetSection:
    """A section of the prompt contact sheets (:mod:`~nvsmask3d.nvs.contact_sheet`): the prompts of one kind on
    one sort of view (reference or interpolated)."""

    title: str
    """Its header line on the sheet."""
    order: int
    """Its place on the sheet: sections are drawn by increasing order."""


@dataclass(frozen=True)
class PromptKindSpec:
    """What one prompt kind is and needs."""

    key: str
    """The command-line name (``--prompt``)."""
    code: int
    """Its code in :attr:`PromptBatch.kind` (its position in :data:`PROMPT_KINDS`)."""
    title: str
    """Its name as the paper's tables print it (Table 2's "Visual prompt" column)."""
    scene_rgb: bool
    """Interpolated views need the full-scene colour render: the prompt is made from it."""
    object_render: bool
    """Interpolated views need the object-only render: the prompt is made from it, and under the paper's protocol
    its mask is the object's silhouette there (otherwise the mask is the projected 3D mask)."""
    dataset_image: bool
    """Defined on a dataset image, so a reference view may use it (``PromptConfig.reference_kind``)."""
    build: Builder
    """Makes the prompt images of the views of this kind."""
    reference_section: SheetSection
    """The contact sheets' section of its prompts on reference (dataset) views."""
    interpolated_section: SheetSection
    """The contact sheets' section of its prompts on interpolated (rendered) views."""
    table2_interp: Tuple[int, ...] = ()
    """N_interp of its rows in the benchmark's Table 2 (secondary visual prompts), in row order; empty: no row."""


def _crop(views: KindInputs, idx: Tensor, config: BuildSettings) -> Tuple[Tensor, Tensor, Tensor]:
    """The view's own image cropped on the tight (or multi-level) box of its mask."""
    _, H, W, _ = views.images.shape
    L = config.num_levels
    boxes = views.boxes[idx]
    b = multi_level_boxes(boxes, W, H, L, config.level_expansion) if L > 1 else boxes[:, None]
    imgs = crop_and_resize(
        views.images, b.reshape(-1, 4), config.clip_size,
        image_index=views.image_of(idx).repeat_interleave(L), max_chunk_bytes=config.max_chunk_bytes, clip_input=config.clip_input,
    )
    levels = torch.arange(L, device=idx.device).repeat(idx.numel())
    return idx.repeat_interleave(L), levels, imgs


def _blur(views: KindInputs, idx: Tensor, config: BuildSettings) -> Tuple[Tensor, Tensor, Tensor]:
    """Closed mask, blurred outside, square crop around the box."""
    imgs = blur_prompts(views.images, views.masks, idx, views.boxes[idx], config, image_index=views.image_of(idx))
    return idx, torch.zeros_like(idx), imgs


def _segmented(views: KindInputs, idx: Tensor, config: BuildSettings) -> Tuple[Tensor, Tensor, Tensor]:
    """The object-only render cropped on the box of the view's mask united with the object's silhouette."""
    images, masks = views.images, views.masks
    if views.object_images is None:
        raise ValueError("kind='segmented-gaussian' needs object_images (object-only renders of the views)")
    assert views.object_images.shape == (*masks.shape, 3), (tuple(views.object_images.shape), tuple(masks.shape))
    b = views.boxes[idx]
    if views.object_masks is not None:
        assert views.object_masks.shape == masks.shape and views.object_masks.dtype == torch.bool, tuple(
            views.object_masks.shape
        )
        b, _ = mask_boxes(views.object_masks.to(masks.device)[idx] | masks[idx])
    src = views.object_images.to(device=images.device)
    if images.dtype.is_floating_point:  # the renders in the images' precision (uint8 images: kept as they are)
        src = src.to(images.dtype)
    imgs = crop_and_resize(src, b, config.clip_size, image_index=idx, max_chunk_bytes=config.max_chunk_bytes,
                           clip_input=config.clip_input)
    return idx, torch.zeros_like(idx), imgs


PROMPT_KINDS: Dict[str, PromptKindSpec] = {
    spec.key: spec
    for spec in (
        PromptKindSpec("crop", 0, "Cropping", scene_rgb=True, object_render=False, dataset_image=True, build=_crop,
                       reference_section=SheetSection("reference crops", 0),
                       interpolated_section=SheetSection("interpolated renders (crop)", 3), table2_interp=(0, 1)),
        PromptKindSpec("blur", 1, "Blur Reverse Mask", scene_rgb=True, object_render=False, dataset_image=True,
                       build=_blur, reference_section=SheetSection("reference blur prompts", 1),
                       interpolated_section=SheetSection("interpolated renders (blur)", 4), table2_interp=(1,)),
        PromptKindSpec("segmented-gaussian", 2, "Segmented Gaussian", scene_rgb=False, object_render=True,
                       dataset_image=False, build=_segmented,
                       reference_section=SheetSection("reference segmented-Gaussian renders", 2),
                       interpolated_section=SheetSection("segmented-Gaussian renders", 5), table2_interp=(1,)),
    )
}
"""Every prompt kind by its command-line name, in the order of their codes."""

KIND_CROP = PROMPT_KINDS["crop"].code
KIND_BLUR = PROMPT_KINDS["blur"].code
KIND_SEGMENTED = PROMPT_KINDS["segmented-gaussian"].code


def prompt_kind(kind: str) -> PromptKindSpec:
    """The record of a prompt kind; ValueError naming the known kinds for any other name."""
    try:
        return PROMPT_KINDS[kind]
    except KeyError:
        raise ValueError(f"prompt kind must be one of {', '.join(PROMPT_KINDS)}, got {kind!r}") from None


def kind_code(kind: str) -> int:
    """The integer code of a prompt kind (:attr:`PromptKindSpec.code`)."""
    return prompt_kind(kind).code
