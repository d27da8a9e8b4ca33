"""Proposal files: every accepted form, validation errors, filters and oracle proposals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nvsmask3d.console import UserInputError
from nvsmask3d.data.proposal_index import ProposalIndex
from nvsmask3d.data.proposals import (
    filter_proposals,
    load_proposals,
    mask_iou,
    proposals_from_ground_truth,
)
from nvsmask3d.settings.proposal_filter import ProposalFilterConfig


def _masks(n: int = 50, m: int = 4, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    masks = rng.random((n, m)) < 0.3
    masks[0] = True  # no empty column
    return masks


@pytest.mark.parametrize("form", ["openyolo3d", "openmask3d", "npy", "npz", "dict"])
def test_every_form_reads_the_same(tmp_path: Path, form: str) -> None:
    masks = _masks()
    scores = np.array([0.9, 0.2, 0.5, 0.7], dtype=np.float32)
    if form == "openyolo3d":
        path = tmp_path / "p.pt"
        torch.save((torch.from_numpy(masks).float(), torch.from_numpy(scores)), path)
    elif form == "openmask3d":
        path = tmp_path / "p.pt"
        torch.save(masks.astype(np.float16), path)
    elif form == "npy":
        path = tmp_path / "p.npy"
        np.save(path, masks.astype(np.uint8))
    elif form == "npz":
        path = tmp_path / "p.npz"
        np.savez(path, masks=masks, scores=scores)
    else:
        path = tmp_path / "p.pt"
        torch.save({"masks": torch.from_numpy(masks), "scores": torch.from_numpy(scores)}, path)
    p = load_proposals(path, num_points=50)
    # read as index lists straight from the [N, M] file array: each proposal's points, ascending
    assert p.index.num_proposals == 4 and p.index.num_points == 50 and p.index.nnz == int(masks.sum())
    for m in range(4):
        assert p.index.members(m).tolist() == np.flatnonzero(masks[:, m]).tolist()
    assert p.sizes.tolist() == masks.sum(0).tolist()
    # and back: the dense masks are the file's columns, and they give the same index lists again
    assert p.masks.shape == (4, 50) and p.masks.dtype == torch.bool
    assert torch.equal(p.masks, torch.from_numpy(masks.T.copy()))
    assert ProposalIndex.from_dense(p.masks).equals(p.index)
    expected_scores = scores if form in ("openyolo3d", "npz", "dict") else np.ones(4, np.float32)
    assert torch.equal(p.scores, torch.from_numpy(expected_scores))
    assert p.source_index.tolist() == [0, 1, 2, 3]


def test_validation_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "p.npy"
    np.save(path, _masks(50, 3))
    with pytest.raises(UserInputError, match="50 rows but the scene has 49 points"):
        load_proposals(path, 49)
    np.save(path, _masks(50, 3).T)
    with pytest.raises(UserInputError, match="transposed"):
        load_proposals(path, 50)
    bad = _masks(50, 3).astype(np.float32)
    bad[3, 1] = 0.5
    np.save(path, bad)
    with pytest.raises(UserInputError, match="binary"):
        load_proposals(path, 50)
    np.save(path, np.zeros((50, 3), dtype=bool))
    with pytest.raises(UserInputError, match="all 3 proposals are empty"):
        load_proposals(path, 50)
    np.save(path, np.zeros((50, 0), dtype=bool))
    with pytest.raises(UserInputError, match="no proposals"):
        load_proposals(path, 50)
    with pytest.raises(UserInputError, match=str(tmp_path / "missing.pt")):
        load_proposals(tmp_path / "missing.pt", 50)


def test_empty_columns_are_dropped_and_ids_kept(tmp_path: Path) -> None:
    masks = _masks(50, 4)
    masks[:, 2] = False
    path = tmp_path / "p.npy"
    np.save(path, masks)
    p = load_proposals(path, 50)
    assert p.source_index.tolist() == [0, 1, 3]


def test_filters_count_and_never_drop_everything() -> None:
    masks = torch.zeros(4, 20, dtype=torch.bool)
    masks[0, :10] = True
    masks[1, :9] = True  # IoU 0.9 with mask 0
    masks[2, 10:12] = True  # 2 points
    masks[3, 12:20] = True
    from nvsmask3d.data.proposals import Proposals

    p = Proposals(masks, torch.tensor([0.5, 0.9, 0.8, 0.1]), torch.arange(4), source="x")
    assert filter_proposals(p, ProposalFilterConfig()).source_index.tolist() == [0, 1, 2, 3]
    assert filter_proposals(p, ProposalFilterConfig(score_threshold=0.3)).source_index.tolist() == [0, 1, 2]
    assert filter_proposals(p, ProposalFilterConfig(min_points=3)).source_index.tolist() == [0, 1, 3]
    # NMS keeps the higher-scoring of the overlapping pair (1), drops 0.
    assert filter_proposals(p, ProposalFilterConfig(nms_iou=0.5)).source_index.tolist() == [1, 2, 3]
    with pytest.raises(UserInputError, match="dropped all 4"):
        filter_proposals(p, ProposalFilterConfig(score_threshold=2.0))


def test_mask_iou_chunked_equals_dense() -> None:
    g = torch.Generator().manual_seed(0)
    masks = torch.rand(6, 1000, generator=g) < 0.4
    dense = mask_iou(masks, chunk_points=1 << 20)
    chunked = mask_iou(masks, chunk_points=7)
    assert torch.allclose(dense, chunked, atol=1e-7)
    m = masks.float()
    inter = m @ m.T
    union = m.sum(1)[:, None] + m.sum(1)[None] - inter
    assert torch.allclose(dense, inter / union, atol=1e-6)


def test_oracle_proposals_from_ground_truth() -> None:
    gt = np.array([0, 3001, 3001, 3002, 0, 7001, 7001, 7001, 12])
    p = proposals_from_ground_truth(gt)
    assert p.source_index.tolist() == [3001, 3002, 7001]
    assert p.gt_labels.tolist() == [3, 3, 7]
    assert p.masks.sum(1).tolist() == [2, 1, 3]
    assert proposals_from_ground_truth(gt, evaluated_label_ids={7}).source_index.tolist() == [7001]
    with pytest.raises(UserInputError):
        proposals_from_ground_truth(np.array([0, 5, 999]))


@pytest.mark.parametrize("seed", range(4))
def test_index_lists_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = [(1, 1), (37, 5), (1000, 60), (513, 3)][seed]
    masks = rng.random((n, m)) < rng.random(m)  # some columns dense, some (nearly) empty
    masks[:, 0] = False  # an empty proposal
    index = ProposalIndex.from_point_major(masks, chunk=7)  # row blocks that split the array unevenly
    dense = torch.from_numpy(masks.T.copy())
    assert index.equals(ProposalIndex.from_dense(dense))
    assert torch.equal(index.to_dense(), dense)
    assert index.equals(ProposalIndex.from_lists([np.flatnonzero(c)[::-1] for c in masks.T], n))  # any order in
    assert index.sizes.tolist() == masks.sum(0).tolist() and index.nnz == int(masks.sum())
    assert index.union().tolist() == np.flatnonzero(masks.any(1)).tolist()
    assert torch.equal(index.row_of, torch.nonzero(dense)[:, 0])
    keep = torch.from_numpy(rng.random(m) < 0.5)
    assert torch.equal(index.subset(keep).to_dense(), dense[keep])
    order = torch.from_numpy(rng.permutation(m))
    assert torch.equal(index.subset(order).to_dense(), dense[order])


def test_proposals_hold_index_lists_and_make_masks_on_demand() -> None:
    from nvsmask3d.data.proposals import Proposals

    masks = torch.from_numpy(_masks(n=20, m=3).T.copy())
    p = Proposals(ProposalIndex.from_dense(masks), torch.ones(3), torch.arange(3))
    assert p._dense is None  # nothing dense until asked
    q = p.subset(torch.tensor([2, 0]))
    assert q._dense is None and torch.equal(q.masks, masks[[2, 0]])
    assert torch.equal(p.masks, masks) and p.num_points == 20 and p.num_proposals == 3
    with pytest.raises(ValueError, match="outside"):
        ProposalIndex.from_lists([[0, 20]], 20)
