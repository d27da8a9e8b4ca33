"""ScanNet-benchmark instance AP on hand-derived fixtures.

Each test pins one behaviour of ScanNet's ``evaluate_semantic_instance.py`` (and ScanNet++'s ``eval_instance.py``);
the expected numbers are derived by hand in the comments with the benchmark's integration:
for each distinct score s (ascending) precision p and recall r of the entries with score >= s, then the artificial
point (p=1, r=0); AP = Σ_j p_j (r_{j-1} - r_{j+1}) / 2 with r_{-1} := r_0 and r past the end := 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

from nvsmask3d.data.classes import ClassList
from nvsmask3d.eval.ap import (
    OVERLAPS,
    ScenePredictions,
    _greedy_assign,
    _match_at,
    ap_matrix,
    evaluate_instances,
    integrate_ap,
    jsonable,
    match_scene,
    print_ap_table,
)

CHAIR, TABLE, LAMP = 5, 7, 9
CLASSES = ClassList("test", ("chair", "table", "lamp", "wall"), (CHAIR, TABLE, LAMP, 1), ("chair", "table", "lamp"))
N = 1000
I50 = int(np.flatnonzero(np.isclose(OVERLAPS, 0.5))[0])
I25 = int(np.flatnonzero(np.isclose(OVERLAPS, 0.25))[0])


def span(a: int, b: int, n: int = N) -> np.ndarray:
    mask = np.zeros(n, bool)
    mask[a:b] = True
    return mask


def scene_gt() -> np.ndarray:
    """Chairs 5001 on [0, 200) and 5002 on [200, 400), table 7001 on [400, 600), wall (void) 1001 on [600, 800),
    unlabelled 0 on [800, 1000)."""
    gt = np.zeros(N, np.int64)
    gt[0:200], gt[200:400], gt[400:600], gt[600:800] = 5001, 5002, 7001, 1001
    return gt


def evaluate(preds, gt=None, ignore=None):
    gt = scene_gt() if gt is None else gt
    return evaluate_instances({"s": gt}, {"s": preds}, CLASSES, ignore=None if ignore is None else {"s": ignore})


def per_threshold(preds, gt=None, ignore=None) -> np.ndarray:
    gt = scene_gt() if gt is None else gt
    return ap_matrix([match_scene(gt, preds, CLASSES.eval_ids, ignore)], len(CLASSES.eval_ids))


PERFECT = [(span(0, 200), CHAIR, 0.9), (span(200, 400), CHAIR, 0.8), (span(400, 600), TABLE, 0.7)]


def test_perfect_predictions_score_one_everywhere():
    """TPs only → precision 1 at every recall: AP 1; lamp has no ground truth → NaN, left out of the mean."""
    r = evaluate(PERFECT)
    assert r["AP"] == r["AP50"] == r["AP25"] == 1.0
    for name in ("chair", "table"):
        assert r["per_class"][name] == {"AP": 1.0, "AP50": 1.0, "AP25": 1.0}
    assert all(math.isnan(v) for v in r["per_class"]["lamp"].values())
    assert r["per_scene"]["s"]["AP"] == 1.0 and r["scene_mean"]["AP"] == 1.0


def test_false_positive_at_highest_confidence():
    """Chair: TPs 0.8, 0.7 and a FP 0.9 (a chair mask on the table: not void, no chair overlap → a FP).
    Ascending scores 0.7T 0.8T 0.9F: (p, r) = (2/3, 1), (1/2, 1/2), (0, 0), then (1, 0).
    Step widths from r = [1, 1/2, 0, 0]: (1-1/2)/2, (1-0)/2, (1/2-0)/2, 0 = 1/4, 1/2, 1/4, 0.
    AP = 2/3·1/4 + 1/2·1/2 = 5/12 at every threshold. Table 1 → mean 17/24."""
    preds = [(span(0, 200), CHAIR, 0.8), (span(200, 400), CHAIR, 0.7), (span(400, 600), CHAIR, 0.9)]
    preds.append((span(400, 600), TABLE, 0.95))
    r = evaluate(preds)
    assert r["per_class"]["chair"]["AP"] == pytest.approx(5 / 12, abs=1e-12)
    assert r["per_class"]["chair"]["AP50"] == pytest.approx(5 / 12, abs=1e-12)
    assert r["per_class"]["chair"]["AP25"] == pytest.approx(5 / 12, abs=1e-12)
    assert r["AP"] == pytest.approx(17 / 24, abs=1e-12)


def test_false_positive_at_lowest_confidence_costs_nothing():
    """0.6F 0.7T 0.8T: (2/3, 1), (1, 1), (1, 1/2), (1, 0); widths 0, 1/4, 1/2, 1/4 → AP = 1 (no precision
    is lost before full recall: the benchmark's integration ignores trailing FPs)."""
    preds = [(span(0, 200), CHAIR, 0.8), (span(200, 400), CHAIR, 0.7), (span(400, 600), CHAIR, 0.6)]
    assert evaluate(preds)["per_class"]["chair"]["AP"] == pytest.approx(1.0, abs=1e-12)


def test_duplicate_match_is_a_false_positive():
    """Two predictions of chair 5001 (0.9 and 0.8): the more confident is the TP, the other a FP; chair 5002 TP 0.7.
    Ascending 0.7T 0.8F 0.9T: (2/3, 1), (1/2, 1/2), (1, 1/2), (1, 0); widths 1/4 each →
    AP = (2/3 + 1/2 + 1 + 1)/4 = 19/24 (it would be 1 if the duplicate were not counted)."""
    preds = [(span(0, 200), CHAIR, 0.9), (span(0, 200), CHAIR, 0.8), (span(200, 400), CHAIR, 0.7)]
    r = evaluate(preds)
    assert r["per_class"]["chair"]["AP"] == pytest.approx(19 / 24, abs=1e-12)
    without = evaluate([preds[0], preds[2]])
    assert without["per_class"]["chair"]["AP"] == 1.0


def test_class_without_ground_truth_is_nan_and_excluded_from_mean():
    """A lamp prediction (no lamp GT, lying on the void wall) → lamp NaN; the mean is nanmean(chair, table) = 1."""
    r = evaluate(PERFECT + [(span(600, 800), LAMP, 0.99)])
    assert math.isnan(r["per_class"]["lamp"]["AP"])
    assert r["AP"] == 1.0


def test_class_with_ground_truth_but_no_prediction_is_zero():
    """has_gt and not has_pred → 0 (not NaN)."""
    r = evaluate(PERFECT[:2])
    assert r["per_class"]["table"] == {"AP": 0.0, "AP50": 0.0, "AP25": 0.0}
    assert r["AP"] == pytest.approx(0.5)


def test_small_ground_truth_is_ignored():
    """Chair 5003 of 99 points: not matched, not a false negative; a 100-point chair prediction covering it
    (IoU 0.99) is neither TP nor FP. Without any other chair GT the class has no evaluated GT → NaN."""
    gt = scene_gt()
    gt[800:899] = 5003
    preds = PERFECT + [(span(800, 900), CHAIR, 0.99)]
    assert evaluate(preds, gt)["per_class"]["chair"]["AP"] == 1.0
    only_small = np.zeros(N, np.int64)
    only_small[:99] = 5001
    assert math.isnan(evaluate([], only_small)["per_class"]["chair"]["AP"])


def test_small_predictions_are_skipped():
    """A 99-point spurious chair prediction at the top confidence is dropped before matching (no FP)."""
    assert evaluate(PERFECT + [(span(400, 499), CHAIR, 0.99)])["AP"] == 1.0
    # one point more and it is kept: a FP (on the table) above both TPs → 5/12 as in the false-positive test
    assert evaluate(PERFECT + [(span(400, 500), CHAIR, 0.99)])["per_class"]["chair"]["AP"] == pytest.approx(5 / 12)


def test_predictions_on_void_are_not_false_positives():
    """A chair prediction on the wall (label 1, not evaluated: void) or on unlabelled points (id 0) is ignored."""
    preds = PERFECT + [(span(600, 800), CHAIR, 0.99), (span(800, 1000), CHAIR, 0.98)]
    assert evaluate(preds)["AP"] == 1.0


def test_partially_void_prediction_counts_from_the_threshold_above_its_void_fraction():
    """One chair (TP 0.5) and a spurious chair 0.95 with 72 void (wall) and 28 table points: void fraction 0.72, so it
    is a FP only where 0.72 <= t, i.e. t = 0.75 … 0.90 (4 of the 9 thresholds >= 0.5), ignored below."""
    gt = scene_gt()
    gt[200:400] = 0  # a single chair 5001
    spurious = np.zeros(N, bool)
    spurious[600:672] = True
    spurious[400:428] = True
    preds = [(span(0, 200), CHAIR, 0.5), (spurious, CHAIR, 0.95), (span(400, 600), TABLE, 0.7)]
    aps = per_threshold(preds, gt)[0]
    # FP counted: 0.5T 0.95F → (1/2, 1), (0, 0), (1, 0); widths 1/2, 1/2, 0 → AP 1/4. Otherwise AP 1.
    expected = np.where(OVERLAPS >= 0.72, 0.25, 1.0)
    np.testing.assert_allclose(aps, expected, atol=1e-12)
    r = evaluate(preds, gt)
    assert r["per_class"]["chair"]["AP"] == pytest.approx((5 * 1 + 4 * 0.25) / 9, abs=1e-12)
    assert r["per_class"]["chair"]["AP50"] == 1.0 and r["per_class"]["chair"]["AP25"] == 1.0
    # void fraction exactly 0.5 (100 wall + 100 table points): ignored only when strictly above t, so a FP at 0.5
    # (AP 1/4) but ignored at 0.25 (AP 1)
    half = np.zeros(N, bool)
    half[600:700] = half[400:500] = True
    aps = per_threshold([(span(0, 200), CHAIR, 0.5), (half, CHAIR, 0.95), (span(400, 600), TABLE, 0.7)], gt)[0]
    assert aps[I50] == 0.25 and aps[I25] == 1.0


def test_iou_exactly_at_threshold_does_not_match():
    """IoU must be strictly above the threshold. 100 of chair 5001's 200 points: IoU 0.5 → no match at 0.5 (one FP,
    one FN: AP 0) but a match at 0.25 (AP 1); 101 points: IoU 0.505 → match at 0.5."""
    gt = scene_gt()
    gt[200:400] = 0
    aps = per_threshold([(span(0, 100), CHAIR, 0.9)], gt)[0]
    assert aps[I50] == 0.0 and aps[I25] == 1.0
    assert per_threshold([(span(0, 101), CHAIR, 0.9)], gt)[0][I50] == 1.0
    # 0.25 exactly: 100 points inside a 400-point chair.
    gt4 = np.zeros(N, np.int64)
    gt4[:400] = 5001
    assert per_threshold([(span(0, 100), CHAIR, 0.9)], gt4)[0][I25] == 0.0
    assert per_threshold([(span(0, 101), CHAIR, 0.9)], gt4)[0][I25] == 1.0


def test_wrong_label_lowers_ap():
    """Chair 5002 predicted as table (0.6): chair misses one of two (TP 0.9 only: (1, 1/2), (1, 0); widths 1/4, 1/4 →
    1/2); for table the mislabelled mask is a FP below the table TP 0.7 → table stays 1. Mean 3/4."""
    preds = [(span(0, 200), CHAIR, 0.9), (span(200, 400), TABLE, 0.6), (span(400, 600), TABLE, 0.7)]
    r = evaluate(preds)
    assert r["per_class"]["chair"]["AP"] == pytest.approx(0.5, abs=1e-12)
    assert r["per_class"]["table"]["AP"] == 1.0
    assert r["AP"] == pytest.approx(0.75, abs=1e-12)


def test_label_outside_evaluated_classes_is_skipped():
    """A prediction labelled 'wall' (in the label space, not evaluated) or an unknown id is dropped."""
    assert evaluate(PERFECT + [(span(0, 200), 1, 0.99), (span(0, 200), 123, 0.99)])["AP"] == 1.0


def test_pooled_and_per_scene_differ():
    """Scene a: chair TP 0.9. Scene b: chair TP 0.5, chair FP 0.7 (on the table), table TP 0.99.
    Per scene: a → chair 1 (table NaN) → AP 1; b → chair (0.5T 0.7F: 1/4), table 1 → 5/8; mean over scenes 13/16.
    Pooled chair: 0.5T 0.7F 0.9T, 2 GT → (2/3, 1), (1/2, 1/2), (1, 1/2), (1, 0), widths 1/4 → 19/24;
    pooled mean (19/24 + 1)/2 = 43/48."""
    gt_a = np.zeros(N, np.int64)
    gt_a[:200] = 5001
    gt_b = np.zeros(N, np.int64)
    gt_b[:200], gt_b[400:600] = 5001, 7001
    preds = {
        "a": [(span(0, 200), CHAIR, 0.9)],
        "b": [(span(0, 200), CHAIR, 0.5), (span(400, 600), CHAIR, 0.7), (span(400, 600), TABLE, 0.99)],
    }
    r = evaluate_instances({"a": gt_a, "b": gt_b}, preds, CLASSES)
    assert r["per_scene"]["a"]["AP"] == 1.0
    assert r["per_scene"]["b"]["per_class"]["chair"]["AP"] == pytest.approx(0.25, abs=1e-12)
    assert r["per_scene"]["b"]["AP"] == pytest.approx(5 / 8, abs=1e-12)
    assert r["scene_mean"]["AP"] == pytest.approx(13 / 16, abs=1e-12)
    assert r["per_class"]["chair"]["AP"] == pytest.approx(19 / 24, abs=1e-12)
    assert r["pooled"]["AP"] == pytest.approx(43 / 48, abs=1e-12)
    # the headline is the scene mean (the paper's), the pooled number beside it
    assert r["AP"] == r["scene_mean"]["AP"] and r["scene_mean"]["num_scenes"] == 2
    for key in ("AP", "AP50", "AP25"):  # every threshold is a TP/FP as above: the same fractions
        assert r[key] == pytest.approx(13 / 16, abs=1e-12)
        assert r["pooled"][key] == pytest.approx(43 / 48, abs=1e-12)


def test_scene_mean_is_the_mean_of_per_scene_aps_over_classes_present():
    """Scene a: chairs 5001, 5002 and a table; scene b: one lamp and one chair; scene c: only void (wall) points.
    a: chair TPs 0.9, 0.8 and a FP 0.95 (a chair mask on the table): 0.8T 0.9T 0.95F →
       (2/3, 1), (1/2, 1/2), (0, 0), (1, 0); widths 1/4, 1/2, 1/4, 0 → 2/3·1/4 + 1/2·1/2 = 5/12; table TP → 1;
       a lamp FP 0.6 on the table: lamp has no GT in a → NaN, left out. AP(a) = (5/12 + 1)/2 = 17/24.
    b: lamp missed (AP 0), chair TP 0.5 → 1. AP(b) = 1/2.
    c: no evaluated ground truth at all → NaN, left out of the mean (num_scenes 2); its chair prediction lies on
       void points only, so it is ignored everywhere.
    Scene mean = (17/24 + 1/2)/2 = 29/48 (the mean over scenes of the per-scene means over classes present).
    Pooled (classes over all scenes): chair 0.5T 0.8T 0.9T 0.95F over 3 GT → 37/72 (derived below); lamp: a's FP
    0.6 and b's missed lamp → 0 (a's lamp FP costs nothing in a's own AP); table 1 → (37/72 + 0 + 1)/3."""
    gt_a = scene_gt()
    gt_b = np.zeros(N, np.int64)
    gt_b[:200], gt_b[200:400] = LAMP * 1000 + 1, 5001
    gt_c = np.zeros(N, np.int64)
    gt_c[:500] = 1001  # wall: void
    preds = {
        "a": [(span(0, 200), CHAIR, 0.9), (span(200, 400), CHAIR, 0.8), (span(400, 600), CHAIR, 0.95),
              (span(400, 600), TABLE, 0.7), (span(400, 600), LAMP, 0.6)],
        "b": [(span(200, 400), CHAIR, 0.5)],
        "c": [(span(500, 700), CHAIR, 0.99)],  # on unlabelled points 500..599 and nothing else: void → not a FP
    }
    r = evaluate_instances({"a": gt_a, "b": gt_b, "c": gt_c}, preds, CLASSES)
    assert r["per_scene"]["a"]["AP"] == pytest.approx(17 / 24, abs=1e-12)
    assert math.isnan(r["per_scene"]["a"]["per_class"]["lamp"]["AP"])
    assert r["per_scene"]["b"]["AP"] == pytest.approx(0.5, abs=1e-12)
    assert math.isnan(r["per_scene"]["c"]["AP"])
    assert r["scene_mean"]["num_scenes"] == 2
    per_scene = [r["per_scene"][s]["AP"] for s in ("a", "b")]
    assert r["AP"] == r["scene_mean"]["AP"] == pytest.approx(np.mean(per_scene), abs=1e-15)
    assert r["AP"] == pytest.approx(29 / 48, abs=1e-12)
    # pooled: chair entries 0.5T 0.8T 0.9T 0.95F over 3 GT (c's prediction lies on void: ignored)
    chair = integrate_ap([1, 1, 1, 0], [0.5, 0.8, 0.9, 0.95], 0)
    # (3/4, 1), (2/3, 2/3), (1/2, 1/3), (0, 0), (1, 0); widths from r = [1, 2/3, 1/3, 0, 0]:
    # 1/6, 1/3, 1/3, 1/6, 0 → 3/4·1/6 + 2/3·1/3 + 1/2·1/3 + 0 = 1/8 + 2/9 + 1/6 = 37/72
    assert chair == pytest.approx(37 / 72, abs=1e-12)
    assert r["per_class"]["chair"]["AP"] == pytest.approx(37 / 72, abs=1e-12)
    assert r["per_class"]["lamp"]["AP"] == 0.0 and r["per_class"]["table"]["AP"] == 1.0
    assert r["pooled"]["AP"] == pytest.approx((37 / 72 + 1 + 0) / 3, abs=1e-12)


def test_ground_truth_scene_without_predictions_and_prediction_scene_without_ground_truth():
    gt = scene_gt()
    r = evaluate_instances({"a": gt, "b": gt}, {"a": PERFECT}, CLASSES)
    # b's three instances are false negatives: pooled chair 2 TP of 4 → (1, 1/2) (1, 1/2)… = 1/2
    assert r["per_class"]["chair"]["AP"] == pytest.approx(0.5, abs=1e-12)
    assert r["per_scene"]["b"]["AP"] == 0.0
    with pytest.raises(ValueError, match="c"):
        evaluate_instances({"a": gt}, {"a": PERFECT, "c": PERFECT}, CLASSES)


def test_ignore_mask_removes_points_from_ground_truth_and_predictions():
    """Chair prediction = chair 5001 (200 points) + 100 points of the table: IoU 2/3, no match from t = 0.7 on (chair AP
    0 there). Flagging those 100 points removes them from the table GT and from the prediction: everything perfect.
    Flagging 101 points of a 200-point chair leaves 99: it becomes a small, ignored instance (chair NaN)."""
    gt = scene_gt()
    gt[200:300], gt[300:400] = 7001, 0  # table 7001 = [200, 300) ∪ [400, 600)
    pred = [(span(0, 300), CHAIR, 0.9), (span(400, 600), TABLE, 0.8)]
    assert per_threshold(pred, gt)[0][OVERLAPS > 0.7].max() == 0.0
    assert evaluate(pred, gt, ignore=span(200, 300))["AP"] == 1.0
    gt[200:300] = 0
    small = evaluate([], gt, ignore=span(0, 101))
    assert math.isnan(small["per_class"]["chair"]["AP"])


def test_group_ids_below_1000():
    """With class id 0 evaluated, ids 1..999 are label-0 'groups': never matched nor missed, and a prediction
    overlapping one (IoU > t) is neither TP nor FP. Id 0 is never an instance."""
    classes = ClassList("g", ("wall", "chair"), (0, CHAIR), ("wall", "chair"))
    gt = np.zeros(N, np.int64)
    gt[:200] = 5  # a label-0 group
    gt[200:400] = 5001
    preds = [(span(0, 200), 0, 0.99), (span(200, 400), CHAIR, 0.5)]
    r = evaluate_instances({"s": gt}, {"s": preds}, classes)
    assert math.isnan(r["per_class"]["wall"]["AP"])
    assert r["per_class"]["chair"]["AP"] == 1.0
    # A wall prediction on the group (200) + 100 chair points: IoU 2/3 with the group. Below 2/3 it matches the group
    # (no entry); above, it matches nothing and its ignored share is 200/300 <= t → a FP entry of class wall.
    scene = match_scene(gt, [(span(0, 300), 0, 0.9)], classes.eval_ids)
    assert _match_at(scene, 0.5)[0].size == 0
    cls, true, score, _ = _match_at(scene, 0.75)
    assert cls.tolist() == [0] and true.tolist() == [0.0] and score.tolist() == [0.9]


def test_threshold_025_greedy_assignment_quirk():
    """P = chairs 5001 ∪ 5002 (IoU 0.5 with each: a candidate of both at 0.25), Q = chair 5001 exactly.
    As ScanNet's script: each instance assigns ("visits") its first matching unvisited prediction *in file order*,
    its TP entry carries the highest confidence of its matches, every other match is a duplicate FP with its own
    confidence, left unvisited.
    File P 0.9, Q 0.8: 5001 visits P (TP 0.9), Q is a duplicate FP 0.8; 5002 finds P visited → missed.
      0.8F 0.9T, 2 GT: (1/2, 1/2), (1, 1/2), (1, 0); widths 0, 1/4, 1/4 → AP25 = 1/2.
    File Q 0.9, P 0.8: 5001 visits Q (TP 0.9), P is a duplicate FP 0.8 but stays unvisited, so 5002 takes P as its
    TP too (the official script's behaviour): entries 0.8F 0.8T 0.9T → (2/3, 1), (1, 1/2), (1, 0);
    widths 1/4, 1/2, 1/4 → AP25 = 1/6 + 1/2 + 1/4 = 11/12. At 0.5 the union (IoU exactly 0.5) matches nothing."""
    gt = np.zeros(N, np.int64)
    gt[:100], gt[100:200] = 5001, 5002
    aps = per_threshold([(span(0, 200), CHAIR, 0.9), (span(0, 100), CHAIR, 0.8)], gt)[0]
    assert aps[I25] == pytest.approx(0.5, abs=1e-12)
    # at 0.5: 0.8T 0.9F, 2 GT: (1/2, 1/2), (0, 0), (1, 0); widths 1/4, 1/4, 0 → 1/8
    assert aps[I50] == pytest.approx(1 / 8, abs=1e-12)
    aps = per_threshold([(span(0, 100), CHAIR, 0.9), (span(0, 200), CHAIR, 0.8)], gt)[0]
    assert aps[I25] == pytest.approx(11 / 12, abs=1e-12)


def test_threshold_025_file_order_not_confidence_decides_the_visit():
    """The same P and Q, listed against their confidence order.
    File P 0.8, Q 0.9: 5001 visits P (first in the file); its TP entry takes the higher confidence, 0.9, and the
    duplicate FP the lower one, 0.8 (the script's max / min). 5002 finds P visited → missed.
      0.8F 0.9T, 2 GT → AP25 = 1/2 as above (visiting the most confident, Q, would give 11/12).
    File Q 0.8, P 0.9: 5001 visits Q; TP entry 0.9 (P's), FP 0.8; P stays unvisited and is 5002's TP 0.9.
      0.8F 0.9T 0.9T, 2 GT: (2/3, 1), (1, 1), (1, 0); widths 0, 1/2, 1/2 → AP25 = 1 (visiting P would give 1/2)."""
    gt = np.zeros(N, np.int64)
    gt[:100], gt[100:200] = 5001, 5002
    aps = per_threshold([(span(0, 200), CHAIR, 0.8), (span(0, 100), CHAIR, 0.9)], gt)[0]
    assert aps[I25] == pytest.approx(0.5, abs=1e-12)
    aps = per_threshold([(span(0, 100), CHAIR, 0.8), (span(0, 200), CHAIR, 0.9)], gt)[0]
    assert aps[I25] == pytest.approx(1.0, abs=1e-12)
    # the loop and the vectorised path agree wherever the fast path applies (t >= 0.5 here)
    scene = match_scene(gt, [(span(0, 100), CHAIR, 0.8), (span(0, 200), CHAIR, 0.9)], CLASSES.eval_ids)
    for t in OVERLAPS:
        a, b = _match_at(scene, float(t)), _match_at(scene, float(t), force_loop=True)
        assert sorted(zip(*a[:3])) == sorted(zip(*b[:3]))


def test_confidence_one_duplicate_is_one_tp_and_one_fp():
    """Every confidence 1.0 (the paper's protocol). Chair 5001 on [0, 200) is matched by A = [0, 200) and
    B = [0, 190) (IoU 0.95, above every threshold): A, first in the file, is the TP and B a duplicate FP.
    One distinct score: tp 1, fp 1, fn 0 → (1/2, 1), then (1, 0); widths from r = [1, 0]: (1-0)/2, (1-0)/2 →
    AP = 1/2·1/2 + 1·1/2 = 3/4 at every threshold, whichever of A and B comes first."""
    gt = np.zeros(N, np.int64)
    gt[:200] = 5001
    for preds in ([(span(0, 200), CHAIR, 1.0), (span(0, 190), CHAIR, 1.0)],
                  [(span(0, 190), CHAIR, 1.0), (span(0, 200), CHAIR, 1.0)]):
        np.testing.assert_allclose(per_threshold(preds, gt)[0], 0.75, atol=1e-12)
        scene = match_scene(gt, preds, CLASSES.eval_ids)
        _, true, score, hard_fn = _match_at(scene, 0.5)
        assert sorted(true.tolist()) == [0.0, 1.0] and score.tolist() == [1.0, 1.0] and hard_fn.tolist() == [0, 0, 0]
    # with a second chair matched by a third prediction: tp 2, fp 1 → (2/3, 1), (1, 0) → 2/3·1/2 + 1/2 = 5/6
    gt[200:400] = 5002
    three = [(span(0, 200), CHAIR, 1.0), (span(0, 190), CHAIR, 1.0), (span(200, 400), CHAIR, 1.0)]
    assert evaluate(three, gt)["per_class"]["chair"]["AP"] == pytest.approx(5 / 6, abs=1e-12)


def test_confidence_one_tie_file_order_decides_which_prediction_matches():
    """All 1.0. P = chairs 5001 ∪ 5002 (IoU 0.5 with each), Q = chair 5001. At 0.25:
    file P, Q: 5001 visits P (the TP), Q is a duplicate FP; 5002 finds P visited → missed.
      tp 1, fp 1, fn 1 → (1/2, 1/2), (1, 0); widths from r = [1/2, 0]: 1/4, 1/4 → AP25 = 1/2·1/4 + 1/4 = 3/8.
    file Q, P: 5001 visits Q, P is a duplicate FP left unvisited and becomes 5002's TP.
      tp 2, fp 1, fn 0 → (2/3, 1), (1, 0); widths 1/2, 1/2 → AP25 = 5/6.
    At 0.5 P matches nothing (IoU exactly 0.5) and lies on evaluated chairs: a FP; Q is 5001's TP; 5002 missed:
      tp 1, fp 1, fn 1 → 3/8 in both orders."""
    gt = np.zeros(N, np.int64)
    gt[:100], gt[100:200] = 5001, 5002
    p, q = (span(0, 200), CHAIR, 1.0), (span(0, 100), CHAIR, 1.0)
    pq, qp = per_threshold([p, q], gt)[0], per_threshold([q, p], gt)[0]
    assert pq[I25] == pytest.approx(3 / 8, abs=1e-12)
    assert qp[I25] == pytest.approx(5 / 6, abs=1e-12)
    assert pq[I50] == qp[I50] == pytest.approx(3 / 8, abs=1e-12)


def test_ties_form_one_point_of_the_curve():
    """Ties share one score threshold (np.unique): tp/fp counted over the whole tie, whatever their order.
    1.0T 1.0F 1.0T 0.5F, 4 GT of which 2 are missed (hard FN 2): thresholds 0.5 and 1.0:
      s = 0.5: tp 2, fp 2 → (1/2, 2/4); s = 1.0: tp 2, fp 1 → (2/3, 2/4); artificial (1, 0).
      r = [1/2, 1/2, 0]; widths (1/2-1/2)/2, (1/2-0)/2, (1/2-0)/2 = 0, 1/4, 1/4 → AP = 2/3·1/4 + 1/4 = 5/12."""
    hard_fn = 2  # 4 GT instances, 2 matched
    for order in ([0, 1, 2, 3], [3, 1, 0, 2], [2, 0, 3, 1]):
        true = np.array([1, 0, 1, 0])[order]
        score = np.array([1.0, 1.0, 1.0, 0.5])[order]
        assert integrate_ap(true, score, hard_fn) == pytest.approx(5 / 12, abs=1e-12)


def random_scene(rng: np.random.Generator, n: int = 3000, num_gt: int = 12, num_pred: int = 30):
    """Instances on contiguous runs of a random permutation; predictions are unions / parts of them plus noise."""
    perm = rng.permutation(n)
    cuts = np.sort(rng.choice(np.arange(1, n), size=num_gt, replace=False))
    gt = np.zeros(n, np.int64)
    labels = rng.choice([CHAIR, TABLE, LAMP, 1], size=num_gt)
    for k, (a, b) in enumerate(zip(np.r_[0, cuts[:-1]], cuts)):
        gt[perm[a:b]] = labels[k] * 1000 + k + 1
    preds = []
    ids = np.unique(gt[gt > 0])
    for _ in range(num_pred):
        chosen = rng.choice(ids, size=rng.integers(1, 3), replace=False)
        mask = np.isin(gt, chosen) & (rng.random(n) < rng.uniform(0.5, 1.0))
        mask |= rng.random(n) < rng.uniform(0, 0.05)
        preds.append((mask, int(rng.choice([CHAIR, TABLE, LAMP])), float(rng.random())))
    return gt, preds


def test_order_invariance():
    rng = np.random.default_rng(0)
    scenes = {f"s{i}": random_scene(rng) for i in range(3)}
    gts = {s: v[0] for s, v in scenes.items()}
    ref = evaluate_instances(gts, {s: v[1] for s, v in scenes.items()}, CLASSES)
    shuffled = {s: [v[1][i] for i in rng.permutation(len(v[1]))] for s, v in scenes.items()}
    out = evaluate_instances(gts, shuffled, CLASSES)

    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, prefix + k + "/")
            else:
                yield prefix + k, v

    a, b = dict(flat(ref)), dict(flat(out))
    assert a.keys() == b.keys()
    assert a.pop("headline") == b.pop("headline") == "scene-mean"
    for k in a:
        assert (math.isnan(a[k]) and math.isnan(b[k])) or abs(a[k] - b[k]) <= 1e-12, k
    assert 0 < ref["AP"] < 1


def test_vectorised_and_sequential_greedy_agree():
    rng = np.random.default_rng(1)
    for _ in range(20):
        cand = rng.random((15, 8)) < 0.2
        fast = _greedy_assign(cand & (np.cumsum(cand, axis=1) <= 1))  # at most one candidate per row → fast path
        loop = _greedy_assign(cand & (np.cumsum(cand, axis=1) <= 1), force_loop=True)
        np.testing.assert_array_equal(fast[0], loop[0])
        assert sorted(zip(fast[1], fast[2])) == sorted(zip(loop[1], loop[2]))
    gt, preds = random_scene(rng)
    scene = match_scene(gt, preds, CLASSES.eval_ids)
    for t in OVERLAPS:
        a, b = _match_at(scene, t), _match_at(scene, t, force_loop=True)
        np.testing.assert_array_equal(a[3], b[3])
        assert sorted(zip(*a[:3])) == sorted(zip(*b[:3]))


def test_intersections_match_brute_force():
    rng = np.random.default_rng(2)
    gt, preds = random_scene(rng, n=2000)
    ignore = rng.random(2000) < 0.1
    scene = match_scene(gt, preds, CLASSES.eval_ids, ignore)
    keep = ~ignore
    g = gt[keep]
    for row, p in enumerate(scene.pred_index):
        mask = preds[p][0][keep]
        assert scene.pred_count[row] == mask.sum()
        assert scene.pred_void[row] == (mask & ~np.isin(g // 1000, CLASSES.eval_ids)).sum()
        for col, inst in enumerate(scene.gt_ids):
            same = preds[p][1] == inst // 1000
            assert scene.intersection[row, col] == (((g == inst) & mask).sum() if same else 0)
    assert np.all(np.diff(scene.pred_score) <= 0)


def test_integrate_ap_edge_cases():
    assert integrate_ap([], [], 3) == 0.0  # predictions all ignored: AP 0 (the official script would crash)
    assert integrate_ap([0, 0], [0.3, 0.4], 2) == 0.0
    assert integrate_ap([1], [0.5], 0) == 1.0
    # ties: 0.5T 0.5F share one threshold: (1/2, 1), (1, 0): widths 1/2, 1/2 → 3/4, whatever the order
    assert integrate_ap([1, 0], [0.5, 0.5], 0) == integrate_ap([0, 1], [0.5, 0.5], 0) == 0.75


def test_sparse_and_dense_inputs_agree_and_json_and_table():
    dense = ScenePredictions(
        np.stack([m for m, _, _ in PERFECT]), [lab for _, lab, _ in PERFECT], [s for *_, s in PERFECT]
    )
    sparse = ScenePredictions(sp.csr_matrix(dense.masks), dense.labels, dense.scores)
    r1, r2 = evaluate(dense), evaluate(sparse)
    assert r1["AP"] == r2["AP"] == 1.0
    j = jsonable(r1)
    assert j["per_class"]["lamp"]["AP"] is None and j["AP"] == 1.0
    from rich.console import Console

    console = Console(width=100, record=True)
    two = evaluate_instances({"a": scene_gt(), "b": scene_gt()}, {"a": PERFECT}, CLASSES)
    print_ap_table(two, console=console)
    text = console.export_text()
    assert "chair" in text and "mean over scenes" in text and "–" in text
    assert "scene mean, 2 scenes (headline)" in text and "pooled over scenes (benchmark)" in text


def test_table_headlines_the_scene_mean_and_prints_pooled_beside_it():
    """The two-scene case of test_pooled_and_per_scene_differ: scene mean 13/16 = 81.25 % (printed 81.2), pooled
    43/48 = 89.58 % (89.6); per scene 100.0 and 62.5."""
    from rich.console import Console

    gt_a = np.zeros(N, np.int64)
    gt_a[:200] = 5001
    gt_b = np.zeros(N, np.int64)
    gt_b[:200], gt_b[400:600] = 5001, 7001
    preds = {
        "a": [(span(0, 200), CHAIR, 0.9)],
        "b": [(span(0, 200), CHAIR, 0.5), (span(400, 600), CHAIR, 0.7), (span(400, 600), TABLE, 0.99)],
    }
    r = evaluate_instances({"a": gt_a, "b": gt_b}, preds, CLASSES)
    console = Console(width=120, record=True)
    print_ap_table(r, console=console)
    lines = console.export_text().splitlines()
    headline = next(ln for ln in lines if "(headline)" in ln)
    pooled = next(ln for ln in lines if "(benchmark)" in ln)
    assert [c.strip() for c in headline.split("│")[-4:-1]] == ["81.2", "81.2", "81.2"]
    assert [c.strip() for c in pooled.split("│")[-4:-1]] == ["89.6", "89.6", "89.6"]
    assert "scene mean, 2 scenes (headline)" in headline
    scene_b = next(ln for ln in lines if ln.strip("│ ").startswith("b "))
    assert [c.strip() for c in scene_b.split("│")[-4:-1]] == ["62.5", "62.5", "62.5"]
    # one scene: both rows, equal
    console = Console(width=120, record=True)
    print_ap_table(evaluate_instances({"b": gt_b}, {"b": preds["b"]}, CLASSES), console=console)
    text = console.export_text()
    assert "scene mean, 1 scene (headline)" in text and "pooled (benchmark)" in text and "Per scene" not in text
