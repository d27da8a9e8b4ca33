"""The predictions the AP evaluation scores (:mod:`nvsmask3d.eval.ap`): :class:`ScenePredictions`, one scene's masks
(as bool CSR), label ids and confidences, built from dense masks, sparse masks or a list."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple, Union

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class ScenePredictions:
    """Instance predictions of one scene: ``masks`` [M, N] (dense or scipy-sparse; stored as CSR bool),
    ``labels`` [M] label ids, ``scores`` [M] confidences (finite)."""

    masks: sp.csr_matrix
    labels: np.ndarray
    scores: np.ndarray

    def __post_init__(self) -> None:
        masks = self.masks
        if sp.issparse(masks):
            masks = sp.csr_matrix(masks).astype(bool)
        else:
            masks = np.asarray(masks)
            if masks.ndim != 2:
                raise ValueError(f"prediction masks must be [M, N], got shape {masks.shape}")
            masks = dense_to_csr(masks)
        masks.eliminate_zeros()
        labels = np.asarray(self.labels).reshape(-1)
        if labels.size and not np.all(np.equal(np.mod(labels, 1), 0)):
            raise ValueError("prediction label ids must be integers")
        labels = labels.astype(np.int64)
        scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if not (masks.shape[0] == labels.shape[0] == scores.shape[0]):
            raise ValueError(
                f"{masks.shape[0]} prediction masks but {labels.shape[0]} labels and {scores.shape[0]} scores"
            )
        if not np.all(np.isfinite(scores)):
            raise ValueError("prediction confidences must be finite")
        object.__setattr__(self, "masks", masks)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "scores", scores)

    def __len__(self) -> int:
        return int(self.masks.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.masks.shape[1])

    @classmethod
    def empty(cls, num_points: int) -> "ScenePredictions":
        return cls(sp.csr_matrix((0, int(num_points)), dtype=bool), np.zeros(0, np.int64), np.zeros(0))

    @classmethod
    def from_list(cls, items: Sequence[Tuple[np.ndarray, int, float]], num_points: int) -> "ScenePredictions":
        """From ``[(mask [N], label_id, confidence), ...]``."""
        if len(items) == 0:
            return cls.empty(num_points)
        rows = []
        for mask, _, _ in items:
            m = (
                sp.csr_matrix(mask).reshape(1, -1)
                if sp.issparse(mask)
                else sp.csr_matrix(np.asarray(mask).reshape(1, -1) != 0)
            )
            if m.shape[1] != num_points:
                raise ValueError(f"a prediction mask has {m.shape[1]} points, the ground truth {num_points}")
            rows.append(m.astype(bool))
        return cls(sp.vstack(rows, format="csr"), [it[1] for it in items], [it[2] for it in items])


PredictionsLike = Union[ScenePredictions, Sequence[Tuple[np.ndarray, int, float]]]


def dense_to_csr(masks: np.ndarray) -> sp.csr_matrix:
    """[M, N] dense masks (any dtype, ``!= 0`` is True) as a bool CSR matrix, built from the flat indices of the
    non-zero entries (row-major, so already in CSR order) instead of scipy's dense-to-COO-to-CSR conversion."""
    masks = np.asarray(masks)
    nonzero = masks if masks.dtype == np.bool_ else masks != 0
    M, N = nonzero.shape
    counts = np.count_nonzero(nonzero, axis=1) if M else np.zeros(0, np.int64)
    flat = np.flatnonzero(nonzero)
    if N > 0:
        np.mod(flat, N, out=flat)
    indptr = np.zeros(M + 1, np.int64)
    np.cumsum(counts, out=indptr[1:])
    return sp.csr_matrix((np.ones(flat.size, bool), flat, indptr), shape=(M, N))


def as_predictions(predictions: Optional[PredictionsLike], num_points: int) -> ScenePredictions:
    """``ScenePredictions`` from itself, a list of ``(mask, label_id, confidence)`` or ``None`` (no predictions)."""
    if predictions is None:
        return ScenePredictions.empty(num_points)
    if isinstance(predictions, ScenePredictions):
        preds = predictions
    else:
        preds = ScenePredictions.from_list(list(predictions), num_points)
    if preds.num_points != num_points:
        raise ValueError(f"prediction masks have {preds.num_points} points, the ground truth {num_points}")
    return preds
