"""Encoder test doubles: full :class:`~nvsmask3d.features.encoder.EncoderProtocol` implementations whose features
are known exactly, so labels, queries and AP can be checked against the ground truth."""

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
