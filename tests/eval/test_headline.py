"""The headline each dataset's literature uses, through the evaluation's own path (settings resolved from the
dataset profile → score_results → results.json → the printed table): ScanNet200 leads with the AP pooled over
scenes (equal to the official script's arithmetic), Replica with the mean of the per-scene APs; both blocks are
always there."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers.scannet_ap_reference import random_scannet200_scene, reference_ap, reference_summary
from rich.console import Console

from nvsmask3d.datasets.registry import get_class_list, get_profile
from nvsmask3d.eval.ap import print_ap_table
from nvsmask3d.eval.labelling import SceneResult, score_results
from nvsmask3d.eval.report import results_report
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.run import resolve_run_settings

KEYS = ("AP", "AP50", "AP25")


def _results(dataset: str, scenes, options: EvalConfig):
    """One SceneResult per scene, with the RunSettings the scene's dataset profile and ``options`` resolve to."""
    profile = get_profile(dataset)
    settings = resolve_run_settings(options, profile.defaults, profile.name, has_sensor_depth=True)
    out = []
    for name, (gt, preds) in scenes.items():
        masks = torch.from_numpy(np.stack([m for m, _, _ in preds]))
        out.append(SceneResult(name=name, dataset=profile.name, masks=masks,
                               label_ids=torch.tensor([lab for _, lab, _ in preds]),
                               scores=torch.tensor([c for _, _, c in preds], dtype=torch.float64),
                               num_proposals=len(preds), dropped_no_view=0, gt_ids=torch.from_numpy(gt),
                               ignore_path=None, settings=settings))
    return out


def _report(results, options: EvalConfig, classes):
    scores = score_results(results, classes)
    report = results_report(results, scores, options, ClipConfig(), [r.name for r in results], False)
    return json.loads(json.dumps(report))  # as results.json holds it


def _scannet200_scenes(seed: int):
    rng = np.random.default_rng(seed)
    classes = get_class_list("scannet200")
    return classes, {f"scene{k:04d}_00": random_scannet200_scene(classes, rng) for k in range(3)}


@pytest.mark.parametrize("seed", [0, 1])
def test_scannet200_leads_with_the_pooled_ap_of_the_official_arithmetic(seed):
    classes, scenes = _scannet200_scenes(seed)
    expected = reference_summary(reference_ap(scenes, classes.eval_ids), classes.eval_names, classes.groups)
    options = EvalConfig()
    report = _report(_results("scannet200", scenes, options), options, classes)
    res = report["results"]
    assert res["headline"] == "pooled"
    assert report["headline"].startswith("pooled: results.AP / AP50 / AP25 are results.pooled")
    for key in KEYS:
        assert abs(res[key] - expected[key]) <= 1e-6
        assert res[key] == res["pooled"][key]
    # the scene mean is there too, and differs here (so the case tells the two apart)
    per_scene = [reference_summary(reference_ap({s: v}, classes.eval_ids), classes.eval_names, {})["AP"]
                 for s, v in scenes.items()]
    assert abs(res["scene_mean"]["AP"] - float(np.nanmean(per_scene))) <= 1e-6
    assert abs(res["scene_mean"]["AP"] - res["pooled"]["AP"]) > 1e-3
    settings = report["scenes"]["scene0000_00"]["settings"]
    assert (settings["headline"], settings["sources"]["headline"]) == ("pooled", "dataset")
    assert report["config"]["headline"] == "pooled"


def test_headline_option_overrides_the_dataset_and_is_recorded():
    classes, scenes = _scannet200_scenes(0)
    options = EvalConfig(headline="scene-mean")
    report = _report(_results("scannet200", scenes, options), options, classes)
    res = report["results"]
    assert res["headline"] == "scene-mean" and res["AP"] == res["scene_mean"]["AP"] != res["pooled"]["AP"]
    assert report["scenes"]["scene0001_00"]["settings"]["sources"]["headline"] == "option"


def _replica_scenes():
    """The two-scene case of tests/eval/test_ap.py's test_pooled_and_per_scene_differ with two Replica classes:
    scene mean 13/16, pooled 43/48 (per scene 1 and 5/8)."""
    classes = get_class_list("replica")
    chair, table = classes.eval_ids[0], classes.eval_ids[1]
    n = 1000

    def span(a, b):
        mask = np.zeros(n, bool)
        mask[a:b] = True
        return mask

    gt_a = np.zeros(n, np.int64)
    gt_a[:200] = chair * 1000 + 1
    gt_b = np.zeros(n, np.int64)
    gt_b[:200], gt_b[400:600] = chair * 1000 + 1, table * 1000 + 1
    return classes, {"a": (gt_a, [(span(0, 200), chair, 0.9)]),
                     "b": (gt_b, [(span(0, 200), chair, 0.5), (span(400, 600), chair, 0.7),
                                  (span(400, 600), table, 0.99)])}


def test_replica_leads_with_the_scene_mean():
    classes, scenes = _replica_scenes()
    options = EvalConfig()
    report = _report(_results("replica", scenes, options), options, classes)
    res = report["results"]
    assert res["headline"] == "scene-mean"
    assert report["headline"].startswith("scene-mean: results.AP / AP50 / AP25 are results.scene_mean")
    assert res["AP"] == pytest.approx(13 / 16, abs=1e-12) and res["AP"] == res["scene_mean"]["AP"]
    assert res["pooled"]["AP"] == pytest.approx(43 / 48, abs=1e-12)


def test_the_printed_table_names_the_headline():
    classes, scenes = _scannet200_scenes(0)
    scores = score_results(_results("scannet200", scenes, EvalConfig()), classes)
    console = Console(width=160, record=True)
    print_ap_table(scores, console)
    lines = console.export_text().splitlines()
    lead = next(ln for ln in lines if "(headline)" in ln)
    assert "pooled over scenes (benchmark) (headline)" in lead
    assert [c.strip() for c in lead.split("│")[-4:-1]] == [f"{100 * scores['pooled'][k]:.1f}" for k in KEYS]
    assert any("scene mean, 3 scenes" in ln and "(headline)" not in ln for ln in lines)
    assert lines[-1] == "headline: pooled over scenes (results.pooled)"


def test_scenes_of_different_headlines_lead_with_the_scene_mean_and_say_so():
    classes, scenes = _scannet200_scenes(1)
    results = _results("scannet200", scenes, EvalConfig())
    results[0].settings = resolve_run_settings(EvalConfig(headline="scene-mean"), get_profile("scannet200").defaults,
                                               "scannet200", True)
    scores = score_results(results, classes)
    assert scores["headline"] == "scene-mean" and scores["AP"] == scores["scene_mean"]["AP"]
    assert "different headlines" in scores["headline_note"]
    report = results_report(results, scores, EvalConfig(), ClipConfig(), [], False)
    assert report["headline"].startswith("scene-mean:") and "different headlines" in report["headline"]
    console = Console(width=160, record=True)
    print_ap_table(scores, console)
    assert "the scene mean leads" in console.export_text().splitlines()[-1]
