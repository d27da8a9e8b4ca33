"""The optional filters of a proposals file's masks (:class:`ProposalFilterConfig`), as data: the paper scores every
mask; OpenMask3D and Open-YOLO 3D filter Mask3D's output before labelling (docs/evaluation.md#proposals).
:func:`nvsmask3d.data.proposals.filter_proposals` applies them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class ProposalFilterConfig:
    """Optional proposal filters (all off by default, as in the paper)."""

    score_threshold: Optional[float] = None
    """Drop proposals whose score is below this value."""
    min_points: int = 0
    """Drop proposals with fewer points than this."""
    nms_iou: Optional[float] = None
    """Greedy mask non-maximum suppression: drop a proposal whose point IoU with a higher-scoring kept one exceeds
    this value."""

    @property
    def active(self) -> bool:
        """Whether any filter is on."""
        return self.score_threshold is not None or self.min_points > 0 or self.nms_iou is not None
