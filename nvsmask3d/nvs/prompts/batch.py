"""The result of the prompt stage, :class:`PromptBatch`, and the chunking every prompt function shares.

A batch holds the prompt images of any number of views, each carrying its own membership (proposal, camera,
reference or interpolated, crop level, prompt kind), and the views that were dropped (docs/method.md#prompts).
Prompt functions process views and crops in chunks whose working memory stays within a byte budget
(:data:`DEFAULT_MAX_CHUNK_BYTES`, :func:`views_per_chunk`), on CPU and GPU alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Union

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

DEFAULT_MAX_CHUNK_BYTES = 1 << 29  # working memory of one chunk of views / crops (about 0.5 GB)


def views_per_chunk(bytes_per_view: int, max_chunk_bytes: Optional[int]) -> int:
    """How many views (or crops) of ``bytes_per_view`` working memory fit the budget (at least 1; no limit when
    the budget is None)."""
    if max_chunk_bytes is None:
        return 1 << 62
    return max(1, int(max_chunk_bytes) // max(1, int(bytes_per_view)))


@dataclass
class PromptBatch:
    """The images to encode for a batch of views, each carrying its own membership.

    Reference vs interpolated is a flag stored with every image (``is_interpolated``), never inferred from its
    position. ``camera`` indexes the camera list of the call that built the batch (the caller's convention).
    Views dropped by the drop rule (an empty mask, or one smaller than ``PromptConfig.min_mask_pixels`` where
    that applies; docs/method.md#prompts) are listed in the ``dropped_*`` tensors, one entry per dropped view.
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
    """Prompt kind code, :attr:`~nvsmask3d.nvs.prompts.kinds.PromptKindSpec.code` (the kind's position in
    :data:`~nvsmask3d.nvs.prompts.kinds.PROMPT_KINDS`)."""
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
        """Number of dropped views."""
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
        """The same batch on ``device``."""
        names = [f for f in self.__dataclass_fields__]
        return PromptBatch(**{n: getattr(self, n).to(device) for n in names})
