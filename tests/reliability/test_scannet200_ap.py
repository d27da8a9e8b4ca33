"""ScanNet200 AP (overall, per class, head / common / tail) on random scenes against a loop-by-loop statement of
the official script's arithmetic (tests/helpers/scannet_ap_reference.py), and the groups in the printed table."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers.scannet_ap_reference import THRESHOLDS, random_scannet200_scene, reference_ap, reference_summary
from rich.console import Console

from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.ap import OVERLAPS, ScenePredictions, evaluate_instances, print_ap_table

CLASSES = get_class_list("scannet200")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_scannet200_ap_equals_the_official_arithmetic(seed):
    rng = np.random.default_rng(seed)
    scenes = {f"scene{k:04d}_00": random_scannet200_scene(CLASSES, rng) for k in range(3)}
    expected = reference_summary(reference_ap(scenes, CLASSES.eval_ids), CLASSES.eval_names, CLASSES.groups)
    predictions = {s: ScenePredictions(np.stack([m for m, _, _ in p]), np.array([lab for _, lab, _ in p]),
                                       np.array([c for _, _, c in p], dtype=np.float64))
                   for s, (_, p) in scenes.items()}
    got = evaluate_instances({s: gt for s, (gt, _) in scenes.items()}, predictions, CLASSES)

    assert np.allclose(OVERLAPS, THRESHOLDS, rtol=0, atol=0)
    defined = [n for n in CLASSES.eval_names if not math.isnan(expected["per_class"][n]["AP"])]
    assert len(defined) >= 6  # the case exercises classes of every group
    for name in CLASSES.eval_names:
        for key in ("AP", "AP50", "AP25"):
            want, have = expected["per_class"][name][key], got["per_class"][name][key]
            assert (math.isnan(want) and math.isnan(have)) or abs(want - have) <= 1e-6, (name, key, want, have)
    for key in ("AP", "AP50", "AP25"):
        assert abs(got["pooled"][key] - expected[key]) <= 1e-6
    assert list(got["groups"]) == ["head", "common", "tail"]
    for group in ("head", "common", "tail"):
        for key in ("AP", "AP50", "AP25"):
            want, have = expected["groups"][group][key], got["groups"][group][key]
            assert not math.isnan(want) and abs(want - have) <= 1e-6, (group, key, want, have)


def test_a_group_without_ground_truth_is_nan_and_lists_without_groups_have_no_key():
    n = 300
    gt = np.zeros(n, np.int64)
    gt[:150] = CLASSES.name_to_id["chair"] * 1000 + 1  # head class only
    preds = ScenePredictions(np.array([gt > 0]), np.array([CLASSES.name_to_id["chair"]]), np.array([1.0]))
    got = evaluate_instances({"s": gt}, {"s": preds}, CLASSES)
    assert got["groups"]["head"] == {"AP": 1.0, "AP50": 1.0, "AP25": 1.0}
    assert all(math.isnan(v) for g in ("common", "tail") for v in got["groups"][g].values())
    assert "groups" not in evaluate_instances({"s": gt}, {"s": preds}, "scannet20")


def test_the_printed_table_has_the_group_rows():
    n = 300
    gt = np.zeros(n, np.int64)
    gt[:150] = CLASSES.name_to_id["chair"] * 1000 + 1
    preds = ScenePredictions(np.array([gt > 0]), np.array([CLASSES.name_to_id["chair"]]), np.array([1.0]))
    console = Console(record=True, width=120)
    print_ap_table(evaluate_instances({"s": gt}, {"s": preds}, CLASSES), console)
    text = console.export_text()
    rows = [[cell.strip() for cell in line.split("│")[1:-1]] for line in text.splitlines() if "(pooled)" in line]
    assert rows == [["head classes (pooled)", "100.0", "100.0", "100.0"], ["common classes (pooled)", "–", "–", "–"],
                    ["tail classes (pooled)", "–", "–", "–"]]
