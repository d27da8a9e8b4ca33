"""Encoder doubles: full :class:`~nvsmask3d.features.encoder.EncoderProtocol` implementations whose features are
known exactly, so labels, queries and AP can be checked against the ground truth without CLIP weights.

They live in the package (not only under ``tests/``) because ``benchmarks/protocol.py`` measures the evaluation
protocol with them (docs/method.md#evaluation-protocol): a benchmark must not import the test tree.
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Sequence

import torch

from nvsmask3d.data.classes import ClassList
from nvsmask3d.nvs.prompts import PromptBatch


class ClassTextDouble:
    """An encoder whose image features are the text feature of the proposal's ground-truth class.

    Text features are one-hot over the class list, so labels are exact when the chain masks → prompts → fusion →
    labels → AP keeps every proposal attached to its own features.
    """

    random_weights = False

    def __init__(self, class_names: Sequence[str], proposal_labels: torch.Tensor, class_list: ClassList) -> None:
        self.names = list(class_names)
        self.embedding_dim = len(self.names)
        self.image_size = (32, 32)
        self.proposal_labels = proposal_labels
        self.class_list = class_list

    def cache_key(self) -> Dict[str, Any]:
        return {"type": type(self).__name__}

    def encode_text(self, texts: Sequence[str], template: Optional[str] = None) -> torch.Tensor:
        # Class names are one-hot; any other text (the query negatives) is the uniform direction.
        uniform = torch.full((self.embedding_dim,), self.embedding_dim**-0.5)
        eye = torch.eye(self.embedding_dim)
        return torch.stack([eye[self.names.index(t)] if t in self.names else uniform for t in texts])

    def encode_images(self, images: torch.Tensor) -> torch.Tensor:  # pragma: no cover - encode_prompts is used
        raise AssertionError("the evaluation must pass the prompt batch")

    def encode_prompts(self, batch: PromptBatch) -> torch.Tensor:
        labels = self.proposal_labels[batch.instance.cpu()]
        rows = [self.names.index(self.class_list.id_to_name[int(label)]) for label in labels]
        return torch.eye(self.embedding_dim)[rows]


class PixelOracle(ClassTextDouble):
    """The proposal's given class, plus a fixed random projection of the prompt's pixels: labels are mostly right
    (so AP is far from 0 and 1) and every feature depends on the prompt images, so the views and prompts that the
    protocol keeps change the labels and scores.

    The feature of a prompt is onehot(class) + ``weight`` · normalize(pixels @ P), with P [pixels, D] drawn from a
    generator seeded with ``seed`` (deterministic across runs and machines for the same prompt images).
    """

    def __init__(
        self,
        class_names: Sequence[str],
        proposal_labels: torch.Tensor,
        class_list: ClassList,
        pixels: int,
        weight: float = 0.5,
        seed: int = 0,
    ) -> None:
        super().__init__(class_names, proposal_labels, class_list)
        g = torch.Generator().manual_seed(seed)
        self.projection = torch.randn(pixels, self.embedding_dim, generator=g, dtype=torch.float64)
        self.weight = weight

    def encode_prompts(self, batch: PromptBatch) -> torch.Tensor:
        base = super().encode_prompts(batch).double()
        pix = batch.images.flatten(1).double().cpu() @ self.projection
        return (base + self.weight * torch.nn.functional.normalize(pix, dim=1)).float()


def majority_labels(masks: torch.Tensor, gt_ids: torch.Tensor, class_list: ClassList) -> torch.Tensor:
    """[M] the majority ground-truth class of each proposal ([M, N] bool masks, [N] label_id·1000 + instance);
    a majority outside the evaluated classes becomes the first evaluated class (a wrong label)."""
    labels = gt_ids // 1000
    majority = torch.stack([torch.bincount(labels[m], minlength=int(labels.max()) + 1).argmax() for m in masks])
    fallback = torch.tensor(class_list.eval_ids[0])
    return torch.where(torch.isin(majority, torch.tensor(class_list.eval_ids)), majority, fallback)
