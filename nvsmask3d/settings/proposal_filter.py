"""The optional filters of a proposals file's masks (:class:`ProposalFilterConfig`), as data: the paper scores every
mask; OpenMask3D and Open-YOLO 3D filter Mask3D's output before labelling (docs/evaluation.md#proposal-filters).
:func:`nvsmask3d.data.proposals.filter_proposals` applies them in one order (:data:`FILTER_ORDER`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

FILTER_ORDER: Tuple[str, ...] = ("dbscan_eps", "min_points", "score_threshold", "nms_iou", "max_count")
"""The order :func:`~nvsmask3d.data.proposals.filter_proposals` applies the filters in (docs/evaluation.md says
why): split first, so every later filter sees the pieces; the per-proposal drops before NMS, so a proposal that is
dropped anyway suppresses none; the count last, so it counts the proposals that are labelled."""

DBSCAN_MIN_SAMPLES = 1
"""DBSCAN's ``min_samples`` in the split (OpenMask3D's ``dbscan_min_points``): 1 makes every point a core point, so
no point is noise and the pieces of a mask cover it exactly."""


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
    max_count: Optional[int] = None
    """Keep at most this many proposals, the highest-scoring (ties: file order), after the other filters."""
    dbscan_eps: Optional[float] = None
    """Split each mask into its spatial clusters: DBSCAN with this radius (scene units) and min_samples 1 over the
    mask's points, each cluster one proposal with the mask's score (OpenMask3D: 0.95)."""

    @property
    def active(self) -> bool:
        """Whether any filter is on."""
        return (self.score_threshold is not None or self.min_points > 0 or self.nms_iou is not None
                or self.max_count is not None or self.dbscan_eps is not None)

    @property
    def needs_points(self) -> bool:
        """Whether the filters read the points' coordinates (the DBSCAN split)."""
        return self.dbscan_eps is not None
