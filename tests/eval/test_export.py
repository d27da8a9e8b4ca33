"""Prediction export: oracle proposals exported in either benchmark format score AP = 1 through ``evaluate_paths``."""

from __future__ import annotations

import json

import numpy as np
import pytest


def _oracle(gt, classes):
    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.eval.classes import get_class_list

    props = proposals_from_ground_truth(gt, evaluated_label_ids=set(get_class_list(classes).eval_ids))
    return props.masks, props.gt_labels, props.scores


def _assert_perfect(result):
    for key in ("AP", "AP50", "AP25"):
        assert result[key] == pytest.approx(1.0), (key, result[key])


def test_replica_ground_truth_round_trips_through_scannet_files(tiny_demo_root, tmp_path):
    from nvsmask3d.data.benchmark_io import read_ids
    from nvsmask3d.eval.score_files import evaluate_paths
    from nvsmask3d.eval.export import export_scannet_predictions

    gt_path = tiny_demo_root / "ground_truth" / "demo.txt"
    gt = read_ids(gt_path)
    masks, labels, scores = _oracle(gt, "replica")
    out = export_scannet_predictions(tmp_path / "pred", "demo", masks, labels, scores, num_points=len(gt))
    assert out == tmp_path / "pred" / "demo.txt"
    lines = out.read_text().splitlines()
    assert len(lines) == masks.shape[0]
    rel, label, conf = lines[0].split()
    assert rel.startswith("pred_mask/demo_") and rel.endswith(".txt")
    assert int(label) == int(labels[0]) and float(conf) == 1.0
    mask0 = np.array((tmp_path / "pred" / rel).read_text().split(), dtype=np.int64)
    assert np.array_equal(mask0.astype(bool), masks[0].numpy())
    _assert_perfect(evaluate_paths(tmp_path / "pred", gt_path, "replica"))


def test_scannetpp_ground_truth_round_trips_through_submission_files(tiny_demo_root, tmp_path):
    from helpers.scannetpp_fixture import write_scannetpp_fixture

    from nvsmask3d.data.benchmark_io import read_ids
    from nvsmask3d.eval.score_files import evaluate_paths
    from nvsmask3d.eval.export import export_scannetpp_predictions

    fx = write_scannetpp_fixture(tiny_demo_root, tmp_path / "spp", render_depth=False)
    gt_path = fx.root / "ground_truth" / f"{fx.scene_id}.txt"
    gt = read_ids(gt_path, fx.num_points)
    masks, labels, scores = _oracle(gt, "scannetpp")
    assert masks.shape[0] == 21
    pred = tmp_path / "pred"
    out = export_scannetpp_predictions(pred, fx.scene_id, masks, labels, scores)
    lines = out.read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == [f"predicted_masks/{fx.scene_id}_{i:03d}.json" for i in range(21)]
    # run-length JSON with 1-based starts
    rle = json.loads((pred / lines[0].split()[0]).read_text())
    assert rle["length"] == fx.num_points
    runs = np.array(rle["counts"].split(), dtype=np.int64).reshape(-1, 2)
    ones = np.concatenate([np.arange(s - 1, s - 1 + n) for s, n in runs])
    assert np.array_equal(ones, np.flatnonzero(masks[0].numpy()))
    _assert_perfect(evaluate_paths(pred, gt_path, "scannetpp"))
    _assert_perfect(evaluate_paths(pred, gt_path, "scannetpp", ignore_paths=fx.root))  # mesh mask applied
    # not vacuous: the same masks with each other's labels score nothing
    wrong = export_scannetpp_predictions(tmp_path / "wrong", fx.scene_id, masks, labels.roll(1), scores)
    assert evaluate_paths(wrong.parent, gt_path, "scannetpp")["AP"] < 0.5


def test_export_replaces_a_previous_export_and_validates(tmp_path):
    from nvsmask3d.eval.export import export_scannet_predictions, export_scannetpp_predictions

    rng = np.random.default_rng(0)
    masks = rng.random((5, 300)) < 0.5
    export_scannet_predictions(tmp_path, "s0", masks, [3, 4, 5, 6, 7], np.linspace(0.1, 0.9, 5))
    export_scannet_predictions(tmp_path, "s1", masks[:1], [3], [0.5])  # another scene is left alone
    export_scannet_predictions(tmp_path, "s0", masks[:2], [3, 4], [0.2, 0.3])
    assert sorted(p.name for p in (tmp_path / "pred_mask").iterdir()) == ["s0_0.txt", "s0_1.txt", "s1_0.txt"]
    assert len((tmp_path / "s0.txt").read_text().splitlines()) == 2

    with pytest.raises(ValueError, match="masks but"):
        export_scannet_predictions(tmp_path, "s0", masks, [1, 2], [0.5, 0.5])
    with pytest.raises(ValueError, match=r"\[M, N\]"):
        export_scannet_predictions(tmp_path, "s0", masks[0], [1], [0.5])
    with pytest.raises(ValueError, match="300 points, the scene has 301"):
        export_scannet_predictions(tmp_path, "s0", masks, [1] * 5, [0.5] * 5, num_points=301)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        export_scannetpp_predictions(tmp_path, "s0", masks[:1], [3], [1.5])
    export_scannet_predictions(tmp_path, "s2", masks[:1], [3], [7.5])  # ScanNet has no such limit
