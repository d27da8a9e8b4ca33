"""What the evaluation reads from an image/text encoder: :class:`EncoderProtocol` (see docs/method.md#clip).

:class:`nvsmask3d.features.clip.ClipEncoder` implements it with open_clip; test doubles implement it too, so every
reader (the labelling driver, the labels, the viewer) calls these members directly and never probes for them.
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Protocol, Sequence, Tuple, runtime_checkable

from jaxtyping import Float
from torch import Tensor

from nvsmask3d.nvs.prompts import PromptBatch


@runtime_checkable
class EncoderProtocol(Protocol):
    """An encoder of prompt images and texts into one L2-normalised feature space."""

    image_size: Tuple[int, int]
    """(height, width) of the image tower's input; prompts are built at ``image_size[0]`` pixels square."""
    random_weights: bool
    """True when the weights are random (plumbing checks): the features then do not measure CLIP."""

    @property
    def embedding_dim(self) -> int:
        """Dimension D of the (L2-normalised) features."""
        ...

    def cache_key(self) -> Dict[str, Any]:
        """JSON-able identity of the features (model, weights, precision): part of the prompt-feature cache key."""
        ...

    def encode_images(self, images: Float[Tensor, "p 3 s s"]) -> Float[Tensor, "p d"]:
        """L2-normalised float32 features of images in 0..1, channels-first."""
        ...

    def encode_prompts(self, batch: PromptBatch) -> Float[Tensor, "p d"]:
        """[P, D] features of a batch of prompts (one row per image of ``batch``). An image encoder returns
        ``encode_images(batch.images)``; the batch also says which proposal and camera every image shows."""
        ...

    def encode_text(self, texts: Sequence[str], template: Optional[str] = None) -> Float[Tensor, "t d"]:
        """L2-normalised float32 features of texts (``template.format(text)`` when a template is given)."""
        ...
