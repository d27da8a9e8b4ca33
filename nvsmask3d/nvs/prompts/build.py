"""Building the prompts of a batch of views: each view's prompt kind on its image, then one :class:`PromptBatch`.

Decisions (docs/method.md#prompts):
    * Drop rule: a view whose pixel mask has fewer than :meth:`PromptConfig.min_view_pixels` pixels is dropped
      and recorded in the batch (instance, camera, flag): ``min_mask_pixels`` (default 10; never fewer than 1) for
      reference views, and for interpolated views only with ``drop_occluded_views``; otherwise an interpolated
      view is kept whenever its mask has a pixel (the paper's protocol).
    * Segmented Gaussians on reference views: not defined by the paper for dataset images (the paper uses the
      dataset image, never a re-render, for reference views, and calls blur / crop / segmented Gaussian applied
      on interpolated views "secondary visual prompts" that enhance "the original top-k cropped images").
      So ``PromptConfig.kind`` is the prompt of the interpolated views and reference views use
      ``PromptConfig.reference_kind`` ("crop" by default, or "blur"), always on the dataset image.
    * Segmented-Gaussian prompt: the object-only render (background :data:`SEGMENTED_BACKGROUND`, splatfacto's
      eval background) cropped on the tight box of the object's own silhouette in that render (``object_masks``,
      i.e. object_alpha > 0.5) united with the view's mask. With ``drop_occluded_views`` the mask is the
      occlusion-aware one and the object-only render shows the occluded parts too: cutting them off at the
      occluder's edge would only remove object pixels, while the drop decision still uses the occlusion-aware
      mask, so every prompt kind sees the same views.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np
import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.nvs.prompts.batch import PromptBatch
from nvsmask3d.nvs.prompts.config import PromptConfig
from nvsmask3d.nvs.prompts.kinds import PROMPT_KINDS, KindInputs
from nvsmask3d.nvs.prompts.masks import mask_boxes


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
    image_index: Optional[Int[Tensor, " v"]] = None,
) -> PromptBatch:
    """Turn V views (of any number of proposals, one image size) into the prompts CLIP is shown.

    Every view is one (proposal, camera) pair. Reference views (``is_interpolated`` False) get
    ``config.reference_kind`` on their image (the dataset image); interpolated views get ``config.kind`` on their
    image (the full-scene render) or, for 'segmented-gaussian', on ``object_images``. Views whose mask has fewer than
    ``config.min_view_pixels(is_interpolated)`` pixels are dropped and listed in the batch (see the module
    docstring). Output order: view order, then level.

    Args:
        images: [V, H, W, 3] float 0..1 or uint8 (only the crops are converted, as ``image.float() / 255``):
            dataset images for reference views, full-scene renders for interpolated (unused at segmented-Gaussian
            views: any image will do there). With ``image_index``, [I, H, W, 3]: any number of images.
        masks: [V, H, W] bool, the object's pixels in every view (reference: ``object_pixel_masks`` of the
            depth-validated points; interpolated: ``interpolated_prompt_masks``). Gives the crop box, the blur
            mask (closed here) and the drop decision.
        is_interpolated: [V] bool.
        instance: [V] long proposal ids.
        camera: [V] long camera indices (the caller's camera list).
        config: the prompt settings.
        object_images: [V, H, W, 3] object-only renders; needed (at least at the interpolated views) when
            config.kind is 'segmented-gaussian', ignored otherwise.
        object_masks: optional [V, H, W] bool silhouettes of the object in ``object_images`` (object_alpha >
            threshold); the segmented-Gaussian crop is the tight box of ``masks | object_masks``.
        image_index: optional [V] long, the image of every view: view v shows ``images[image_index[v]]`` (views
            of the same dataset image then share it, no copy); None: ``images[v]``.

    Returns:
        :class:`PromptBatch` of [P, 3, S, S] images, S = config.clip_size.
    """
    assert images.ndim == 4 and images.shape[-1] == 3, tuple(images.shape)
    assert images.dtype.is_floating_point or images.dtype == torch.uint8, images.dtype
    _, H, W, _ = images.shape
    V = masks.shape[0]
    dev = images.device
    if image_index is None:
        assert images.shape[0] == V, (tuple(images.shape), V)
    else:
        image_index = image_index.to(device=dev, dtype=torch.long).reshape(-1)
        assert image_index.shape == (V,), (tuple(image_index.shape), V)
    assert masks.shape == (V, H, W) and masks.dtype == torch.bool, (tuple(masks.shape), masks.dtype)
    masks = masks.to(dev)
    is_interpolated = is_interpolated.to(dev)
    assert is_interpolated.shape == (V,) and is_interpolated.dtype == torch.bool, tuple(is_interpolated.shape)
    instance = instance.to(device=dev, dtype=torch.long).reshape(-1)
    camera = camera.to(device=dev, dtype=torch.long).reshape(-1)
    assert instance.shape == (V,) and camera.shape == (V,), (tuple(instance.shape), tuple(camera.shape))
    S = config.clip_size

    counts = masks.flatten(1).sum(dim=1) if V > 0 else torch.zeros(0, dtype=torch.long, device=dev)
    least = torch.where(
        is_interpolated,
        torch.full((V,), config.min_view_pixels(True), device=dev),
        torch.full((V,), config.min_view_pixels(False), device=dev),
    )
    keep = counts >= least
    kinds = torch.where(
        is_interpolated,
        torch.full((V,), config.spec.code, device=dev),
        torch.full((V,), PROMPT_KINDS[config.reference_kind].code, device=dev),
    )
    # Which views are kept, and their kinds, read to the host once: the views of each kind are then host indices.
    keep_h, kinds_h = (t.numpy() for t in torch.stack([keep.long(), kinds.long()]).cpu())
    keep_h = keep_h.astype(bool)
    boxes, _ = mask_boxes(masks)
    views = KindInputs(images, masks, boxes, object_images, object_masks, image_index)

    # Each kind's views through its builder (PROMPT_KINDS, in code order).
    parts: List[Tuple[Tensor, Tensor, Tensor]] = []  # (view index [n], level [n], images [n, 3, S, S])
    for spec in PROMPT_KINDS.values():
        host_idx = np.flatnonzero(keep_h & (kinds_h == spec.code))
        if host_idx.size > 0:
            parts.append(spec.build(views, torch.from_numpy(host_idx).to(dev), config))

    dropped = torch.from_numpy(np.flatnonzero(~keep_h)).to(dev)
    if parts:
        view = torch.cat([p[0] for p in parts])
        level = torch.cat([p[1] for p in parts])
        imgs = torch.cat([p[2] for p in parts])
        order = torch.argsort(view * (config.num_levels + 1) + level, stable=True)
        view, level, imgs = view[order], level[order], imgs[order]
    else:
        view = torch.zeros(0, dtype=torch.long, device=dev)
        level = view.clone()
        imgs = torch.zeros((0, 3, S, S), dtype=images.dtype if images.dtype.is_floating_point else torch.float32,
                           device=dev)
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
