"""The proposal filters against hand-worked cases: NMS, score threshold, at most N by score, minimum points,
OpenMask3D's DBSCAN split, their one order, and the options through the command line into results.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nvsmask3d.console import UserInputError
from nvsmask3d.data.io import write_ply_points
from nvsmask3d.data.proposals import Proposals, filter_proposals, split_by_dbscan
from nvsmask3d.settings.proposal_filter import FILTER_ORDER, ProposalFilterConfig


def _proposals(point_sets, scores, num_points: int) -> Proposals:
    masks = torch.zeros(len(point_sets), num_points, dtype=torch.bool)
    for m, points in enumerate(point_sets):
        masks[m, list(points)] = True
    return Proposals(masks, torch.tensor(scores, dtype=torch.float32), torch.arange(len(point_sets)), source="p.npz")


def _point_sets(p: Proposals):
    return [torch.nonzero(row).flatten().tolist() for row in p.masks]


# Three overlapping masks over 10 points, in the file in the order C, A, B:
#   A = 0..5 (score 0.9), B = 1..6 (0.8), C = 4..9 (0.7)
#   IoU(A, B) = |1..5| / |0..6| = 5/7 ≈ 0.714;  IoU(A, C) = |4,5| / |0..9| = 2/10;  IoU(B, C) = |4..6| / |1..9| = 3/9
C, A, B = range(4, 10), range(0, 6), range(1, 7)
THREE = ([C, A, B], [0.7, 0.9, 0.8], 10)


@pytest.mark.parametrize("iou, kept", [
    (0.8, [0, 1, 2]),  # no pair above 0.8
    (0.5, [0, 1]),  # A keeps; B (0.714 with A) goes; C (0.2 with A) stays
    (0.3, [0, 1]),  # C overlaps B by 0.333 > 0.3, but B was suppressed: a suppressed mask suppresses nothing
    (0.2, [0, 1]),  # IoU(A, C) = 0.2 is not above 0.2: C stays
    (0.1, [1]),  # C goes too (0.2 with A)
])
def test_nms_on_three_overlapping_masks(iou: float, kept) -> None:
    out = filter_proposals(_proposals(*THREE), ProposalFilterConfig(nms_iou=iou))
    assert out.source_index.tolist() == kept  # file order kept: C (id 0), A (id 1)
    assert out.scores.tolist() == pytest.approx([[0.7, 0.9, 0.8][k] for k in kept])


def test_score_threshold_keeps_scores_at_or_above_it() -> None:
    p = _proposals([[0], [1], [2]], [0.03, 0.04, 0.5], 3)
    assert filter_proposals(p, ProposalFilterConfig(score_threshold=0.04)).source_index.tolist() == [1, 2]


def test_max_count_keeps_the_n_best_scores_in_file_order() -> None:
    p = _proposals([[0], [1], [2], [3], [4]], [0.2, 0.9, 0.5, 0.9, 0.1], 5)
    assert filter_proposals(p, ProposalFilterConfig(max_count=3)).source_index.tolist() == [1, 2, 3]
    assert filter_proposals(p, ProposalFilterConfig(max_count=4)).source_index.tolist() == [0, 1, 2, 3]
    assert filter_proposals(p, ProposalFilterConfig(max_count=1)).source_index.tolist() == [1]  # tie: file order
    assert filter_proposals(p, ProposalFilterConfig(max_count=5)).source_index.tolist() == [0, 1, 2, 3, 4]


def test_min_points() -> None:
    p = _proposals([[0, 1], [2, 3, 4], [5]], [0.5, 0.5, 0.5], 6)
    assert filter_proposals(p, ProposalFilterConfig(min_points=2)).source_index.tolist() == [0, 1]
    assert filter_proposals(p, ProposalFilterConfig(min_points=3)).source_index.tolist() == [1]


# Two separated blobs, their points interleaved in the file: blob 1 near the origin (points 0, 2, 5), blob 2 five
# metres away (points 1, 4); point 3 lies in blob 1's space but in no mask 0.
XYZ = np.array([[0, 0, 0], [5, 0, 0], [0.5, 0, 0], [0, 0, 0.2], [5, 0.5, 0], [0, 0.5, 0]], dtype=np.float32)


def test_dbscan_splits_two_separated_blobs_with_the_masks_score() -> None:
    p = _proposals([[0, 1, 2, 4, 5], [3, 5]], [0.7, 0.4], 6)
    out = split_by_dbscan(p, XYZ, eps=0.95)
    # mask 0 becomes its two blobs (new ids after the file's last, 1), in the order of their first points;
    # mask 1 is one cluster (0.54 apart) and keeps its id
    assert _point_sets(out) == [[0, 2, 5], [1, 4], [3, 5]]
    assert out.scores.tolist() == pytest.approx([0.7, 0.7, 0.4])
    assert out.source_index.tolist() == [2, 3, 1]
    assert out.parent_index.tolist() == [0, 0, 1]
    # through filter_proposals, the same
    via = filter_proposals(p, ProposalFilterConfig(dbscan_eps=0.95), torch.from_numpy(XYZ))
    assert _point_sets(via) == [[0, 2, 5], [1, 4], [3, 5]] and via.source_index.tolist() == [2, 3, 1]
    # a smaller radius splits blob 1 too (its points are 0.5 apart), and mask 1 (0.54 apart)
    assert _point_sets(split_by_dbscan(p, XYZ, eps=0.45)) == [[0], [1], [2], [4], [5], [3], [5]]


def test_dbscan_links_chains_and_leaves_no_noise() -> None:
    # min_samples 1: a cluster is the points linked by steps of at most eps, however long the chain
    xyz = np.array([[0, 0, 0], [0.9, 0, 0], [1.8, 0, 0], [2.7, 0, 0], [9, 0, 0]], dtype=np.float32)
    out = split_by_dbscan(_proposals([range(5)], [0.3], 5), xyz, eps=0.95)
    assert _point_sets(out) == [[0, 1, 2, 3], [4]] and out.scores.tolist() == pytest.approx([0.3, 0.3])


def test_the_filters_run_in_their_documented_order() -> None:
    assert FILTER_ORDER == ("dbscan_eps", "min_points", "score_threshold", "nms_iou", "max_count")
    # split before min points: mask 0's pieces are 3 and 2 points, mask 1 has 2 points
    p = _proposals([[0, 1, 2, 4, 5], [3, 5]], [0.7, 0.4], 6)
    out = filter_proposals(p, ProposalFilterConfig(dbscan_eps=0.95, min_points=3), XYZ)
    assert _point_sets(out) == [[0, 2, 5]] and out.source_index.tolist() == [2]
    # min points before NMS: the 2-point mask (0.9) would suppress the 3-point one (IoU 2/3), but it is dropped first
    p = _proposals([[0, 1], [0, 1, 2]], [0.9, 0.5], 3)
    assert filter_proposals(p, ProposalFilterConfig(min_points=3, nms_iou=0.5)).source_index.tolist() == [1]
    # NMS before the count: at most 2 of the survivors of NMS 0.5 (C, A), not the two best scores (A, B)
    out = filter_proposals(_proposals(*THREE), ProposalFilterConfig(nms_iou=0.5, max_count=2))
    assert out.source_index.tolist() == [0, 1]
    # score before the count: the count is over what the threshold kept
    p = _proposals([[0], [1], [2]], [0.9, 0.01, 0.5], 3)
    assert filter_proposals(p, ProposalFilterConfig(score_threshold=0.04, max_count=5)).source_index.tolist() == [0, 2]


def test_dbscan_without_points_is_one_line() -> None:
    with pytest.raises(UserInputError, match="needs the scene's points"):
        filter_proposals(_proposals([[0]], [1.0], 1), ProposalFilterConfig(dbscan_eps=0.95))


def test_scene_proposals_split_on_the_points_file(tmp_path: Path) -> None:
    from nvsmask3d.data.scene_metadata import SceneMetadata
    from nvsmask3d.datasets.registry import fallback_profile
    from nvsmask3d.scene import scene_points_xyz, scene_proposals

    write_ply_points(tmp_path / "points.ply", XYZ, np.full((6, 3), 128, np.uint8))
    masks = np.zeros((6, 2), dtype=bool)  # the file's [points, masks]
    masks[[0, 1, 2, 4, 5], 0] = True
    masks[[3, 5], 1] = True
    np.savez(tmp_path / "p.npz", masks=masks, scores=np.array([0.7, 0.4], np.float32))
    meta = SceneMetadata(dataset="replica", scene_name="s", layout="nice-slam", points_path=tmp_path / "points.ply",
                         points_source="ply", proposals_path=tmp_path / "p.npz", gt_path=None, frame_indices=[],
                         defaults=fallback_profile().defaults)
    out = scene_proposals(meta, 6, filters=ProposalFilterConfig(dbscan_eps=0.95, max_count=2))
    assert _point_sets(out) == [[0, 2, 5], [1, 4]] and out.scores.tolist() == pytest.approx([0.7, 0.7])
    with pytest.raises(UserInputError, match="6 points, the scene has 7"):
        scene_points_xyz(meta, 7)


@pytest.mark.parametrize("flag, value", [("--proposal-max-count", 0), ("--proposal-dbscan-eps", -0.5)])
def test_out_of_range_filters_are_one_line(flag: str, value) -> None:
    from nvsmask3d.settings.ranges import check_option

    with pytest.raises(UserInputError, match=f"{flag} must be in"):
        check_option(flag, value)


def test_a_zero_dbscan_radius_turns_the_protocols_split_off() -> None:
    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.settings.run import resolve_run_settings

    replica = get_profile("replica").defaults
    split = resolve_run_settings(EvalConfig(protocol="openmask3d", sam=False), replica, "replica", True)
    assert (split.proposal_dbscan_eps, split.sources["proposal_dbscan_eps"]) == (0.95, "protocol")
    off = resolve_run_settings(EvalConfig(protocol="openmask3d", sam=False, proposal_dbscan_eps=0.0), replica,
                               "replica", True)
    assert (off.proposal_dbscan_eps, off.sources["proposal_dbscan_eps"]) == (None, "option")
    assert off.proposal_filter.dbscan_eps is None and not off.proposal_filter.active


def test_the_command_line_filters_land_in_results_json() -> None:
    import tyro

    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.eval.labelling import SceneResult
    from nvsmask3d.eval.report import results_report
    from nvsmask3d.scripts.cli import Commands
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.settings.ranges import check_options
    from nvsmask3d.settings.run import resolve_run_settings

    command = tyro.cli(Commands, args=["eval", "--load-config", "run/config.yml", "--proposal-dbscan-eps", "0.95",
                                       "--proposal-min-points", "100", "--proposal-score-min", "0.04",
                                       "--proposal-nms-iou", "0.6", "--proposal-max-count", "150"])
    options = command.settings
    check_options(options)
    profile = get_profile("scannet200")
    settings = resolve_run_settings(options, profile.defaults, profile.name, True)
    result = SceneResult(name="s0", dataset=profile.name, masks=torch.zeros(1, 4, dtype=torch.bool),
                         label_ids=torch.zeros(1, dtype=torch.long), scores=torch.ones(1), num_proposals=1,
                         dropped_no_view=0, gt_ids=None, ignore_path=None, settings=settings)
    report = json.loads(json.dumps(results_report([result], None, options, ClipConfig(device="cpu"), ["s0"], False)))
    expected = {"proposal_dbscan_eps": 0.95, "proposal_min_points": 100, "proposal_score_min": 0.04,
                "proposal_nms_iou": 0.6, "proposal_max_count": 150}
    for record in (report["config"], report["scenes"]["s0"]["settings"]):
        assert {k: record[k] for k in expected} == expected
    assert settings.proposal_filter == ProposalFilterConfig(0.04, 100, 0.6, 150, 0.95)


def test_the_filters_are_part_of_the_feature_and_label_cache_keys() -> None:
    from dataclasses import replace

    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.eval import feature_cache, label_cache
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.settings.run import resolve_run_settings

    profile = get_profile("scannet200")
    base = resolve_run_settings(EvalConfig(), profile.defaults, profile.name, True)
    for field, value in [("proposal_max_count", 150), ("proposal_dbscan_eps", 0.95)]:
        changed = replace(base, **{field: value})
        for excluded in (feature_cache.NOT_FEATURE_FIELDS, label_cache.NOT_LABEL_FIELDS):
            assert field not in excluded
            assert feature_cache.config_key(changed, excluded) != feature_cache.config_key(base, excluded)


def test_dbscan_keeps_an_empty_mask_as_it_is() -> None:
    p = Proposals(torch.tensor([[True, False], [False, False]]), torch.tensor([0.5, 0.2]), torch.arange(2))
    out = split_by_dbscan(p, np.zeros((2, 3), np.float32), eps=0.95)
    assert _point_sets(out) == [[0], []] and out.source_index.tolist() == [0, 1]


def test_the_demo_scene_splits_on_its_mesh_vertices(tiny_demo_scene, capsys) -> None:
    # the Replica layout names its mesh as the points file; at OpenMask3D's 0.95 m every demo mask is one piece
    from nvsmask3d.scene import scene_proposals

    outputs, points, _ = tiny_demo_scene
    meta = outputs.metadata["scene"]
    base = scene_proposals(meta, points.shape[0])
    capsys.readouterr()
    split = scene_proposals(meta, points.shape[0], filters=ProposalFilterConfig(dbscan_eps=0.95, max_count=5))
    assert f"DBSCAN (eps 0.95) split 0 of {base.num_proposals} masks; {base.num_proposals} proposals" in (
        capsys.readouterr().out)
    best = torch.argsort(base.scores, descending=True, stable=True)[:5].sort().values
    assert torch.equal(split.masks, base.masks[best]) and torch.equal(split.source_index, base.source_index[best])
