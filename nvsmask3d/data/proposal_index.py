"""Proposals as index lists (compressed sparse rows): the points of every proposal, not an [M, N] mask.

A Mask3D proposal holds a few hundred to a few hundred thousand of a scene's millions of points, so the dense
[M, N] bool masks grow with the product of the counts (1000 proposals × 5M points = 5 GB) while the index lists
grow with the total mask size. Every cost that follows them (visibility: total mask size × cameras) is then linear
in the scene.

``ProposalIndex(indptr, indices, num_points)``: proposal m holds the points ``indices[indptr[m]:indptr[m + 1]]``,
ascending and distinct. ``indptr`` is [M + 1] int64 starting at 0, ``indices`` [nnz] int64. Plain tensors, any
device, no nerfstudio.

    index = ProposalIndex.from_dense(masks)                  # [M, N] bool -> index lists
    index = ProposalIndex.from_point_major(file_array)       # a proposals file's [N, M] array, read as it lies
    index.sizes, index.row_of, index.union(), index.to_dense()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple, Union

import numpy as np
import torch
from jaxtyping import Bool, Int
from torch import Tensor

POINT_MAJOR_CHUNK = 1 << 16
"""Rows of an [N, M] array read per step by :meth:`ProposalIndex.from_point_major` (bounds its temporaries)."""


@dataclass(frozen=True)
class ProposalIndex:
    """M proposals over N points as index lists (see the module docstring)."""

    indptr: Int[Tensor, " m_plus_1"]
    """[M + 1] int64: proposal m's points are ``indices[indptr[m]:indptr[m + 1]]``; ``indptr[0] == 0``."""
    indices: Int[Tensor, " nnz"]
    """[nnz] int64 point indices, ascending within each proposal, each in [0, N)."""
    num_points: int
    """N, the scene's points (the masks' width)."""

    def __post_init__(self) -> None:
        assert self.indptr.ndim == 1 and self.indptr.numel() >= 1, tuple(self.indptr.shape)
        assert self.indices.ndim == 1, tuple(self.indices.shape)
        assert self.indptr.dtype == torch.int64 and self.indices.dtype == torch.int64, (self.indptr.dtype,
                                                                                        self.indices.dtype)

    # -- construction ------------------------------------------------------------------------------------------

    @classmethod
    def from_dense(cls, masks: Bool[Tensor, "m n"]) -> "ProposalIndex":
        """Index lists of [M, N] bool masks (on their device)."""
        if masks.ndim != 2 or masks.dtype != torch.bool:
            raise ValueError(f"masks must be [M, N] bool, got {tuple(masks.shape)} {masks.dtype}")
        m, n = masks.shape
        rows, cols = torch.nonzero(masks, as_tuple=True)  # row-major: sorted by proposal, then point
        return cls(_indptr_of(rows, m), cols, int(n))

    @classmethod
    def from_point_major(cls, array: np.ndarray, chunk: int = POINT_MAJOR_CHUNK) -> "ProposalIndex":
        """Index lists of a proposals file's [N, M] array (nonzero = member), read row block by row block as it lies
        in memory: no transposed copy of the whole array (a strided copy of 1M × 100 values takes seconds)."""
        if array.ndim != 2:
            raise ValueError(f"expected an [N, M] array, got shape {tuple(array.shape)}")
        n, m = array.shape
        table = torch.from_numpy(np.ascontiguousarray(array))  # no copy for a C-ordered array
        points: List[Tensor] = []
        props: List[Tensor] = []
        for lo in range(0, n, chunk):  # torch's nonzero runs on every core (numpy's on one)
            pairs = torch.nonzero(table[lo : lo + chunk])  # sorted by point, then proposal
            points.append(pairs[:, 0] + lo)
            props.append(pairs[:, 1])
        point = torch.cat(points).numpy() if points else np.zeros(0, np.int64)
        prop = torch.cat(props).numpy() if props else np.zeros(0, np.int64)
        # by proposal, points ascending within one: a stable sort on the narrowest integer (numpy's radix sort
        # for 16-bit keys)
        key = prop.astype(np.int16 if m <= np.iinfo(np.int16).max else np.int32)
        order = np.argsort(key, kind="stable")
        rows = torch.from_numpy(prop[order])
        return cls(_indptr_of(rows, m), torch.from_numpy(point[order]), int(n))

    @classmethod
    def from_lists(cls, lists: List[Union[Tensor, np.ndarray, List[int]]], num_points: int) -> "ProposalIndex":
        """Index lists from one list of point indices per proposal (sorted and made distinct here)."""
        parts = [torch.unique((x.cpu() if isinstance(x, Tensor) else torch.from_numpy(np.ascontiguousarray(x)))
                              .to(torch.int64)) for x in lists]
        for i, p in enumerate(parts):
            if p.numel() and (int(p[0]) < 0 or int(p[-1]) >= num_points):
                raise ValueError(f"proposal {i} has point indices outside [0, {num_points})")
        sizes = torch.tensor([p.numel() for p in parts], dtype=torch.int64)
        indptr = torch.zeros(len(parts) + 1, dtype=torch.int64)
        indptr[1:] = torch.cumsum(sizes, 0)
        indices = torch.cat(parts) if parts else torch.zeros(0, dtype=torch.int64)
        return cls(indptr, indices, int(num_points))

    # -- what it holds -----------------------------------------------------------------------------------------

    @property
    def num_proposals(self) -> int:
        return int(self.indptr.numel()) - 1

    @property
    def nnz(self) -> int:
        """The total mask size: (proposal, point) pairs."""
        return int(self.indices.numel())

    @property
    def device(self) -> torch.device:
        return self.indices.device

    @property
    def sizes(self) -> Int[Tensor, " m"]:
        """[M] points per proposal."""
        return self.indptr[1:] - self.indptr[:-1]

    @property
    def row_of(self) -> Int[Tensor, " nnz"]:
        """[nnz] the proposal of every (proposal, point) pair (``indices``' rows)."""
        return torch.repeat_interleave(torch.arange(self.num_proposals, device=self.device), self.sizes)

    def members(self, m: int) -> Int[Tensor, " k"]:
        """Proposal m's point indices, ascending."""
        return self.indices[int(self.indptr[m]) : int(self.indptr[m + 1])]

    def union(self) -> Int[Tensor, " u"]:
        """[U] the points that belong to any proposal, ascending."""
        return self.union_positions()[0]

    def union_positions(self) -> Tuple[Tensor, Tensor]:
        """([U] the union, ascending; [nnz] every pair's place in it), through an [N] table (linear in N + nnz;
        a sort of the pairs is not)."""
        member = torch.zeros(self.num_points, dtype=torch.bool, device=self.device)
        member[self.indices] = True
        return member.nonzero().flatten(), (torch.cumsum(member, 0) - 1)[self.indices]

    def to(self, device: Union[str, torch.device]) -> "ProposalIndex":
        return ProposalIndex(self.indptr.to(device), self.indices.to(device), self.num_points)

    def to_dense(self, device: Union[str, torch.device, None] = None) -> Bool[Tensor, "m n"]:
        """[M, N] bool masks."""
        dev = self.device if device is None else torch.device(device)
        out = torch.zeros((self.num_proposals, self.num_points), dtype=torch.bool, device=dev)
        out.view(-1)[(self.row_of * self.num_points + self.indices).to(dev)] = True
        return out

    def subset(self, keep: Tensor) -> "ProposalIndex":
        """The proposals selected by ``keep`` ([M] bool or indices), in that order."""
        rows = torch.arange(self.num_proposals)[keep.cpu()] if keep.dtype == torch.bool else keep.cpu().long()
        lo, hi = self.indptr[:-1].cpu()[rows], self.indptr[1:].cpu()[rows]
        sizes = hi - lo
        indptr = torch.zeros(rows.numel() + 1, dtype=torch.int64)
        indptr[1:] = torch.cumsum(sizes, 0)
        # every kept pair's place in ``indices``: its proposal's start plus its rank inside it
        start = torch.repeat_interleave(lo, sizes)
        rank = torch.arange(int(indptr[-1])) - torch.repeat_interleave(indptr[:-1], sizes)
        take = (start + rank).to(self.device)
        return ProposalIndex(indptr.to(self.device), self.indices[take], self.num_points)

    def equals(self, other: "ProposalIndex") -> bool:
        """Whether both hold the same proposals over the same number of points."""
        return (self.num_points == other.num_points and torch.equal(self.indptr.cpu(), other.indptr.cpu())
                and torch.equal(self.indices.cpu(), other.indices.cpu()))


def _indptr_of(rows: Tensor, m: int) -> Tensor:
    """[M + 1] row pointers of pairs sorted by row."""
    indptr = torch.zeros(m + 1, dtype=torch.int64, device=rows.device)
    indptr[1:] = torch.cumsum(torch.bincount(rows, minlength=m), 0)
    return indptr


ProposalMasks = Union[Bool[Tensor, "m n"], ProposalIndex]
"""What the visibility takes: dense [M, N] bool masks or their index lists."""


def as_index(masks: ProposalMasks) -> ProposalIndex:
    """The index lists of ``masks`` (made from dense masks, once, when given those)."""
    return masks if isinstance(masks, ProposalIndex) else ProposalIndex.from_dense(masks)


__all__ = ["POINT_MAJOR_CHUNK", "ProposalIndex", "ProposalMasks", "as_index"]
