"""results.json records the resolved settings of every dataset: the profile's top-k and δ, never null."""

from __future__ import annotations

import json

import pytest
import torch

from nvsmask3d.datasets.registry import get_profile, profile_names
from nvsmask3d.eval.labelling import SceneResult
from nvsmask3d.eval.report import results_report, settings_line
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.run import resolve_run_settings


def _result(dataset: str, options: EvalConfig) -> SceneResult:
    profile = get_profile(dataset)
    return SceneResult(name="s0", dataset=profile.name, masks=torch.zeros(1, 4, dtype=torch.bool),
                       label_ids=torch.zeros(1, dtype=torch.long), scores=torch.ones(1), num_proposals=1,
                       dropped_no_view=0, gt_ids=None, ignore_path=None,
                       settings=resolve_run_settings(options, profile.defaults, profile.name, True))


@pytest.mark.parametrize("dataset", profile_names())
def test_results_json_carries_the_datasets_top_k_and_depth_threshold(dataset: str) -> None:
    defaults = get_profile(dataset).defaults
    options = EvalConfig()
    report = json.loads(json.dumps(results_report([_result(dataset, options)], None, options,
                                                  ClipConfig(device="cpu"), ["s0"], False)))
    config, settings = report["config"], report["scenes"]["s0"]["settings"]
    assert (config["top_k"], config["depth_threshold"]) == (defaults.top_k, defaults.depth_tolerance)
    assert (settings["top_k"], settings["depth_threshold"]) == (defaults.top_k, defaults.depth_tolerance)
    assert config["sources"]["top_k"] == config["sources"]["depth_threshold"] == "dataset"
    assert config["clip"]["precision"] == "fp32"  # "auto" as it ran on the CPU
    # None is a value only where it means "none" (no template, vocabulary, SAM checkpoint or proposal filter),
    # never "the dataset's default"
    off = ("template", "vocabulary", "sam_checkpoint", "proposal_score_min", "proposal_min_points", "proposal_nms_iou",
           "proposal_max_count", "proposal_dbscan_eps")
    assert None not in [settings[k] for k in settings if k not in off]


def test_an_option_is_recorded_as_an_option() -> None:
    options = EvalConfig(top_k=7)
    result = _result("replica", options)
    report = results_report([result], None, options, ClipConfig(device="cpu"), ["s0"], False)
    assert report["config"]["top_k"] == 7 and report["config"]["sources"]["top_k"] == "option"
    delta = get_profile("replica").defaults.depth_tolerance
    assert settings_line([result]) == f"settings: top-k 7, δ {delta} (δ from the replica defaults)"


def test_a_delta_scaled_to_the_scene_is_recorded_and_printed_with_its_metres() -> None:
    options = EvalConfig()
    profile = get_profile("capture")
    settings = resolve_run_settings(options, profile.defaults, "capture", False, unit_scale=0.8)
    result = SceneResult(name="s0", dataset="capture", masks=torch.zeros(1, 4, dtype=torch.bool),
                         label_ids=torch.zeros(1, dtype=torch.long), scores=torch.ones(1), num_proposals=1,
                         dropped_no_view=0, gt_ids=None, ignore_path=None, settings=settings)
    report = json.loads(json.dumps(results_report([result], None, options, ClipConfig(device="cpu"), ["s0"], False)))
    config = report["config"]
    assert (config["depth_threshold"], config["unit_scale"], config["sources"]["depth_threshold"]) == (
        pytest.approx(0.04), 0.8, "scene")
    assert report["scenes"]["s0"]["settings"]["unit_scale"] == 0.8
    assert settings_line([result]) == (
        "settings: top-k 5, δ 0.04 (top-k from the capture defaults) (δ: 0.05 m in the scene's unit, 1 m = 0.8 "
        "units, from its median camera-to-point distance: docs/capture.md#scene-units)")


def test_the_anchors_departures_reach_results_json() -> None:
    """--view-score, --clip-input, --unseen and --sam-reference-crops are recorded in config and every scene's
    settings, the paper's values by default."""
    paper = resolve_run_settings(EvalConfig(), get_profile("replica").defaults, "replica", True)
    assert (paper.view_score, paper.clip_input, paper.unseen, paper.sam_reference_crops) == (
        "points", "stretch", "drop", "all")
    options = EvalConfig(view_score="pixels", clip_input="center-crop", unseen="class0", sam_reference_crops="last-k")
    report = json.loads(json.dumps(results_report([_result("replica", options)], None, options,
                                                  ClipConfig(device="cpu"), ["s0"], False)))
    expected = {"view_score": "pixels", "clip_input": "center-crop", "unseen": "class0", "sam_reference_crops": "last-k"}
    for where in (report["config"], report["scenes"]["s0"]["settings"]):
        assert {k: where[k] for k in expected} == expected
    assert report["scenes"]["s0"]["unseen_class0"] == 0
