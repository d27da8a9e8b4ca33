"""Class-agnostic 3D instance proposals (Mask3D output) over a scene's points.

Accepted files (all in the scene's point order, one row per point):
- OpenYOLO3D form: ``torch.save((masks[N, M], scores[M]))``;
- OpenMask3D form: a float16 numpy array ``[N, M]`` saved with ``torch.save``;
- ``.npy`` (an ``[N, M]`` array) and ``.npz`` (``masks`` ``[N, M]`` and optionally ``scores`` ``[M]``).

Files are read as data only: a ``.pt`` holding pickled Python objects (anything beyond tensors, numpy arrays, numbers
and containers) is refused, never unpickled, and ``.npy``/``.npz`` are read without pickles.

Inside the package proposals are index lists (:class:`~nvsmask3d.data.proposal_index.ProposalIndex`, instances ×
points as compressed rows), read from the file's [N, M] array as it lies; ``Proposals.masks`` gives the dense
[M, N] bool form. Row i of the file is point i is Gaussian i. Filters are off by default, as in the paper.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import numpy as np
import torch
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError, print_warning
from nvsmask3d.data.proposal_index import ProposalIndex
from nvsmask3d.data.untrusted import load_torch_file
from nvsmask3d.settings.proposal_filter import ProposalFilterConfig

PLAIN_FORMATS = "pass the masks as a .npy or .npz array, or torch.save only tensors or numpy arrays (masks, scores)"
"""What a proposals file must be, for messages."""


class Proposals:
    """Instance proposals over the scene's points, held as index lists (:class:`ProposalIndex`): their size is the
    total mask size, not proposals × points. ``masks``, the dense [M, N] bool form, is made on first use and kept
    (for the steps that still read masks whole)."""

    index: ProposalIndex
    """The points of every proposal (compressed rows over the N scene points)."""
    scores: Tensor
    """[M] float32 class-agnostic confidence (1.0 when the file has none)."""
    source_index: Tensor
    """[M] int64: the proposal's column in the file (stable ids across filters); a piece of a mask the DBSCAN split
    cut takes a new id after the file's largest (:func:`split_by_dbscan`)."""
    source: str
    """Where the proposals came from (a path, or "gt" for oracle proposals)."""
    gt_labels: Optional[Tensor]
    """[M] int64 ground-truth label ids, only for oracle proposals made from the ground truth."""
    parent_index: Optional[Tensor]
    """[M] int64: the file column each proposal was cut from by the DBSCAN split (None: no split, each proposal is
    its column ``source_index``)."""

    def __init__(self, masks: Union[Tensor, ProposalIndex], scores: Tensor, source_index: Tensor, source: str = "",
                 gt_labels: Optional[Tensor] = None, parent_index: Optional[Tensor] = None) -> None:
        """``masks``: [M, N] bool masks or their index lists."""
        if isinstance(masks, ProposalIndex):
            self.index, self._dense = masks, None
        else:
            assert masks.ndim == 2 and masks.dtype == torch.bool, (masks.shape, masks.dtype)
            self.index, self._dense = ProposalIndex.from_dense(masks), masks
        self.scores, self.source_index, self.source = scores, source_index, source
        self.gt_labels, self.parent_index = gt_labels, parent_index
        M = self.index.num_proposals
        assert self.scores.shape == (M,) and self.source_index.shape == (M,), (self.scores.shape, self.source_index.shape)
        assert self.parent_index is None or self.parent_index.shape == (M,), self.parent_index.shape

    @property
    def masks(self) -> Tensor:
        """[M, N] bool: proposal m contains point n (made from the index lists on first use)."""
        if self._dense is None:
            self._dense = self.index.to_dense()
        return self._dense

    @property
    def num_proposals(self) -> int:
        return self.index.num_proposals

    @property
    def num_points(self) -> int:
        return self.index.num_points

    @property
    def sizes(self) -> Tensor:
        """[M] int64 points per proposal."""
        return self.index.sizes

    def subset(self, keep: Tensor) -> "Proposals":
        """The proposals selected by ``keep`` ([M] bool or indices), in their order."""
        out = Proposals(
            self.index.subset(keep),
            scores=self.scores[keep],
            source_index=self.source_index[keep],
            source=self.source,
            gt_labels=None if self.gt_labels is None else self.gt_labels[keep],
            parent_index=None if self.parent_index is None else self.parent_index[keep],
        )
        if self._dense is not None:  # keep the dense form already made (rather than rebuilding either from the other)
            out._dense = self._dense[keep]
        return out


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
    index = ProposalIndex.from_point_major(values)  # [N, M] read row block by row block: no transposed copy
    M = index.num_proposals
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
    proposals = Proposals(index, score_t, torch.arange(M), source=str(path))
    counts = index.sizes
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


def split_by_dbscan(proposals: Proposals, points: Tensor | np.ndarray, eps: float) -> Proposals:
    """OpenMask3D's split: each mask's points clustered by DBSCAN (radius ``eps``, ``min_samples``
    :data:`~nvsmask3d.settings.proposal_filter.DBSCAN_MIN_SAMPLES`), each cluster one proposal with the mask's score.

    A mask that is one cluster stays as it is, with its id. The pieces of a mask of k >= 2 clusters take new ids
    after the largest id of ``proposals`` (in mask order, then cluster order: a cluster's place is that of its first
    point), and ``parent_index`` names the mask each proposal was cut from.

    Args:
        proposals: M proposals over N points.
        points: [N, 3] coordinates of the points the masks index (the scene's points file).
        eps: DBSCAN's neighbourhood radius, in the points' units.

    Returns:
        M' >= M proposals, each mask's pieces in its place.
    """
    from sklearn.cluster import DBSCAN  # only when splitting: sklearn's import is slow

    from nvsmask3d.settings.proposal_filter import DBSCAN_MIN_SAMPLES

    xyz = points.detach().cpu().numpy() if isinstance(points, Tensor) else np.asarray(points)
    assert xyz.shape == (proposals.num_points, 3), (xyz.shape, proposals.num_points)
    xyz = xyz.astype(np.float64, copy=False)
    index = proposals.index.to("cpu")
    parents = proposals.source_index if proposals.parent_index is None else proposals.parent_index
    next_id = int(proposals.source_index.max()) + 1
    pieces, scores, ids, parent_ids = [], [], [], []
    for m in range(proposals.num_proposals):  # a loop over proposals; DBSCAN does the points
        members = index.members(m).numpy()
        labels = (DBSCAN(eps=eps, min_samples=DBSCAN_MIN_SAMPLES).fit(xyz[members]).labels_ if members.size
                  else np.zeros(0, dtype=np.int64))
        k = max(int(labels.max()) + 1 if labels.size else 1, 1)  # min_samples 1: no noise, labels 0..k-1
        if k == 1:
            pieces.append(members)
            ids.append(int(proposals.source_index[m]))
        else:
            pieces.extend(members[labels == j] for j in range(k))
            ids.extend(range(next_id, next_id + k))
            next_id += k
        scores.extend([float(proposals.scores[m])] * k)
        parent_ids.extend([int(parents[m])] * k)
    return Proposals(
        ProposalIndex.from_lists(pieces, proposals.num_points).to(proposals.index.device),
        scores=torch.tensor(scores, dtype=proposals.scores.dtype),
        source_index=torch.tensor(ids, dtype=torch.int64),
        source=proposals.source,
        parent_index=torch.tensor(parent_ids, dtype=torch.int64),
    )


def filter_proposals(proposals: Proposals, config: ProposalFilterConfig,
                     points: Optional[Tensor | np.ndarray] = None) -> Proposals:
    """Apply the optional filters in the order of :data:`~nvsmask3d.settings.proposal_filter.FILTER_ORDER`: DBSCAN
    split, minimum points, score threshold, NMS, at most N by score. Reports what each did and never silently drops
    everything; the survivors keep their order.

    Args:
        proposals: M proposals over N points.
        config: the filters.
        points: [N, 3] coordinates of the points, needed only by the DBSCAN split.
    """
    if config.dbscan_eps is not None:
        if points is None:
            raise UserInputError(f"{proposals.source}: the DBSCAN split of the proposals needs the scene's points")
        total = proposals.num_proposals
        proposals = split_by_dbscan(proposals, points, config.dbscan_eps)
        split = int((torch.unique(proposals.parent_index, return_counts=True)[1] > 1).sum())
        CONSOLE.print(f"Proposal filters: DBSCAN (eps {config.dbscan_eps:g}) split {split} of {total} masks; "
                      f"{proposals.num_proposals} proposals")
    keep = torch.ones(proposals.num_proposals, dtype=torch.bool)
    reasons = []
    if config.min_points > 0:
        drop = proposals.sizes < config.min_points
        reasons.append((f"fewer than {config.min_points} points", int((drop & keep).sum())))
        keep &= ~drop
    if config.score_threshold is not None:
        drop = proposals.scores < config.score_threshold
        reasons.append((f"score < {config.score_threshold:g}", int((drop & keep).sum())))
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
    if config.max_count is not None and int(keep.sum()) > config.max_count:
        idx = torch.nonzero(keep).squeeze(1)
        order = idx[torch.argsort(proposals.scores[idx], descending=True, stable=True)]
        reasons.append((f"beyond the {config.max_count} best scores", len(order) - config.max_count))
        keep[order[config.max_count :]] = False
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
    # each instance's points, ascending: the instance points sorted by id (stable), cut at the id changes
    points = torch.nonzero(torch.isin(ids, unique)).flatten()
    order = torch.argsort(ids[points], stable=True)
    indptr = torch.zeros(len(unique) + 1, dtype=torch.int64)
    indptr[1:] = torch.cumsum(torch.bincount(torch.searchsorted(unique, ids[points]), minlength=len(unique)), 0)
    return Proposals(
        ProposalIndex(indptr, points[order], int(ids.numel())),
        scores=torch.ones(len(unique)),
        source_index=unique.clone(),
        source="gt",
        gt_labels=unique // 1000,
    )
