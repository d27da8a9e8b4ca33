"""ScanNet-benchmark instance AP (AP, AP50, AP25), vectorised, per class, per scene and pooled over scenes.

This reimplements the algorithm of ScanNet's ``BenchmarkScripts/3d_evaluation/evaluate_semantic_instance.py``
(and of its ScanNet++ adaptation ``semantic/eval/eval_instance.py``, which adds the per-vertex ignore mask); the
behaviours it reproduces are listed here and pinned by ``tests/eval/test_ap.py``.

Ground truth (one integer per point, ``label_id * 1000 + instance``):

- every distinct non-zero id whose ``id // 1000`` is an evaluated class id is a ground-truth instance of that class
  (id 0 is never an instance; ``//`` is floor division, so negative "unlabelled" ids are label -1, i.e. void;
  ground-truth files are read with ``benchmark_io.read_ground_truth``, which refuses them);
- of those, ids below 1000 ("groups": only possible when class id 0 is evaluated) and instances of fewer than
  ``min_region_size`` (100) points are *not* matched and not counted as false negatives: they are ignored;
- points whose ``id // 1000`` is not an evaluated class id are *void*.

Predictions (binary mask over the same points, label id, confidence):

- a prediction whose label id is not an evaluated class id is skipped; a mask is binarised as ``mask != 0``;
- a prediction of fewer than ``min_region_size`` points is skipped: neither TP nor FP, and it does not count as a
  prediction of its class (a class with ground truth whose only predictions are skipped has AP 0);
- intersections are only taken between a prediction and ground-truth instances of *its own* class.

Ignore mask (ScanNet++ ``mesh_aligned_0.05_mask.txt``): flagged points are removed from the ground truth *and* from
every prediction before anything else (instance sizes, the 100-point filters, void counts, IoUs), exactly as the
ScanNet++ toolkit does with ``keep_vtx``. A prediction that lies mostly on ignored points can thus drop under 100
points and be skipped.

Matching, for each overlap threshold ``t`` in ``np.append(np.arange(0.5, 0.95, 0.05), 0.25)`` (float64 values as the
official script computes them), separately for each class:

- IoU = ``intersection / (|gt| + |pred| - intersection)`` in float64, and a pair matches only when ``IoU > t``
  (strictly: IoU exactly at a threshold does not match);
- ground-truth instances are visited in increasing id order; each walks the predictions that match it and are not
  yet assigned *in the prediction file's order* (the order the predictions are given in): the first one becomes
  assigned (the script's ``pred_visited``), the instance's true positive carries the highest confidence among them
  (the script keeps ``max(cur_score, confidence)``), and every other one is a false positive (a duplicate) with the
  lower confidence (the script's ``min``: as a multiset, the confidences of all matches but the highest). Duplicates
  are *not* assigned, so at ``t < 0.5`` one can still become the TP of a later ground-truth instance. With equal
  confidences (the paper's confidence 1.0 for every prediction) the file order alone decides which prediction is
  assigned. For ``t >= 0.5`` a prediction can match at most one instance, so the result does not depend on the
  order; at 0.25 it can (as in the official script);
- an evaluated ground-truth instance without a TP is a "hard" false negative;
- a prediction that matches (``IoU > t``) *no* ground-truth instance of its class (here every instance counts,
  including groups and small ones) is a false positive unless
  ``(void ∩ pred + Σ_small-or-group-gt (gt ∩ pred)) / |pred| > t``: predictions lying mostly on void, small or group
  ground truth are not counted (a group that is also small is counted twice, as in the script);
- a prediction that matches only a small/group instance is neither TP nor FP.

AP integration (per class and threshold, from the pooled list of (is_tp, confidence) and the hard FN count):

- for each distinct confidence ``s`` (ascending; the script's ``np.unique``, so equal confidences form one point of
  the curve, whatever their order), precision and recall of the predictions with confidence ``>= s``,
  recall's denominator being the number of evaluated ground-truth instances; then an artificial point
  (precision 1, recall 0); no precision envelope (no interpolation);
- AP = Σ_j precision_j · (recall_{j-1} − recall_{j+1}) / 2 with recall_{-1} := recall_0 and recall past the
  artificial point := 0 (the script's ``np.convolve(..., [-0.5, 0, 0.5], 'valid')`` step widths);
- a class with evaluated ground truth but no prediction has AP 0; a class without evaluated ground truth has AP NaN;
  a class with ground truth and predictions but not a single TP or FP (all predictions ignored) has AP 0 (the
  official script would fail with an IndexError there);
- a class's AP is the mean over the nine thresholds ``>= 0.5`` (NaN for a NaN class); AP50 / AP25 are the values
  at 0.5 / 0.25; the overall numbers are ``nanmean`` over classes (all NaN → NaN).

Pooled numbers accumulate the TP/FP lists, hard FN counts and has-GT / has-prediction flags over all scenes before
integrating (the benchmark's number); per-scene numbers run the same evaluation on each scene alone (a scene's AP
is the mean over the classes with evaluated ground truth in it); ``scene_mean`` is the nanmean over scenes of the
per-scene numbers (what the NVSMask3D paper reports: "averages across different scenes at the scene level"). The
top-level ``AP`` / ``AP50`` / ``AP25`` of :func:`evaluate_instances` are its ``headline``'s: the scene mean (the
paper's, on Replica and ScanNet++) or the pooled numbers (ScanNet's benchmark, as OpenMask3D and Open-YOLO 3D report
ScanNet200), both blocks always beside them (:mod:`nvsmask3d.settings.headline`, docs/evaluation.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from nvsmask3d.console import CONSOLE, progress_bar
from nvsmask3d.data.classes import ClassList
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.ap_groups import group_scores
from nvsmask3d.eval.ap_predictions import PredictionsLike, ScenePredictions, as_predictions, dense_to_csr
from nvsmask3d.settings.headline import DEFAULT_HEADLINE, RESULT_KEYS, Headline, check_headline

OVERLAPS: np.ndarray = np.append(np.arange(0.5, 0.95, 0.05), 0.25)
"""IoU thresholds of the benchmark: 0.50, 0.55, …, 0.90 and 0.25 (float64, as the official script builds them)."""
MIN_REGION_SIZE: int = 100
"""Ground-truth instances and predictions with fewer points are ignored / skipped."""
DISTANCE_THRESH: float = float("inf")
"""The official script's distance threshold; with ``inf`` (and ground truth's ``med_dist`` -1) it filters nothing."""

_O50 = np.flatnonzero(np.isclose(OVERLAPS, 0.5))
_O25 = np.flatnonzero(np.isclose(OVERLAPS, 0.25))
_O_AP = np.flatnonzero(~np.isclose(OVERLAPS, 0.25))

__all__ = ["OVERLAPS", "PredictionsLike", "ScenePredictions", "SceneMatches", "ap_matrix", "as_predictions",
           "dense_to_csr", "evaluate_instances", "integrate_ap", "jsonable", "match_scene", "print_ap_table",
           "summarise"]


# --------------------------------------------------------------------------------------------------------------------
# Per-scene association (threshold independent)
# --------------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneMatches:
    """Everything the matching needs about one scene, computed once (threshold independent).

    Ground-truth instances (G, increasing id) and kept predictions (P, sorted by decreasing confidence, stable on
    ties; ``pred_index`` keeps their place in the input, the order the matching walks them in)."""

    gt_ids: np.ndarray  # [G] int64 instance ids (label * 1000 + instance)
    gt_class: np.ndarray  # [G] index into the evaluated classes
    gt_count: np.ndarray  # [G] points
    pred_class: np.ndarray  # [P] index into the evaluated classes
    pred_score: np.ndarray  # [P] float64
    pred_count: np.ndarray  # [P] points
    pred_void: np.ndarray  # [P] points of the prediction on void ground truth
    pred_index: np.ndarray  # [P] row of each kept prediction in the input predictions
    intersection: np.ndarray  # [P, G] int64, zero between different classes
    num_classes: int
    min_region_size: int

    @property
    def gt_evaluated(self) -> np.ndarray:
        """[G] instances that are matched and can be missed: id >= 1000 and at least ``min_region_size`` points."""
        return (self.gt_ids >= 1000) & (self.gt_count >= self.min_region_size)

    @property
    def has_gt(self) -> np.ndarray:
        """[C] whether the scene has an evaluated ground-truth instance of each class."""
        return np.bincount(self.gt_class[self.gt_evaluated], minlength=self.num_classes) > 0

    @property
    def has_pred(self) -> np.ndarray:
        """[C] whether the scene has a kept prediction of each class."""
        return np.bincount(self.pred_class, minlength=self.num_classes) > 0


def match_scene(
    gt_ids: np.ndarray,
    predictions: Optional[PredictionsLike],
    class_ids: Sequence[int],
    ignore: Optional[np.ndarray] = None,
    min_region_size: int = MIN_REGION_SIZE,
) -> SceneMatches:
    """Associate one scene's predictions with its ground truth.

    ``gt_ids`` [N] ints (label_id * 1000 + instance); ``predictions`` masks over the same N points; ``class_ids``
    the evaluated label ids (their order defines class indices); ``ignore`` [N] bool, points removed from ground truth
    and predictions before evaluation. All predictions × ground-truth intersections are one ``bincount`` over
    the masks' (prediction, point) entries keyed by (prediction, instance).
    """
    gt_ids = np.asarray(gt_ids)
    if gt_ids.ndim != 1:
        raise ValueError(f"ground-truth ids must be [N], got shape {gt_ids.shape}")
    gt_ids = gt_ids.astype(np.int64)
    num_points = gt_ids.shape[0]
    preds = as_predictions(predictions, num_points)
    masks = preds.masks
    # Every (prediction, point) entry of the masks: its row and its point (CSR order; duplicates count, as in a
    # product of the matrix).
    entry_row = np.repeat(np.arange(masks.shape[0], dtype=np.int64), np.diff(masks.indptr))
    entry_point = masks.indices.astype(np.int64, copy=False)
    if ignore is not None:
        ignore = np.asarray(ignore).reshape(-1)
        if ignore.shape[0] != num_points:
            raise ValueError(f"ignore mask has {ignore.shape[0]} points, the ground truth {num_points}")
        kept_points = ~ignore.astype(bool)
        keep = np.flatnonzero(kept_points)
        gt_ids = gt_ids[keep]
        on_kept = kept_points[entry_point]
        entry_row = entry_row[on_kept]
        entry_point = (np.cumsum(kept_points) - 1)[entry_point[on_kept]]  # the point's index among the kept ones
    class_ids = np.asarray(class_ids, dtype=np.int64).reshape(-1)
    num_classes = class_ids.shape[0]
    class_sorter = np.argsort(class_ids, kind="stable")
    sorted_class_ids = class_ids[class_sorter]

    def class_index(label_ids: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(is an evaluated class, index into class_ids) of each label id."""
        pos = np.clip(np.searchsorted(sorted_class_ids, label_ids), 0, max(num_classes - 1, 0))
        if num_classes == 0:
            return np.zeros(label_ids.shape, bool), np.zeros(label_ids.shape, np.int64)
        valid = sorted_class_ids[pos] == label_ids
        return valid, class_sorter[pos]

    # Ground-truth instances: distinct non-zero ids whose label is evaluated, in increasing id order.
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

    # Predictions: evaluated label and at least min_region_size points; decreasing confidence (stable).
    pred_valid, pred_cls = class_index(preds.labels)
    pred_count = np.bincount(entry_row, minlength=masks.shape[0]).astype(np.int64)
    kept = np.flatnonzero(pred_valid & (pred_count >= min_region_size))
    kept = kept[np.argsort(-preds.scores[kept], kind="stable")]

    # Intersections as counts of (kept prediction, ground-truth instance) keys over the entries on ground truth.
    rank = np.full(masks.shape[0], -1, np.int64)
    rank[kept] = np.arange(kept.size)
    entry_rank = rank[entry_row]
    counted = entry_rank >= 0
    entry_rank, entry_point = entry_rank[counted], entry_point[counted]
    on = on_gt[entry_point]
    keys = entry_rank[on] * num_gt + col[entry_point[on]]
    intersection = np.bincount(keys, minlength=kept.size * num_gt).astype(np.int64).reshape(kept.size, num_gt)
    pred_class = pred_cls[kept].astype(np.int64)
    intersection[pred_class[:, None] != inst_class[None, :]] = 0
    pred_void = np.bincount(entry_rank[void[entry_point]], minlength=kept.size).astype(np.int64)
    return SceneMatches(
        gt_ids=inst_ids,
        gt_class=inst_class.astype(np.int64),
        gt_count=gt_count,
        pred_class=pred_class,
        pred_score=preds.scores[kept],
        pred_count=pred_count[kept],
        pred_void=pred_void,
        pred_index=kept,
        intersection=intersection,
        num_classes=num_classes,
        min_region_size=int(min_region_size),
    )


# --------------------------------------------------------------------------------------------------------------------
# Matching at one threshold
# --------------------------------------------------------------------------------------------------------------------


def _greedy_assign(
    candidates: np.ndarray, order: Optional[np.ndarray] = None, force_loop: bool = False
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Greedy assignment of predictions (rows, by decreasing confidence, stable) to ground truth (columns, by
    increasing id), as ScanNet's script makes it.

    ``candidates`` [P, G] bool: prediction matches instance (IoU above threshold, instance evaluated).
    ``order`` [P]: each row's position in the prediction file (default: the rows' own order). Each instance in
    turn, among its candidates not yet assigned, assigns the one that comes first in the file (the script's
    ``pred_visited``), gets a true-positive entry with the highest confidence among them (the script keeps
    ``max(cur_score, confidence)``), and every other candidate is a duplicate false positive with its own
    confidence (the script's ``min``), left unassigned.
    Returns ``tp_row`` [G] (the row whose confidence the TP entry of each instance carries, -1 if none) and the
    (row, column) pairs of duplicates."""
    num_pred, num_gt = candidates.shape
    tp_row = np.full(num_gt, -1, np.int64)
    if num_pred == 0 or num_gt == 0:
        return tp_row, np.zeros(0, np.int64), np.zeros(0, np.int64)
    if not force_loop and int(candidates.sum(axis=1).max()) <= 1:
        # No prediction is a candidate of two instances (always so for thresholds >= 0.5): assignments cannot
        # interact, each instance's TP entry carries its most confident candidate and the others are duplicates.
        has = candidates.any(axis=0)
        first = np.argmax(candidates, axis=0)
        tp_row[has] = first[has]
        dup = candidates.copy()
        dup[first[has], np.flatnonzero(has)] = False
        dup_rows, dup_cols = np.nonzero(dup)
        return tp_row, dup_rows.astype(np.int64), dup_cols.astype(np.int64)
    order = np.arange(num_pred) if order is None else np.asarray(order)
    assigned = np.zeros(num_pred, bool)
    dup_rows, dup_cols = [], []
    for g in np.flatnonzero(candidates.any(axis=0)):
        rows = np.flatnonzero(candidates[:, g] & ~assigned)
        if rows.size == 0:
            continue
        tp_row[g] = rows[0]
        assigned[rows[np.argmin(order[rows])]] = True
        dup_rows.append(rows[1:])
        dup_cols.append(np.full(rows.size - 1, g, np.int64))
    if dup_rows:
        return tp_row, np.concatenate(dup_rows).astype(np.int64), np.concatenate(dup_cols)
    return tp_row, np.zeros(0, np.int64), np.zeros(0, np.int64)


def _match_at(scene: SceneMatches, threshold: float, force_loop: bool = False):
    """One scene at one threshold → (entry class [E], entry is-TP [E], entry score [E], hard FN per class [C])."""
    inter = scene.intersection
    union = scene.pred_count[:, None] + scene.gt_count[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(inter > 0, inter / np.maximum(union, 1), 0.0)
    over = (inter > 0) & (iou > threshold)  # [P, G] same class, IoU strictly above the threshold
    evaluated = scene.gt_evaluated
    tp_row, dup_rows, dup_cols = _greedy_assign(
        over & evaluated[None, :], order=scene.pred_index, force_loop=force_loop
    )
    matched = tp_row >= 0
    hard_fn = np.bincount(scene.gt_class[evaluated & ~matched], minlength=scene.num_classes)

    # Predictions matching no instance of their class: false positives unless mostly on void / small / group gt.
    unmatched = ~over.any(axis=1)
    ignored_gt = (scene.gt_ids < 1000).astype(np.int64) + (scene.gt_count < scene.min_region_size).astype(np.int64)
    num_ignore = scene.pred_void + inter @ ignored_gt
    fp = unmatched & (num_ignore / scene.pred_count <= threshold)
    fp_rows = np.flatnonzero(fp)

    entry_class = np.concatenate([scene.gt_class[matched], scene.gt_class[dup_cols], scene.pred_class[fp_rows]])
    entry_true = np.concatenate([np.ones(int(matched.sum())), np.zeros(dup_rows.size + fp_rows.size)])
    entry_score = np.concatenate(
        [scene.pred_score[tp_row[matched]], scene.pred_score[dup_rows], scene.pred_score[fp_rows]]
    )
    return entry_class, entry_true, entry_score, hard_fn


def integrate_ap(y_true: np.ndarray, y_score: np.ndarray, hard_false_negatives: int) -> float:
    """AP of one class at one threshold from its TP/FP entries (1/0 with confidences) and unmatched instance count.

    The benchmark's precision-recall integration (see the module docstring); no entries → 0."""
    y_true = np.asarray(y_true, dtype=np.float64).reshape(-1)
    y_score = np.asarray(y_score, dtype=np.float64).reshape(-1)
    num = y_score.shape[0]
    if num == 0:
        return 0.0
    order = np.argsort(y_score, kind="stable")
    score, true = y_score[order], y_true[order]
    cumsum = np.cumsum(true)
    first = np.flatnonzero(np.r_[True, score[1:] != score[:-1]])  # first index of each distinct score, ascending
    below = np.where(first > 0, cumsum[first - 1], 0.0)  # TPs strictly below each threshold
    tp = cumsum[-1] - below
    fp = num - first - tp
    fn = below + hard_false_negatives
    precision = np.append(tp / (tp + fp), 1.0)
    recall = np.append(tp / (tp + fn), 0.0)
    padded = np.concatenate([recall[:1], recall, [0.0]])
    step = 0.5 * padded[:-2] - 0.5 * padded[2:]
    return float(np.dot(precision, step))


def ap_matrix(
    scenes: Sequence[SceneMatches], num_classes: int, overlaps: np.ndarray = OVERLAPS, force_loop: bool = False
) -> np.ndarray:
    """[C, T] AP of each class at each overlap threshold, pooled over ``scenes`` (NaN: class without ground truth)."""
    has_gt = np.zeros(num_classes, bool)
    has_pred = np.zeros(num_classes, bool)
    for scene in scenes:
        if scene.num_classes != num_classes:
            raise ValueError(f"scene matched against {scene.num_classes} classes, expected {num_classes}")
        has_gt |= scene.has_gt
        has_pred |= scene.has_pred
    out = np.full((num_classes, len(overlaps)), np.nan)
    out[has_gt & ~has_pred] = 0.0
    both = np.flatnonzero(has_gt & has_pred)
    for ti, threshold in enumerate(overlaps):
        parts = [_match_at(scene, float(threshold), force_loop=force_loop) for scene in scenes]
        if not parts:
            continue
        cls = np.concatenate([p[0] for p in parts]).astype(np.int64)
        true = np.concatenate([p[1] for p in parts])
        score = np.concatenate([p[2] for p in parts])
        hard_fn = np.sum([p[3] for p in parts], axis=0)
        order = np.argsort(cls, kind="stable")
        bounds = np.searchsorted(cls[order], np.arange(num_classes + 1))
        for c in both:
            sel = order[bounds[c] : bounds[c + 1]]
            out[c, ti] = integrate_ap(true[sel], score[sel], int(hard_fn[c]))
    return out


# --------------------------------------------------------------------------------------------------------------------
# Summaries
# --------------------------------------------------------------------------------------------------------------------


def _nanmean(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    values = values[~np.isnan(values)]
    return float(values.mean()) if values.size else float("nan")


def summarise(aps: np.ndarray, class_names: Sequence[str]) -> Dict:
    """``{"AP", "AP50", "AP25", "per_class": {name: {"AP", "AP50", "AP25"}}}`` from a [C, T] AP matrix."""
    aps = np.asarray(aps, dtype=np.float64)
    per_class = {}
    for c, name in enumerate(class_names):
        per_class[name] = {
            "AP": float(np.mean(aps[c, _O_AP])),
            "AP50": float(aps[c, _O50[0]]),
            "AP25": float(aps[c, _O25[0]]),
        }
    return {
        "AP": _nanmean(aps[:, _O_AP]),
        "AP50": _nanmean(aps[:, _O50]),
        "AP25": _nanmean(aps[:, _O25]),
        "per_class": per_class,
    }


def _resolve_classes(classes: Union[ClassList, str]) -> ClassList:
    return get_class_list(classes) if isinstance(classes, str) else classes


def evaluate_instances(
    gt_ids: Mapping[str, np.ndarray],
    predictions: Mapping[str, Optional[PredictionsLike]],
    classes: Union[ClassList, str],
    ignore: Optional[Mapping[str, Optional[np.ndarray]]] = None,
    min_region_size: int = MIN_REGION_SIZE,
    headline: Headline = DEFAULT_HEADLINE,
) -> Dict:
    """Instance AP of several scenes: the mean over scenes, pooled (the benchmark's), per class and per scene; the
    ``headline`` one ('scene-mean' or 'pooled') also at the top level.

    ``gt_ids[scene]`` [N] ground-truth ids; ``predictions[scene]`` that scene's predictions, in file order (a scene
    with ground truth but no entry has no predictions; a prediction scene without ground truth is an error);
    ``ignore[scene]`` [N] bool points excluded from the evaluation. Returns fractions in [0, 1] (NaN where undefined)::

        {"headline": 'scene-mean' or 'pooled', which block the top level repeats,
         "AP", "AP50", "AP25":  the headline's (= scene_mean[...] or pooled[...]),
         "scene_mean": {"AP", "AP50", "AP25", "num_scenes"},
         "pooled": {"AP", "AP50", "AP25"},
         "per_class": {name: {"AP", "AP50", "AP25"}}  (pooled over scenes: the benchmark's per-class numbers),
         "per_scene": {scene: {"AP", "AP50", "AP25", "per_class"}},
         "groups": {group: {"AP", "AP50", "AP25"}}  (only for a class list with groups, e.g. ScanNet200's head /
                   common / tail: the mean of the group's pooled per-class values, :mod:`nvsmask3d.eval.ap_groups`)}

    A scene's AP is the mean over the classes with an evaluated ground-truth instance in that scene (the others are
    NaN there: a scene's false positives of classes absent from its ground truth do not lower its AP, while they
    lower the pooled AP); the scene mean is the mean over the scenes whose AP is defined (``num_scenes`` of them: a
    scene without any evaluated ground-truth instance is left out). With one scene, scene mean and pooled agree.
    """
    classes = _resolve_classes(classes)
    check_headline(headline, "headline")
    extra = sorted(set(predictions) - set(gt_ids))
    if extra:
        raise ValueError(f"predictions for scene(s) without ground truth: {', '.join(extra)}")
    ignore = ignore or {}
    scenes = sorted(gt_ids)
    matches = {}
    with progress_bar("matching instances", unit="scenes", disable=len(scenes) < 2) as bar:
        task = bar.add_task("scenes", total=len(scenes))
        for s in scenes:
            matches[s] = match_scene(gt_ids[s], predictions.get(s), classes.eval_ids, ignore.get(s), min_region_size)
            bar.advance(task)
    num_classes = len(classes.eval_ids)
    pooled = summarise(ap_matrix([matches[s] for s in scenes], num_classes), classes.eval_names)
    per_scene = {s: summarise(ap_matrix([matches[s]], num_classes), classes.eval_names) for s in scenes}
    scene_mean: Dict = {key: _nanmean([per_scene[s][key] for s in scenes]) for key in ("AP", "AP50", "AP25")}
    scene_mean["num_scenes"] = int(sum(not np.isnan(per_scene[s]["AP"]) for s in scenes))
    blocks = {"scene_mean": scene_mean, "pooled": {key: pooled[key] for key in ("AP", "AP50", "AP25")}}
    lead = blocks[RESULT_KEYS[headline]]
    out = {
        "headline": headline,
        **{key: lead[key] for key in ("AP", "AP50", "AP25")},
        **blocks,
        "per_class": pooled["per_class"],
        "per_scene": per_scene,
    }
    if classes.groups:
        out["groups"] = group_scores(pooled["per_class"], classes)
    return out


def jsonable(results: Dict) -> Dict:
    """A copy of ``results`` with NaN replaced by ``None`` (strict JSON has no NaN)."""
    if isinstance(results, dict):
        return {k: jsonable(v) for k, v in results.items()}
    if isinstance(results, float) and np.isnan(results):
        return None
    return results


# --------------------------------------------------------------------------------------------------------------------
# Table
# --------------------------------------------------------------------------------------------------------------------


def _fmt(value: Optional[float]) -> str:
    if value is None or np.isnan(value):
        return "[dim]–[/dim]"
    return f"{100.0 * value:.1f}"


def print_ap_table(
    results: Dict,
    console: Optional[Console] = None,
    title: str = "Instance segmentation AP (%)",
    show_scenes: bool = True,
) -> None:
    """Print per-class AP / AP50 / AP25 (pooled over scenes), with several scenes a per-scene table, and the two
    labelled summaries: the scene mean (as the paper reports) and the pooled numbers (the benchmark's), the one of
    ``results["headline"]`` marked "(headline)" and in bold, and a line under the table naming it (with
    ``results["headline_note"]`` when there is one).
    """
    console = console or CONSOLE
    keys = ("AP", "AP50", "AP25")
    per_scene = results.get("per_scene", {})
    several = len(per_scene) > 1
    pooled = results.get("pooled", results)
    mean = results.get("scene_mean", results)
    if show_scenes and several:
        scenes = Table(title="Per scene (%)")
        scenes.add_column("scene")
        for key in keys:
            scenes.add_column(key, justify="right")
        for scene, vals in per_scene.items():
            scenes.add_row(escape(scene), *(_fmt(vals.get(k)) for k in keys))
        scenes.add_section()
        scenes.add_row("[bold]mean over scenes[/bold]", *(f"[bold]{_fmt(mean.get(k))}[/bold]" for k in keys))
        console.print(scenes)
    table = Table(title=title, show_footer=False)
    table.add_column("per class, pooled over scenes" if several else "class")
    for key in keys:
        table.add_column(key, justify="right")
    for name, vals in results.get("per_class", {}).items():
        table.add_row(escape(name), *(_fmt(vals.get(k)) for k in keys))
    table.add_section()
    n = mean.get("num_scenes", len(per_scene))
    headline = results.get("headline", DEFAULT_HEADLINE)
    rows = {"scene-mean": (f"scene mean, {n} scene{'' if n == 1 else 's'}", mean),
            "pooled": ("pooled over scenes (benchmark)" if several else "pooled (benchmark)", pooled)}
    for name, (label, vals) in rows.items():  # the headline's in bold
        b, e = ("[bold]", "[/bold]") if name == headline else ("", "")
        table.add_row(f"{b}{label}{' (headline)' * (name == headline)}{e}", *(f"{b}{_fmt(vals.get(k))}{e}" for k in keys))
    for group, vals in (results.get("groups") or {}).items():  # ScanNet200's head / common / tail
        table.add_row(f"{escape(group)} classes (pooled)", *(_fmt(vals.get(k)) for k in keys))
    console.print(table)
    lead, note = "the scene mean" if headline == "scene-mean" else "pooled over scenes", results.get("headline_note")
    console.print(f"headline: {lead} (results.{RESULT_KEYS[headline]})" + (f"; {escape(note)}" if note else ""),
                  highlight=False)
