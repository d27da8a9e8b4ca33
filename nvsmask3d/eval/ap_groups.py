"""AP over named groups of classes (ScanNet200's head, common and tail), beside the overall AP.

A group's AP / AP50 / AP25 is the mean of the per-class values (pooled over scenes, the benchmark's per-class
numbers) of the group's *evaluated* classes, classes without ground truth in the evaluated scenes (NaN) left out,
as OpenMask3D's ScanNet200 evaluation reports its head / common / tail rows. A group with no class defined is NaN.
"""

from __future__ import annotations

from typing import Dict, Mapping, Sequence

import numpy as np

from nvsmask3d.data.classes import ClassList

KEYS = ("AP", "AP50", "AP25")


def _nanmean(values: Sequence[float]) -> float:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    values = values[~np.isnan(values)]
    return float(values.mean()) if values.size else float("nan")


def group_scores(per_class: Mapping[str, Mapping[str, float]], classes: ClassList) -> Dict[str, Dict[str, float]]:
    """``{group: {"AP", "AP50", "AP25"}}`` for each of ``classes.groups`` (in its order; empty without groups).

    Args:
        per_class: ``{class name: {"AP", "AP50", "AP25"}}`` over the evaluated classes (NaN: no ground truth).
        classes: the class list (its ``groups``).
    """
    evaluated = set(classes.eval_names)
    out: Dict[str, Dict[str, float]] = {}
    for group, members in classes.groups.items():
        names = [n for n in members if n in evaluated and n in per_class]
        out[group] = {key: _nanmean([per_class[n][key] for n in names]) for key in KEYS}
    return out
