"""The intersections of the AP evaluation counted from the masks' entries equal those of the former sparse product,
and the dense masks' fast CSR conversion equals scipy's: the former implementation is kept here as the oracle."""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
import pytest
import scipy.sparse as sp

from nvsmask3d.data.classes import ClassList
from nvsmask3d.eval.ap import SceneMatches, ScenePredictions, dense_to_csr, evaluate_instances, match_scene

CLASSES = ClassList("test", ("chair", "table", "lamp", "wall"), (5, 7, 9, 1), ("chair", "table", "lamp"))


def former_match_scene(gt_ids: np.ndarray, preds: ScenePredictions, class_ids: Sequence[int],
                       ignore: Optional[np.ndarray] = None, min_region_size: int = 100) -> SceneMatches:
    """``match_scene`` as it was: the masks column-sliced by the ignore mask, intersections by a sparse product."""
    gt_ids = np.asarray(gt_ids).astype(np.int64)
    masks = sp.csr_matrix(preds.masks).astype(bool)
    if ignore is not None:
        keep = np.flatnonzero(~np.asarray(ignore).astype(bool))
        gt_ids = gt_ids[keep]
        masks = masks[:, keep]
    class_ids = np.asarray(class_ids, dtype=np.int64).reshape(-1)
    num_classes = class_ids.shape[0]
    class_sorter = np.argsort(class_ids, kind="stable")
    sorted_class_ids = class_ids[class_sorter]

    def class_index(label_ids):
        pos = np.clip(np.searchsorted(sorted_class_ids, label_ids), 0, max(num_classes - 1, 0))
        return sorted_class_ids[pos] == label_ids, class_sorter[pos]

    labels = np.floor_divide(gt_ids, 1000)
    uniq = np.unique(gt_ids)
    uniq = uniq[uniq != 0]
    valid, cls = class_index(np.floor_divide(uniq, 1000))
    inst_ids, inst_class = uniq[valid], cls[valid]
    num_gt = inst_ids.shape[0]
    col = np.searchsorted(inst_ids, gt_ids)
    on_gt = col < num_gt
    on_gt[on_gt] = inst_ids[col[on_gt]] == gt_ids[on_gt]
    points = np.flatnonzero(on_gt)
    gt_count = np.bincount(col[points], minlength=num_gt).astype(np.int64)
    void = ~class_index(labels)[0]
    pred_valid, pred_cls = class_index(preds.labels)
    pred_count = np.diff(masks.indptr).astype(np.int64)
    kept = np.flatnonzero(pred_valid & (pred_count >= min_region_size))
    kept = kept[np.argsort(-preds.scores[kept], kind="stable")]
    masks = masks[kept]
    one_hot = sp.csr_matrix(
        (np.ones(points.shape[0], np.int64), (points, col[points])), shape=(gt_ids.shape[0], num_gt)
    )
    intersection = np.asarray((masks.astype(np.int64) @ one_hot).todense(), dtype=np.int64).reshape(kept.size, num_gt)
    pred_class = pred_cls[kept].astype(np.int64)
    intersection[pred_class[:, None] != inst_class[None, :]] = 0
    pred_void = np.asarray(masks.astype(np.int64) @ void.astype(np.int64)).reshape(-1).astype(np.int64)
    return SceneMatches(inst_ids, inst_class.astype(np.int64), gt_count, pred_class, preds.scores[kept],
                        pred_count[kept], pred_void, kept, intersection, num_classes, int(min_region_size))


def random_scene(seed: int, n: int = 4000, m: int = 40):
    """Ground truth with evaluated, void, small and group instances, predictions overlapping them (some small, some
    of unevaluated classes, tied and distinct confidences) and an ignore mask."""
    rng = np.random.default_rng(seed)
    inst = rng.integers(0, 25, n)
    labels = rng.choice([5, 7, 9, 1, 0, 3], 25)
    gt = labels[inst] * 1000 + inst + 1
    gt[rng.random(n) < 0.05] = 0
    gt[inst == 24] = 5 * 1000 + 9999  # one small instance
    gt[:30] = 0
    gt[rng.random(n) < 0.01] = 17  # a group (id < 1000)
    masks = np.zeros((m, n), bool)
    for i in range(m):
        target = inst == rng.integers(0, 25)
        masks[i] = (target & (rng.random(n) < rng.uniform(0.3, 1.0))) | (rng.random(n) < rng.uniform(0, 0.2))
    masks[-1] = False
    masks[-2, :50] = True
    masks[-2, 50:] = False  # under 100 points
    pred_labels = rng.choice([5, 7, 9, 1, 4], m)
    scores = np.round(rng.random(m), 1)  # ties
    ignore = rng.random(n) < 0.1
    return gt, masks, pred_labels, scores, ignore


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("with_ignore", [False, True])
def test_matches_and_ap_equal_the_former_sparse_product(seed: int, with_ignore: bool) -> None:
    gt, masks, labels, scores, ignore = random_scene(seed)
    ignore = ignore if with_ignore else None
    preds = ScenePredictions(masks, labels, scores)
    new = match_scene(gt, preds, CLASSES.eval_ids, ignore)
    old = former_match_scene(gt, preds, CLASSES.eval_ids, ignore)
    for field in SceneMatches.__dataclass_fields__:
        a, b = getattr(new, field), getattr(old, field)
        assert np.array_equal(a, b), field
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype, field
    assert new.intersection.sum() > 0

    # Scored several scenes together, pooled and per scene: identical numbers.
    gt2, masks2, labels2, scores2, ignore2 = random_scene(seed + 100)
    sparse_preds = {"a": ScenePredictions(sp.csr_matrix(masks), labels, scores),
                    "b": ScenePredictions(sp.csr_matrix(masks2), labels2, scores2)}
    dense_preds = {"a": preds, "b": ScenePredictions(masks2, labels2, scores2)}
    ign = {"a": ignore, "b": ignore2 if with_ignore else None}
    got = evaluate_instances({"a": gt, "b": gt2}, dense_preds, CLASSES, ignore=ign)
    ref = evaluate_instances({"a": gt, "b": gt2}, sparse_preds, CLASSES, ignore=ign)
    for key in ("AP", "AP50", "AP25"):
        assert got[key] == pytest.approx(ref[key], abs=1e-12, nan_ok=True)
        assert got["pooled"][key] == pytest.approx(ref["pooled"][key], abs=1e-12, nan_ok=True)


def test_former_and_current_ap_agree_on_a_scene(monkeypatch) -> None:
    """evaluate_instances with the former match_scene in place gives the same AP, AP50 and AP25 to 1e-12."""
    import nvsmask3d.eval.ap as ap

    gt, masks, labels, scores, ignore = random_scene(7, n=6000, m=60)
    preds = {"s": ScenePredictions(masks, labels, scores)}
    got = evaluate_instances({"s": gt}, preds, CLASSES, ignore={"s": ignore})

    def former(gt_ids, predictions, class_ids, ignore=None, min_region_size=100):
        return former_match_scene(gt_ids, predictions, class_ids, ignore, min_region_size)

    monkeypatch.setattr(ap, "match_scene", former)
    ref = evaluate_instances({"s": gt}, preds, CLASSES, ignore={"s": ignore})
    for key in ("AP", "AP50", "AP25"):
        assert got[key] == pytest.approx(ref[key], abs=1e-12)
    for name in CLASSES.eval_names:
        for key in ("AP", "AP50", "AP25"):
            assert got["per_class"][name][key] == pytest.approx(ref["per_class"][name][key], abs=1e-12, nan_ok=True)


@pytest.mark.parametrize("dtype", [bool, np.int32, np.float32])
def test_dense_to_csr_equals_scipys_conversion(dtype) -> None:
    rng = np.random.default_rng(1)
    dense = (rng.random((13, 257)) < 0.2).astype(dtype)
    if dtype is np.float32:
        dense[dense != 0] = rng.uniform(-2, 2, int((dense != 0).sum()))
    got, ref = dense_to_csr(dense), sp.csr_matrix(dense != 0)
    assert got.dtype == bool and got.shape == ref.shape
    assert np.array_equal(got.indptr, ref.indptr) and np.array_equal(got.indices, ref.indices)
    assert got.has_sorted_indices or np.all(np.diff(got.indices[got.indptr[0]:got.indptr[1]]) > 0)
    for shape in ((0, 5), (3, 0), (0, 0)):
        empty = dense_to_csr(np.zeros(shape, bool))
        assert empty.shape == shape and empty.nnz == 0
