"""Top-k view selection: the k best-scoring cameras of every proposal, in time order (paper, "Camera pose visibility
score"; the scores come from :func:`nvsmask3d.nvs.visibility.visibility_scores`). Plain tensor functions."""

from __future__ import annotations

from typing import List, NamedTuple, Optional, Sequence, Union

import torch
from jaxtyping import Bool, Int
from torch import Tensor


class TopKViews(NamedTuple):
    """The chosen reference views per proposal (unpacks as ``views, valid``)."""

    views: Int[Tensor, "m k"]
    """Camera indices, valid ones first in frame order, −1 where there is no (positive-score) view."""
    valid: Bool[Tensor, "m k"]
    """Which entries of ``views`` are real views. A row with no True has no view at all."""

    @property
    def num_views(self) -> Int[Tensor, " m"]:
        """[M] number of valid views per proposal."""
        return self.valid.sum(dim=1)


def top_k_views(
    scores: Int[Tensor, "m c"],
    k: int,
    frame_indices: Optional[Union[Sequence[int], Int[Tensor, " c"]]] = None,
) -> TopKViews:
    """The k highest-scoring cameras of every proposal, in time order.

    Ties in score go to the lower camera index (deterministic). Views with score <= 0 are never chosen: their
    slots are marked invalid with index −1, so a proposal nobody sees has ``valid`` all False. The chosen views
    of each row are sorted by frame index (then, for equal frame indices, by rank), valid ones first.

    Args:
        scores: [M, C] visibility scores.
        k: views per proposal (>= 1); k > C gives the extra slots invalid.
        frame_indices: [C] dataset frame number of every camera (time order); None: the camera index.

    Returns:
        TopKViews(views [M, k] int64, valid [M, k] bool), on the scores' device.
    """
    if scores.ndim != 2:
        raise ValueError(f"scores must be [M, C], got {tuple(scores.shape)}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    m, c = scores.shape
    dev = scores.device
    if frame_indices is None:
        frames = torch.arange(c, device=dev)
    else:
        frames = torch.as_tensor(frame_indices, device=dev).to(torch.long).flatten()
        if frames.shape[0] != c:
            raise ValueError(
                f"frame_indices has {frames.shape[0]} entries for {c} cameras (scores {tuple(scores.shape)})"
            )
    kk = min(k, c)
    # stable descending sort: equal scores keep camera order, so lower indices win ties
    sorted_scores, order = torch.sort(scores, dim=1, descending=True, stable=True)
    top, top_scores = order[:, :kk], sorted_scores[:, :kk]  # [M, kk]
    valid = top_scores > 0
    big = torch.iinfo(torch.long).max
    key = torch.where(valid, frames[top], torch.full_like(top, big))
    key, perm = torch.sort(key, dim=1, stable=True)
    views = torch.gather(top, 1, perm)
    valid = key != big
    views = torch.where(valid, views, torch.full_like(views, -1))
    if kk < k:
        views = torch.cat([views, torch.full((m, k - kk), -1, dtype=torch.long, device=dev)], dim=1)
        valid = torch.cat([valid, torch.zeros((m, k - kk), dtype=torch.bool, device=dev)], dim=1)
    return TopKViews(views, valid)


__all__: List[str] = ["TopKViews", "top_k_views"]
