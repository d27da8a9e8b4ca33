"""Prediction export: oracle proposals exported in either benchmark format score AP = 1 through ``evaluate_paths``;
the file keeps the predictions' order, which breaks ties of equal confidences as in memory."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nvsmask3d.data.ownership import MARKER


def _oracle(gt, classes):
    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.datasets.registry import get_class_list

    props = proposals_from_ground_truth(gt, evaluated_label_ids=set(get_class_list(classes).eval_ids))
    return props.masks, props.gt_labels, props.scores


def _assert_perfect(result):
    for key in ("AP", "AP50", "AP25"):
        assert result[key] == pytest.approx(1.0), (key, result[key])


def test_replica_ground_truth_round_trips_through_scannet_files(tiny_demo_root, tmp_path):
    from nvsmask3d.data.benchmark_io import read_ids
    from nvsmask3d.eval.export import export_scannet_predictions
    from nvsmask3d.eval.score_files import evaluate_paths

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
    from nvsmask3d.eval.export import export_scannetpp_predictions
    from nvsmask3d.eval.score_files import evaluate_paths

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


@pytest.mark.parametrize("fmt", ["scannet", "scannetpp"])
def test_export_keeps_the_order_that_breaks_confidence_ties(tmp_path, fmt):
    """Confidence 1.0 for every prediction (the paper's protocol). Chairs 20001 on [0, 100) and 20002 on
    [100, 200); P = both chairs (IoU 0.5 with each), Q = the first chair. At 0.25 the file order decides:
    P, Q → P is chair 1's TP, Q a duplicate FP, chair 2 missed: (1/2, 1/2), (1, 0) → AP25 = 3/8;
    Q, P → Q is chair 1's TP, P a duplicate left free becomes chair 2's TP: (2/3, 1), (1, 0) → AP25 = 5/6.
    The exported files score exactly what the in-memory evaluation gives for the same order."""
    from nvsmask3d.data.benchmark_io import read_predictions
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.eval.ap import evaluate_instances
    from nvsmask3d.eval.export import export_scannet_predictions, export_scannetpp_predictions
    from nvsmask3d.eval.score_files import evaluate_paths

    export = export_scannetpp_predictions if fmt == "scannetpp" else export_scannet_predictions
    replica = get_class_list("replica")
    chair = replica.name_to_id["chair"]
    n = 400
    gt = np.zeros(n, np.int64)
    gt[:100], gt[100:200] = chair * 1000 + 1, chair * 1000 + 2
    gt_path = tmp_path / "gt" / "s.txt"
    gt_path.parent.mkdir()
    gt_path.write_text("".join(f"{v}\n" for v in gt))
    p = np.zeros(n, bool)
    p[:200] = True
    q = np.zeros(n, bool)
    q[:100] = True
    for name, masks, ap25 in (("pq", [p, q], 3 / 8), ("qp", [q, p], 5 / 6)):
        out = export(tmp_path / name, "s", np.stack(masks), [chair, chair], [1.0, 1.0])
        assert [ln.split()[2] for ln in out.read_text().splitlines()] == ["1.0", "1.0"]
        back = read_predictions(out, num_points=n)
        assert np.array_equal(back.masks.toarray(), np.stack(masks))  # same order as handed over
        from_files = evaluate_paths(tmp_path / name, gt_path, replica)
        in_memory = evaluate_instances({"s": gt}, {"s": list(zip(masks, [chair, chair], [1.0, 1.0]))}, replica)
        assert from_files["per_class"]["chair"]["AP25"] == pytest.approx(ap25, abs=1e-12)
        assert in_memory["per_class"]["chair"]["AP25"] == pytest.approx(ap25, abs=1e-12)
        assert from_files["AP25"] == in_memory["AP25"] == pytest.approx(ap25, abs=1e-12)


def _tree(folder):
    """Every file under ``folder`` (hidden ones included) by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _two_exports(tmp_path):
    """An export folder with scenes s0 (5 masks) and s1 (1 mask), and the new predictions of s0 (2 masks)."""
    from nvsmask3d.eval.export import export_scannet_predictions

    rng = np.random.default_rng(1)
    masks = rng.random((5, 300)) < 0.5
    export_scannet_predictions(tmp_path, "s0", masks, [3, 4, 5, 6, 7], np.linspace(0.1, 0.9, 5))
    export_scannet_predictions(tmp_path, "s1", masks[:1], [3], [0.5])
    return ~masks[:2], [8, 9], [0.2, 0.3]


def test_full_disk_while_staging_leaves_the_earlier_export_whole(tmp_path, monkeypatch):
    import errno
    import os

    from nvsmask3d.data import benchmark_io
    from nvsmask3d.data.io import DiskFullError, atomic_write_bytes, format_bytes, free_bytes
    from nvsmask3d.eval.export import export_scannet_predictions

    new = _two_exports(tmp_path)
    before = _tree(tmp_path)
    written = []

    def second_write_fails(path, data):
        if written:
            raise DiskFullError(path, len(data), errno.ENOSPC)
        written.append(path)
        atomic_write_bytes(path, data)

    monkeypatch.setattr(benchmark_io, "atomic_write_bytes", second_write_fails)
    with pytest.raises(DiskFullError) as caught:
        export_scannet_predictions(tmp_path, "s0", *new)
    assert written[0].parent.parent.name.startswith(".exporting-s0.")  # staged inside the export folder
    needed = 2 * (2 * 300) + len("pred_mask/s0_0.txt 8 0.2\npred_mask/s0_1.txt 9 0.3\n")
    assert str(caught.value) == (f"{tmp_path}: no space left on the device (needs about {format_bytes(needed)}, "
                                 f"{format_bytes(free_bytes(tmp_path))} free); free some space")
    assert _tree(tmp_path) == before and sorted(os.listdir(tmp_path)) == [MARKER, "pred_mask", "s0.txt", "s1.txt"]


@pytest.mark.parametrize("failing_move", [0, 3, 7, 8])
def test_a_failed_swap_puts_the_earlier_export_back(tmp_path, monkeypatch, failing_move):
    """Moves: old s0.txt aside (0), its 5 masks aside (1-5), 2 new masks in (6, 7), the new s0.txt (8)."""
    import os

    from nvsmask3d.eval import export
    from nvsmask3d.eval.export import export_scannet_predictions

    new = _two_exports(tmp_path)
    before = _tree(tmp_path)
    real_replace, moves, failed = os.replace, [], []

    def replace(src, dst):
        if str(src).endswith(".tmp"):  # a file of the staged export put in place (atomic_open)
            return real_replace(src, dst)
        if len(moves) == failing_move and not failed:  # once: the moves back succeed
            failed.append(src)
            raise OSError(5, "Input/output error")
        moves.append((src, dst))
        real_replace(src, dst)

    monkeypatch.setattr(export.os, "replace", replace)
    with pytest.raises(OSError, match="Input/output error"):
        export_scannet_predictions(tmp_path, "s0", *new)
    monkeypatch.setattr(export.os, "replace", real_replace)
    assert _tree(tmp_path) == before and sorted(os.listdir(tmp_path)) == [MARKER, "pred_mask", "s0.txt", "s1.txt"]
    # The first move takes the old list away, before any mask: no reader pairs it with a new mask.
    assert len(moves) == 2 * failing_move  # each move done was moved back
    assert failing_move == 0 or str(moves[0][0]) == str(tmp_path / "s0.txt")


def test_re_export_swaps_in_whole_and_cleans_a_killed_runs_staging(tmp_path):
    import os

    from helpers.ownership import kill, staging_of_child

    from nvsmask3d.data.benchmark_io import read_predictions
    from nvsmask3d.eval.export import COMMAND, export_scannet_predictions

    new = _two_exports(tmp_path)
    s1_before = {k: v for k, v in _tree(tmp_path).items() if "s1" in k}
    kill(staging_of_child(tmp_path, ".exporting-s0.", "pred_mask/s0_0.txt", COMMAND))  # what a killed export left
    live = staging_of_child(tmp_path, ".exporting-s1.", "pred_mask/s1_0.txt", COMMAND)  # one still exporting
    try:
        building = [p.name for p in tmp_path.iterdir() if p.name.startswith(".exporting-s1.")]
        unmarked = tmp_path / ".exporting-s0.x.abcdefgh"  # named like ours, but nothing says nvsmask3d made it
        unmarked.mkdir()
        export_scannet_predictions(tmp_path, "s0", *new)
        assert sorted(os.listdir(tmp_path)) == sorted([*building, MARKER, unmarked.name, "pred_mask", "s0.txt",
                                                       "s1.txt"])
    finally:
        kill(live)
    assert sorted(os.listdir(tmp_path / "pred_mask")) == ["s0_0.txt", "s0_1.txt", "s1_0.txt"]
    back = read_predictions(tmp_path / "s0.txt", num_points=300)
    assert np.array_equal(back.masks.toarray(), new[0]) and back.labels.tolist() == [8, 9]
    assert {k: v for k, v in _tree(tmp_path).items() if "s1" in k and not k.startswith(building[0])} == s1_before
