"""A plain, loop-by-loop statement of the arithmetic of ScanNet's instance evaluation
(``BenchmarkScripts/3d_evaluation/evaluate_semantic_instance.py`` with ``util_3d.get_instances``), written for the
tests to compare the vectorised evaluation against: no shared code, no vectorisation, one scene and one prediction
at a time.

Input per scene: ground-truth ids [N] (label_id * 1000 + instance) and predictions as (mask [N] bool, label id,
confidence) in file order. Output: per class the AP at every threshold (pooled over the scenes), and the overall
numbers (nanmean over classes) and the ScanNet200 group means (mean over a group's classes with a defined value).
"""

from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import numpy as np

THRESHOLDS = list(np.append(np.arange(0.5, 0.95, 0.05), 0.25))
MIN_SIZE = 100


def _instances(gt: np.ndarray, valid_ids: Sequence[int]) -> List[dict]:
    """Ground-truth instances of the valid classes, by increasing id (as ``np.unique`` lists them)."""
    out = []
    for inst in np.unique(gt):
        if inst == 0 or inst // 1000 not in valid_ids:
            continue
        out.append({"id": int(inst), "label": int(inst // 1000), "size": int((gt == inst).sum()), "preds": []})
    return out


def _scene(gt: np.ndarray, preds: Sequence[Tuple[np.ndarray, int, float]], valid_ids: Sequence[int], key: str):
    """The per-scene association: instances with their overlapping predictions and predictions with theirs."""
    instances = _instances(gt, valid_ids)
    void = ~np.isin(gt // 1000, list(valid_ids))
    kept = []
    for k, (mask, label, conf) in enumerate(preds):
        mask = np.asarray(mask) != 0
        if label not in valid_ids or mask.sum() < MIN_SIZE:
            continue
        p = {"name": f"{key}/{k}", "label": int(label), "size": int(mask.sum()), "conf": float(conf),
             "void": int((mask & void).sum()), "gts": []}
        for g in instances:
            if g["label"] != label:
                continue
            inter = int(((gt == g["id"]) & mask).sum())
            if inter > 0:
                g["preds"].append((p, inter))
                p["gts"].append((g, inter))
        kept.append(p)
    return instances, kept


def _ap(y_true: List[float], y_score: List[float], hard_fn: int) -> float:
    if not y_true:
        return 0.0  # the script would stop here (every prediction ignored); the evaluation calls it 0
    true, score = np.array(y_true), np.array(y_score)
    precision, recall = [], []
    for s in sorted(set(score.tolist())):
        tp = float(true[score >= s].sum())
        fp = float((score >= s).sum()) - tp
        fn = float(true[score < s].sum()) + hard_fn
        precision.append(tp / (tp + fp))
        recall.append(tp / (tp + fn))
    precision.append(1.0)
    recall.append(0.0)
    total = 0.0
    for j, p in enumerate(precision):
        before = recall[j - 1] if j > 0 else recall[0]
        after = recall[j + 1] if j + 1 < len(recall) else 0.0
        total += p * (before - after) / 2.0
    return total


def reference_ap(scenes: Dict[str, Tuple[np.ndarray, Sequence[Tuple[np.ndarray, int, float]]]],
                 valid_ids: Sequence[int]) -> np.ndarray:
    """[C, T] AP per valid class and threshold (``THRESHOLDS``), pooled over ``scenes`` (NaN: no ground truth)."""
    valid_ids = [int(i) for i in valid_ids]
    assoc = {key: _scene(gt, preds, valid_ids, key) for key, (gt, preds) in scenes.items()}
    out = np.zeros((len(valid_ids), len(THRESHOLDS)))
    for ti, th in enumerate(THRESHOLDS):
        visited = {p["name"]: False for _, kept in assoc.values() for p in kept}
        for ci, label in enumerate(valid_ids):
            y_true: List[float] = []
            y_score: List[float] = []
            hard_fn = 0
            has_gt = has_pred = False
            for instances, kept in assoc.values():
                gts = [g for g in instances if g["label"] == label and g["id"] >= 1000 and g["size"] >= MIN_SIZE]
                mine = [p for p in kept if p["label"] == label]
                has_gt |= bool(gts)
                has_pred |= bool(mine)
                for g in gts:
                    best = None  # the confidence of the instance's true positive
                    for p, inter in g["preds"]:
                        if visited[p["name"]]:
                            continue
                        if inter / (g["size"] + p["size"] - inter) <= th:
                            continue
                        if best is None:
                            best = p["conf"]
                            visited[p["name"]] = True
                        else:  # a second match: the lower confidence is a false positive
                            y_true.append(0.0)
                            y_score.append(min(best, p["conf"]))
                            best = max(best, p["conf"])
                    if best is None:
                        hard_fn += 1
                    else:
                        y_true.append(1.0)
                        y_score.append(best)
                for p in mine:
                    if any(inter / (g["size"] + p["size"] - inter) > th for g, inter in p["gts"]):
                        continue
                    ignored = p["void"]
                    for g, inter in p["gts"]:
                        if g["id"] < 1000:
                            ignored += inter
                        if g["size"] < MIN_SIZE:
                            ignored += inter
                    if ignored / p["size"] <= th:
                        y_true.append(0.0)
                        y_score.append(p["conf"])
            if has_gt and has_pred:
                out[ci, ti] = _ap(y_true, y_score, hard_fn)
            elif has_gt:
                out[ci, ti] = 0.0
            else:
                out[ci, ti] = float("nan")
    return out


def _nanmean(values) -> float:
    values = [v for v in np.asarray(values, dtype=float).ravel() if not np.isnan(v)]
    return float(np.mean(values)) if values else float("nan")


def reference_summary(aps: np.ndarray, names: Sequence[str], groups: Dict[str, Sequence[str]]) -> Dict:
    """Overall AP / AP50 / AP25 (nanmean over classes), per class, and per group, from a [C, T] matrix."""
    i50 = [i for i, t in enumerate(THRESHOLDS) if np.isclose(t, 0.5)][0]
    i25 = [i for i, t in enumerate(THRESHOLDS) if np.isclose(t, 0.25)][0]
    main = [i for i, t in enumerate(THRESHOLDS) if not np.isclose(t, 0.25)]
    per_class = {n: {"AP": float(np.mean(aps[c, main])), "AP50": float(aps[c, i50]), "AP25": float(aps[c, i25])}
                 for c, n in enumerate(names)}
    out = {"AP": _nanmean(aps[:, main]), "AP50": _nanmean(aps[:, i50]), "AP25": _nanmean(aps[:, i25]),
           "per_class": per_class, "groups": {}}
    for group, members in groups.items():
        inside = [n for n in members if n in per_class]
        out["groups"][group] = {k: _nanmean([per_class[n][k] for n in inside]) for k in ("AP", "AP50", "AP25")}
    return out


def random_scannet200_scene(classes, rng: np.random.Generator, n: int = 4000):
    """One random scene of ScanNet200's class list ``classes``: ground truth of a dozen instances of classes drawn
    from every group (with wall / floor / unknown labels as void and some instances under 100 points), and
    predictions: jittered copies, duplicates, wrong labels, small ones, random blobs, with tied confidences.
    Returns (gt [n] label_id·1000+instance, [(mask [n] bool, label id, confidence)])."""
    picks = [g for g in classes.groups.values()]
    labels = [classes.name_to_id[str(rng.choice(group))] for group in picks for _ in range(3)]
    gt = np.zeros(n, np.int64)
    order = rng.permutation(n)
    start = 0
    for k, label in enumerate(labels + [1, 3, 999]):  # wall, floor and an id outside the list: void
        size = int(rng.choice([60, 150, 250, 400]))
        gt[order[start:start + size]] = label * 1000 + k + 1
        start += size
    preds = []
    for inst in np.unique(gt[gt > 0]):
        mask = gt == inst
        for _ in range(int(rng.integers(0, 3))):
            jitter = mask.copy()
            flip = rng.random(n) < rng.choice([0.02, 0.1, 0.3])
            jitter[flip & mask] = False
            jitter[flip & ~mask & (rng.random(n) < 0.05)] = True
            label = int(inst // 1000) if rng.random() < 0.8 else int(rng.choice(classes.eval_ids))
            preds.append((jitter, label, float(rng.choice([0.3, 0.5, 0.5, 0.9, rng.random()]))))
    for _ in range(4):  # blobs anywhere, some too small to count
        blob = rng.random(n) < rng.choice([0.01, 0.05])
        preds.append((blob, int(rng.choice(labels)), float(rng.random())))
    rng.shuffle(preds)
    return gt, preds
