"""Class-agnostic 3D instance proposals (Mask3D output) over a scene's points.

Accepted files (all in the scene's point order, one row per point):
- OpenYOLO3D form: ``torch.save((masks[N, M], scores[M]))``;
- OpenMask3D form: a float16 numpy array ``[N, M]`` saved with ``torch.save``;
- ``.npy`` (an ``[N, M]`` array) and ``.npz`` (``masks`` ``[N, M]`` and optionally ``scores`` ``[M]``).

Files are read as data only: a ``.pt`` holding pickled Python objects (anything beyond tensors, numpy arrays, numbers
and containers) is refused, never unpickled, and ``.npy``/``.npz`` are read without pickles.

Inside the package proposals are ``[M, N]`` boolean masks (instances × points): row i of the file is point i is
Gaussian i. Filters are off by default, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError, print_warning
from nvsmask3d.data.untrusted import load_torch_file
from nvsmask3d.settings.proposal_filter import ProposalFilterConfig

PLAIN_FORMATS = "pass the masks as a .npy or .npz array, or torch.save only tensors or numpy arrays (masks, scores)"
"""What a proposals file must be, for messages."""


@dataclass
class Proposals:
    """Instance proposals as masks over the scene's points."""

    masks: Tensor
    """[M, N] bool: proposal m contains point n."""
    scores: Tensor
    """[M] float32 class-agnostic confidence (1.0 when the file has none)."""
    source_index: Tensor
    """[M] int64: the proposal's column in the file (stable ids across filters)."""
    source: str = ""
    """Where the proposals came from (a path, or "gt" for oracle proposals)."""
    gt_labels: Optional[Tensor] = None
    """[M] int64 ground-truth label ids, only for oracle proposals made from the ground truth."""

    def __post_init__(self) -> None:
        assert self.masks.ndim == 2 and self.masks.dtype == torch.bool, (self.masks.shape, self.masks.dtype)
        M = self.masks.shape[0]
        assert self.scores.shape == (M,) and self.source_index.shape == (M,), (self.scores.shape, self.source_index.shape)

    @property
    def num_proposals(self) -> int:
        return int(self.masks.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.masks.shape[1])

    def subset(self, keep: Tensor) -> "Proposals":
        """The proposals selected by ``keep`` ([M] bool or indices), in their order."""
        return Proposals(
            masks=self.masks[keep],
            scores=self.scores[keep],
            source_index=self.source_index[keep],
            source=self.source,
            gt_labels=None if self.gt_labels is None else self.gt_labels[keep],
        )


def _to_numpy(obj, path: Path) -> np.ndarray:
    if isinstance(obj, Tensor):
        return obj.detach().cpu().numpy()
    if isinstance(obj, np.ndarray):
        return obj
    raise UserInputError(f"{path}: expected a mask array or tensor, found {type(obj).__name__}")


def _load_raw(path: Path) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """Read a proposals file into (masks [N, M], scores [M] or None)."""
    if not path.is_file():
        raise UserInputError(f"{path}: proposals file not found (expected a .pt, .npy or .npz file of [points, masks])")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            return np.load(path, allow_pickle=False), None
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                if "masks" not in z:
                    raise UserInputError(f"{path}: .npz proposals need a 'masks' array [points, masks]; found {list(z.keys())}")
                return z["masks"], z.get("scores")
        obj = load_torch_file(path, "proposals file", PLAIN_FORMATS, numpy=True)
    except UserInputError:
        raise
    except Exception as err:
        raise UserInputError(f"{path}: could not read proposals ({type(err).__name__}: {err})") from err
    if isinstance(obj, (tuple, list)):
        if len(obj) != 2:
            raise UserInputError(f"{path}: expected (masks, scores), found a sequence of {len(obj)} items")
        masks, scores = _to_numpy(obj[0], path), _to_numpy(obj[1], path)
        return masks, scores
    if isinstance(obj, dict):
        if "masks" not in obj:
            raise UserInputError(f"{path}: a dict of proposals needs a 'masks' entry; found {list(obj.keys())}")
        return _to_numpy(obj["masks"], path), (_to_numpy(obj["scores"], path) if "scores" in obj else None)
    return _to_numpy(obj, path), None


def load_proposals(path: Path, num_points: int) -> Proposals:
    """Read and validate a proposals file for a scene of ``num_points`` points.

    Raises ``UserInputError`` (one line naming the file) for a wrong point count, non-binary values, a matrix with
    no proposals or only empty ones, and scores of the wrong length. Individual empty proposals are dropped with a
    counted notice (they can never be labelled).
    """
    path = Path(path)
    masks, scores = _load_raw(path)
    if masks.ndim != 2:
        raise UserInputError(f"{path}: expected a 2-D [points, masks] matrix, found shape {tuple(masks.shape)}")
    if masks.shape[0] != num_points:
        hint = " (it looks transposed: [masks, points])" if masks.shape[1] == num_points else ""
        raise UserInputError(
            f"{path}: proposals have {masks.shape[0]} rows but the scene has {num_points} points{hint}"
        )
    if masks.shape[1] == 0:
        raise UserInputError(f"{path}: the proposal matrix has no proposals (0 columns)")
    values = masks.astype(np.float32) if masks.dtype != bool else masks
    if masks.dtype != bool and not np.isin(values, (0.0, 1.0)).all():
        bad = values[~np.isin(values, (0.0, 1.0))]
        raise UserInputError(f"{path}: proposal masks must be binary (0/1); found values such as {float(bad[0]):g}")
    bool_masks = torch.from_numpy(np.ascontiguousarray(values.astype(bool).T))  # [M, N]
    M = bool_masks.shape[0]
    if scores is None:
        score_t = torch.ones(M, dtype=torch.float32)
    else:
        scores = np.asarray(scores).reshape(-1)
        if scores.shape[0] != M:
            raise UserInputError(f"{path}: {scores.shape[0]} scores for {M} proposals")
        scores = scores.astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(scores) | (scores < 0))
        if bad.size:
            raise UserInputError(
                f"{path}: proposal scores must be finite and >= 0; proposal {int(bad[0])} has {scores[bad[0]]:g}"
                + (f" ({bad.size} such proposals)" if bad.size > 1 else "")
            )
        score_t = torch.from_numpy(scores.astype(np.float32))
    proposals = Proposals(bool_masks, score_t, torch.arange(M), source=str(path))
    counts = bool_masks.sum(dim=1)
    empty = counts == 0
    if bool(empty.all()):
        raise UserInputError(f"{path}: all {M} proposals are empty (no points)")
    if bool(empty.any()):
        print_warning(f"{path.name}: dropped {int(empty.sum())} of {M} empty proposals (no points)")
        proposals = proposals.subset(~empty)
    return proposals


def mask_iou(masks: Tensor, chunk_points: int = 1 << 18) -> Tensor:
    """Point IoU between all pairs of masks.

    Args:
        masks: [M, N] bool.
        chunk_points: points per chunk of the intersection product (bounds memory to about M × chunk floats).

    Returns:
        [M, M] float32 IoU.
    """
    assert masks.ndim == 2 and masks.dtype == torch.bool, (masks.shape, masks.dtype)
    M, N = masks.shape
    inter = torch.zeros(M, M, dtype=torch.float64, device=masks.device)
    for start in range(0, N, chunk_points):
        block = masks[:, start : start + chunk_points].to(torch.float32)
        inter += (block @ block.T).to(torch.float64)
    sizes = masks.sum(dim=1).to(torch.float64)
    union = sizes[:, None] + sizes[None, :] - inter
    return torch.where(union > 0, inter / union.clamp_min(1), torch.zeros_like(inter)).to(torch.float32)


def filter_proposals(proposals: Proposals, config: ProposalFilterConfig) -> Proposals:
    """Apply the optional filters; reports how many each dropped and never silently drops everything."""
    keep = torch.ones(proposals.num_proposals, dtype=torch.bool)
    reasons = []
    if config.score_threshold is not None:
        drop = proposals.scores < config.score_threshold
        reasons.append((f"score < {config.score_threshold:g}", int((drop & keep).sum())))
        keep &= ~drop
    if config.min_points > 0:
        drop = proposals.masks.sum(dim=1) < config.min_points
        reasons.append((f"fewer than {config.min_points} points", int((drop & keep).sum())))
        keep &= ~drop
    if config.nms_iou is not None and bool(keep.any()):
        idx = torch.nonzero(keep).squeeze(1)
        order = idx[torch.argsort(proposals.scores[idx], descending=True, stable=True)]
        iou = mask_iou(proposals.masks[order])
        suppressed = torch.zeros(len(order), dtype=torch.bool)
        for i in range(len(order)):  # greedy NMS over proposals (M is small), not over points
            if suppressed[i]:
                continue
            suppressed[i + 1 :] |= iou[i, i + 1 :] > config.nms_iou
        reasons.append((f"mask IoU > {config.nms_iou:g} with a better proposal", int(suppressed.sum())))
        keep[order[suppressed]] = False
    dropped = [(why, n) for why, n in reasons if n > 0]
    if dropped:
        summary = ", ".join(f"{n} ({why})" for why, n in dropped)
        CONSOLE.print(f"Proposal filters dropped {summary}; {int(keep.sum())} of {proposals.num_proposals} remain")
    if not bool(keep.any()):
        raise UserInputError(
            f"{proposals.source}: the proposal filters dropped all {proposals.num_proposals} proposals "
            f"({', '.join(f'{n} {why}' for why, n in dropped)}); loosen them"
        )
    return proposals.subset(keep)


def proposals_from_ground_truth(gt_ids: Tensor | np.ndarray, evaluated_label_ids: Optional[set] = None) -> Proposals:
    """Oracle proposals: one mask per ground-truth instance (the upper-bound ablation).

    Args:
        gt_ids: [N] ints, label_id * 1000 + instance (ids < 1000 are not instances).
        evaluated_label_ids: when given, only instances of these classes become proposals.

    Returns:
        Proposals with score 1.0 and ``gt_labels`` set, ordered by instance id.
    """
    ids = torch.as_tensor(np.asarray(gt_ids)).reshape(-1).to(torch.int64)
    unique = torch.unique(ids[ids >= 1000])
    if evaluated_label_ids is not None:
        unique = unique[torch.tensor([int(u) // 1000 in evaluated_label_ids for u in unique.tolist()], dtype=torch.bool)]
    if unique.numel() == 0:
        raise UserInputError("the ground truth has no instances (no id >= 1000) to make oracle proposals from")
    masks = ids[None, :] == unique[:, None]
    return Proposals(
        masks=masks,
        scores=torch.ones(len(unique)),
        source_index=unique.clone(),
        source="gt",
        gt_labels=unique // 1000,
    )
