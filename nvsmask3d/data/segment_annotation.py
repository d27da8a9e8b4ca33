"""Segment annotations (``segments.json``, ``segments_anno.json``): the readers ScanNet's and ScanNet++'s ground-truth
converters share (:mod:`nvsmask3d.datasets.scannet.scannet_gt`, :mod:`nvsmask3d.datasets.scannetpp.scannetpp_gt`).

Ground truth is one integer per point (mesh vertex, file order): ``label_id * 1000 + instance``; 0 (and any id below
1000) is not an instance. The text files (GT ids, ignore masks) are read and written by
:mod:`nvsmask3d.data.benchmark_io`; what is dataset specific (label spaces, the toolkits' rules) lives with each
dataset in :mod:`nvsmask3d.datasets`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Union

import numpy as np

from nvsmask3d.console import UserInputError
from nvsmask3d.data.io import read_json

PathLike = Union[str, Path]


@dataclass
class SegGroup:
    """One entry of ``segments_anno.json``'s ``segGroups``."""

    label: str
    segments: np.ndarray
    """[S] int64 segment ids (values of ``segments.json``'s ``segIndices``)."""
    object_id: Optional[int] = None


def read_segments_json(path: PathLike, num_points: Optional[int] = None) -> np.ndarray:
    """``scans/segments.json`` → [N] int64 segment id per mesh vertex (``{"segIndices": [...]}``)."""
    path = Path(path)
    data = read_json(path, "segments file")
    if not isinstance(data, dict) or "segIndices" not in data:
        raise UserInputError(f"{path}: expected a JSON object with 'segIndices' (one segment id per mesh vertex)")
    try:
        seg = np.asarray(data["segIndices"], dtype=np.int64).reshape(-1)
    except (TypeError, ValueError):
        raise UserInputError(f"{path}: 'segIndices' must be a list of integers") from None
    if num_points is not None and seg.shape[0] != num_points:
        raise UserInputError(f"{path}: {seg.shape[0]} segIndices, expected {num_points} (one per mesh vertex)")
    if seg.size and seg.min() < 0:
        raise UserInputError(f"{path}: segment ids must be >= 0 (found {seg.min()})")
    return seg


def read_segments_anno_json(path: PathLike) -> List[SegGroup]:
    """``scans/segments_anno.json`` → its ``segGroups`` in file order (``label``, ``segments``, ``objectId``)."""
    path = Path(path)
    data = read_json(path, "segment annotation file")
    groups = data.get("segGroups") if isinstance(data, dict) else None
    if not isinstance(groups, list):
        raise UserInputError(f"{path}: expected a JSON object with a 'segGroups' list")
    out: List[SegGroup] = []
    for k, group in enumerate(groups):
        if not isinstance(group, dict) or "label" not in group or "segments" not in group:
            raise UserInputError(f"{path}: segGroups[{k}] needs 'label' and 'segments'")
        try:
            segments = np.asarray(group["segments"], dtype=np.int64).reshape(-1)
        except (TypeError, ValueError):
            raise UserInputError(f"{path}: segGroups[{k}].segments must be a list of integers") from None
        object_id = group.get("objectId", group.get("id"))
        out.append(SegGroup(str(group["label"]), segments, None if object_id is None else int(object_id)))
    return out
