"""The views of a group of proposals turned into one prompt batch (:class:`ViewSet`, the views stage's last step,
:mod:`nvsmask3d.nvs.views`): reference views indexing shared dataset images or carrying their own, interpolated
views carrying their renders, built by :func:`~nvsmask3d.nvs.prompts.build_prompts` in the order of the views."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

import torch
from torch import Tensor

from nvsmask3d.nvs.prompts import PromptBatch, PromptConfig, build_prompts


@dataclass
class ViewSet:
    """The views of one or more proposals, ready for :func:`build_prompts`.

    Reference views either carry their images (the straightforward path) or, with ``add_reference``, index the
    dataset images of ``source`` (the batched path's uint8 stack on the device: no copy, and only the crops are
    converted to float)."""

    images: List[Tensor]
    masks: List[Tensor]
    object_images: List[Tensor]
    object_masks: List[Tensor]
    is_interpolated: List[Tensor]
    instance: List[Tensor]
    camera: List[Tensor]
    source: Optional[Tensor] = None
    """[I, H, W, 3] the dataset images reference views index (``add_reference``)."""
    ref_masks: List[Tensor] = field(default_factory=list)
    ref_index: List[Tensor] = field(default_factory=list)
    ref_instance: List[Tensor] = field(default_factory=list)
    ref_camera: List[Tensor] = field(default_factory=list)

    @classmethod
    def empty(cls, source: Optional[Tensor] = None) -> "ViewSet":
        return cls([], [], [], [], [], [], [], source)

    def add(self, images, masks, object_images, object_masks, interpolated: bool, instance: int, camera) -> None:
        n = images.shape[0]
        dev = images.device
        self.images.append(images)
        self.masks.append(masks)
        self.object_images.append(object_images)
        self.object_masks.append(object_masks)
        self.is_interpolated.append(torch.full((n,), interpolated, dtype=torch.bool, device=dev))
        self.instance.append(torch.full((n,), instance, dtype=torch.long, device=dev))
        self.camera.append(camera.to(dev))

    def add_reference(self, index: Tensor, masks: Tensor, instance: int, camera: Tensor) -> None:
        """Reference views of proposal ``instance``: dataset images ``source[index]``, their masks and cameras."""
        dev = masks.device
        self.ref_masks.append(masks)
        self.ref_index.append(index.to(dev))
        self.ref_instance.append(torch.full((masks.shape[0],), instance, dtype=torch.long, device=dev))
        self.ref_camera.append(camera.to(dev))

    def prompts(self, config: PromptConfig) -> PromptBatch:
        parts = []
        if self.ref_masks:
            masks = torch.cat(self.ref_masks)
            parts.append(build_prompts(
                self.source, masks, torch.zeros(masks.shape[0], dtype=torch.bool, device=masks.device),
                torch.cat(self.ref_instance), torch.cat(self.ref_camera), config,
                image_index=torch.cat(self.ref_index),
            ))
        if self.images:
            images = _cat(self.images)
            same = all(o is i for o, i in zip(self.object_images, self.images))  # one copy of the images
            parts.append(build_prompts(
                images,
                _cat(self.masks),
                _cat(self.is_interpolated),
                _cat(self.instance),
                _cat(self.camera),
                config,
                object_images=images if same else _cat(self.object_images),
                object_masks=_cat(self.object_masks),
            ))
        if len(parts) == 1:
            return parts[0]
        return _in_view_order(PromptBatch.cat(parts))


def _cat(tensors: List[Tensor]) -> Tensor:
    """``torch.cat``, without a copy for a single tensor."""
    return tensors[0] if len(tensors) == 1 else torch.cat(tensors)


def _in_view_order(batch: PromptBatch) -> PromptBatch:
    """A group's reference and interpolated prompts (built apart) in the order of one :func:`build_prompts` over its
    views: proposal by proposal (increasing ids), its reference views, then its interpolated views, and the
    dropped views in the same order (the sorts are stable, so each part keeps its own order)."""
    order = torch.argsort(batch.instance * 2 + batch.is_interpolated.long(), stable=True)
    dorder = torch.argsort(batch.dropped_instance * 2 + batch.dropped_is_interpolated.long(), stable=True)
    kept = {n: getattr(batch, n)[order] for n in ("images", "is_interpolated", "instance", "camera", "level", "kind")}
    dropped = {n: getattr(batch, n)[dorder] for n in ("dropped_instance", "dropped_camera", "dropped_is_interpolated")}
    return PromptBatch(**kept, **dropped)
