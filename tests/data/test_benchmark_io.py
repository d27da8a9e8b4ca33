from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nvsmask3d.console import UserInputError
from nvsmask3d.data.benchmark_io import (
    read_ids,
    read_ignore,
    read_mask_txt,
    read_predictions,
    rle_decode,
    rle_encode,
    write_ids,
    write_mask_txt,
    write_predictions,
)
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.ap import ScenePredictions, evaluate_instances
from nvsmask3d.eval.score_files import evaluate_paths

N = 500
REPLICA = get_class_list("replica")
CHAIR, TABLE = REPLICA.name_to_id["chair"], REPLICA.name_to_id["table"]


def random_predictions(rng: np.random.Generator, m: int = 7, n: int = N):
    masks = rng.random((m, n)) < rng.uniform(0.05, 0.6, size=(m, 1))
    masks[0] = False
    if m > 1:
        masks[1] = True
    labels = rng.choice(REPLICA.ids, size=m)
    scores = np.r_[0.1 + 0.2, 1e-7, rng.random(max(m - 2, 0))][:m]
    return ScenePredictions(masks, labels, scores)


def assert_same(a: ScenePredictions, b: ScenePredictions):
    np.testing.assert_array_equal(a.masks.toarray(), b.masks.toarray())
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.scores, b.scores)  # exact: confidences are written with repr


@pytest.mark.parametrize("fmt", ["scannet", "scannetpp"])
def test_prediction_round_trip(tmp_path: Path, fmt: str):
    preds = random_predictions(np.random.default_rng(0))
    path = write_predictions(tmp_path, "scene0000_00", preds, fmt=fmt)
    assert path == tmp_path / "scene0000_00.txt"
    first = path.read_text().splitlines()[0].split()
    if fmt == "scannet":
        assert first[0] == "pred_mask/scene0000_00_0.txt"
        assert (tmp_path / "pred_mask/scene0000_00_0.txt").read_text() == "0\n" * N
    else:
        assert first[0] == "predicted_masks/scene0000_00_000.json"
        assert json.loads((tmp_path / first[0]).read_text()) == {"length": N, "counts": ""}
    assert_same(read_predictions(path, num_points=N), preds)
    assert_same(read_predictions(path), preds)


def test_list_input_and_empty_scene(tmp_path: Path):
    m = np.zeros(N, bool)
    m[3:9] = True
    path = write_predictions(tmp_path, "a", [(m, CHAIR, 0.5)])
    back = read_predictions(path, num_points=N)
    assert back.masks.toarray()[0].tolist() == m.tolist() and back.labels.tolist() == [CHAIR]
    empty = write_predictions(tmp_path, "b", ScenePredictions.empty(N))
    assert empty.read_text() == "" and len(read_predictions(empty, num_points=N)) == 0


def test_ids_and_masks_round_trip(tmp_path: Path):
    ids = np.array([0, 20001, 20001, 80003, -100, 7])
    assert read_ids(write_ids(tmp_path / "gt.txt", ids)).tolist() == ids.tolist()
    mask = np.random.default_rng(1).random(N) < 0.5
    assert read_mask_txt(write_mask_txt(tmp_path / "m.txt", mask), N).tolist() == mask.tolist()
    # general (slow) parser: CRLF, no trailing newline, padding
    (tmp_path / "crlf.txt").write_bytes(b"1\r\n0\r\n 1")
    assert read_mask_txt(tmp_path / "crlf.txt", 3).tolist() == [True, False, True]
    (tmp_path / "ign.txt").write_text("4\n1\n")
    assert np.flatnonzero(read_ignore(tmp_path / "ign.txt", 6)).tolist() == [1, 4]


@pytest.mark.parametrize("n", [0, 1, 2, 7, 1000])
def test_rle_round_trip(n: int):
    rng = np.random.default_rng(n)
    cases = [np.zeros(n, bool), np.ones(n, bool), np.arange(n) % 2 == 0, np.arange(n) % 2 == 1]
    cases += [rng.random(n) < p for p in (0.01, 0.3, 0.5, 0.9)]
    for mask in cases:
        rle = rle_encode(mask)
        assert rle["length"] == n
        assert rle_decode(json.loads(json.dumps(rle))).tolist() == mask.tolist()
    assert rle_encode(np.ones(n, bool))["counts"] == (f"1 {n}" if n else "")


def test_rle_known_encoding():
    assert rle_encode(np.array([0, 1, 1, 0, 1]))["counts"] == "2 2 5 1"  # 1-based starts, run lengths
    assert rle_decode({"length": 5, "counts": "2 2 5 1"}).tolist() == [False, True, True, False, True]
    assert rle_decode({"length": 5, "counts": [1, 1]}).tolist() == [True, False, False, False, False]
    for bad in (
        {"length": 5, "counts": "0 2"},
        {"length": 5, "counts": "4 3"},
        {"length": 5, "counts": "1"},
        {"length": 5, "counts": "3 2 1 1"},
        {"counts": "1 1"},
        {"length": 5, "counts": "1 x"},
    ):
        with pytest.raises(UserInputError):
            rle_decode(bad)


def one_line_error(excinfo, *needles: str):
    msg = str(excinfo.value)
    assert "\n" not in msg
    for needle in needles:
        assert needle in msg, msg


def test_reader_validation(tmp_path: Path):
    m = np.zeros(N, bool)
    m[:150] = True
    path = write_predictions(tmp_path, "s", [(m, CHAIR, 0.5)])
    with pytest.raises(UserInputError) as e:
        read_predictions(tmp_path / "missing.txt")
    one_line_error(e, "missing.txt")
    with pytest.raises(UserInputError) as e:
        read_predictions(path, num_points=N + 1)
    one_line_error(e, "s_0.txt", str(N + 1))
    mask_file = tmp_path / "pred_mask" / "s_0.txt"
    mask_file.write_text("0\n2\n" * (N // 2))
    with pytest.raises(UserInputError) as e:
        read_predictions(path, num_points=N)
    one_line_error(e, "s_0.txt", "0 or 1")
    mask_file.unlink()
    with pytest.raises(UserInputError) as e:
        read_predictions(path, num_points=N)
    one_line_error(e, "s.txt", "not found")
    for line, needle in [
        ("pred_mask/s_0.txt 20", "expected"),
        ("/abs/m.txt 20 0.5", "relative"),
        ("../m.txt 20 0.5", "outside"),
        ("pred_mask/s_0.txt chair 0.5", "numbers"),
        ("pred_mask/s_0.txt 20.5 0.5", "integer"),
        ("pred_mask/s_0.txt 20 nan", "finite"),
    ]:
        path.write_text(line + "\n")
        with pytest.raises(UserInputError) as e:
            read_predictions(path, num_points=N)
        one_line_error(e, "s.txt:1", needle)
    (tmp_path / "predicted_masks").mkdir()
    (tmp_path / "predicted_masks" / "s_000.json").write_text("{not json")
    path.write_text("predicted_masks/s_000.json 20 0.5\n")
    with pytest.raises(UserInputError) as e:
        read_predictions(path, num_points=N)
    one_line_error(e, "s_000.json")
    (tmp_path / "predicted_masks" / "s_000.json").write_text(json.dumps({"length": N - 1, "counts": ""}))
    with pytest.raises(UserInputError) as e:
        read_predictions(path, num_points=N)
    one_line_error(e, "s_000.json", str(N - 1))
    (tmp_path / "gt.txt").write_text("1\nx\n")
    with pytest.raises(UserInputError) as e:
        read_ids(tmp_path / "gt.txt")
    one_line_error(e, "gt.txt:2")
    (tmp_path / "ign.txt").write_text(f"{N}\n")
    with pytest.raises(UserInputError) as e:
        read_ignore(tmp_path / "ign.txt", N)
    one_line_error(e, "ign.txt:1", "out of range")


def make_gt(offset: int = 0) -> np.ndarray:
    gt = np.zeros(N, np.int64)
    gt[offset : offset + 150] = CHAIR * 1000 + 1
    gt[200:350] = TABLE * 1000 + 2
    return gt


def span(a, b):
    m = np.zeros(N, bool)
    m[a:b] = True
    return m


def test_evaluate_paths_matches_in_memory(tmp_path: Path):
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    gts = {"a": make_gt(0), "b": make_gt(20), "c": make_gt(40)}
    for s, g in gts.items():
        write_ids(gt_dir / f"{s}.txt", g)
    preds = {
        "a": [(span(0, 150), CHAIR, 0.9), (span(200, 350), TABLE, 0.8), (span(350, 480), CHAIR, 0.95)],
        "b": [(span(0, 150), CHAIR, 0.7), (span(200, 340), TABLE, 0.6)],
    }
    write_predictions(pred_dir, "a", preds["a"], fmt="scannet")
    write_predictions(pred_dir, "b", preds["b"], fmt="scannetpp")  # formats are told per line
    (pred_dir / "semantic_instance_evaluation.txt").write_text("the official script's output, not a scene\n")
    from_files = evaluate_paths(pred_dir, gt_dir, "replica")
    in_memory = evaluate_instances(gts, preds, REPLICA)
    assert json.dumps(from_files, sort_keys=True) == json.dumps(in_memory, sort_keys=True)
    assert set(from_files["per_scene"]) == {"a", "b", "c"}
    assert from_files["per_scene"]["c"]["AP"] == 0.0  # ground truth without predictions: all missed
    # one ground-truth file
    single = evaluate_paths(pred_dir / "a.txt", gt_dir / "a.txt", REPLICA)
    assert single["AP"] == evaluate_instances({"a": gts["a"]}, {"a": preds["a"]}, REPLICA)["AP"]


def test_evaluate_paths_errors(tmp_path: Path):
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    write_ids(gt_dir / "a.txt", make_gt())
    write_predictions(pred_dir, "a", [(span(0, 150), CHAIR, 0.9)])
    write_predictions(pred_dir, "zz", [(span(0, 150), CHAIR, 0.9)])
    with pytest.raises(UserInputError) as e:
        evaluate_paths(pred_dir, gt_dir, "replica")
    one_line_error(e, "zz")
    (pred_dir / "zz.txt").unlink()
    with pytest.raises(UserInputError) as e:
        evaluate_paths(tmp_path / "nope", gt_dir, "replica")
    one_line_error(e, "nope")
    with pytest.raises(UserInputError) as e:
        evaluate_paths(pred_dir, gt_dir, "replica", ignore_paths=tmp_path / "masks")
    one_line_error(e, "masks")
    (tmp_path / "masks").mkdir()
    with pytest.raises(UserInputError) as e:
        evaluate_paths(pred_dir, gt_dir, "replica", ignore_paths=tmp_path / "masks")
    one_line_error(e, "scene a")


def test_evaluate_paths_scannetpp_ignore_masks(tmp_path: Path):
    """ScanNet++ layout: <root>/data/<scene>/scans/mesh_aligned_0.05_mask.txt lists ignored point indices.
    The chair prediction spills 100 points onto the table; ignoring them makes it perfect."""
    pp = get_class_list("scannetpp")
    chair, table = pp.name_to_id["chair"], pp.name_to_id["table"]
    gt = np.zeros(N, np.int64)
    gt[:150], gt[150:400] = chair * 1000 + 1, table * 1000 + 0  # instance 0 of a non-zero label is an instance
    write_ids(tmp_path / "gt" / "0d2ee665be.txt", gt)
    write_predictions(
        tmp_path / "pred", "0d2ee665be", [(span(0, 250), chair, 0.9), (span(150, 400), table, 0.8)], fmt="scannetpp"
    )
    plain = evaluate_paths(tmp_path / "pred", tmp_path / "gt", "scannetpp")
    assert plain["per_class"]["chair"]["AP50"] == 1.0 and plain["per_class"]["chair"]["AP"] < 1.0
    scans = tmp_path / "root" / "data" / "0d2ee665be" / "scans"
    scans.mkdir(parents=True)
    (scans / "mesh_aligned_0.05_mask.txt").write_text("".join(f"{i}\n" for i in range(150, 250)))
    masked = evaluate_paths(tmp_path / "pred", tmp_path / "gt", "scannetpp", ignore_paths=tmp_path / "root")
    assert masked["AP"] == 1.0
    assert math.isnan(masked["per_class"]["door"]["AP"])
    by_map = evaluate_paths(
        tmp_path / "pred", tmp_path / "gt", pp, ignore_paths={"0d2ee665be": scans / "mesh_aligned_0.05_mask.txt"}
    )
    assert by_map["AP"] == 1.0
