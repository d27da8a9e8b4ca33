"""RunSettings: every value concrete, each dataset-dependent one recorded with where it came from."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap

import pytest

from nvsmask3d.data.scene_metadata import DatasetDefaults
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.run import RunSettings, resolve_run_settings

REPLICA = DatasetDefaults(depth_tolerance=0.4, top_k=15, class_list="replica")
SCANNETPP = DatasetDefaults(depth_tolerance=0.05, top_k=5, class_list="scannetpp", export_format="scannetpp")


@pytest.mark.parametrize("defaults,k,delta", [(REPLICA, 15, 0.4), (SCANNETPP, 5, 0.05)])
def test_the_dataset_fills_what_the_options_leave_open(defaults, k, delta):
    s = resolve_run_settings(EvalConfig(), defaults, "ds", has_sensor_depth=True)
    assert (s.top_k, s.depth_threshold, s.depth_source, s.class_list) == (k, delta, "sensor", defaults.class_list)
    dataset = {k for k, v in s.sources.items() if v == "dataset"}
    assert dataset == {"top_k", "depth_threshold", "depth_source", "class_list", "headline"}
    assert set(s.sources.values()) == {"dataset", "protocol"}  # the rest is the paper's protocol
    assert None not in (s.top_k, s.depth_threshold, s.depth_source)


def test_an_option_wins_and_is_recorded_as_such():
    s = resolve_run_settings(EvalConfig(top_k=7, depth_threshold=0.1, depth_source="rendered"), REPLICA, "replica",
                             has_sensor_depth=True)
    assert (s.top_k, s.depth_threshold, s.depth_source) == (7, 0.1, "rendered")
    assert s.sources["top_k"] == s.sources["depth_threshold"] == s.sources["depth_source"] == "option"


@pytest.mark.parametrize("name,headline", [("replica", "scene-mean"), ("scannetpp", "scene-mean"),
                                           ("capture", "scene-mean"), ("scannet", "pooled"), ("scannet200", "pooled")])
def test_the_headline_is_the_datasets_literatures(name, headline):
    from nvsmask3d.datasets.registry import get_profile

    profile = get_profile(name)
    assert profile.headline == profile.defaults.headline == headline
    s = resolve_run_settings(EvalConfig(), profile.defaults, name, True)
    assert (s.headline, s.sources["headline"]) == (headline, "dataset")
    other = "pooled" if headline == "scene-mean" else "scene-mean"
    s = resolve_run_settings(EvalConfig(headline=other), profile.defaults, name, True)
    assert (s.headline, s.sources["headline"], s.record()["headline"]) == (other, "option", other)


def test_an_unknown_headline_is_one_line():
    from nvsmask3d.console import UserInputError

    with pytest.raises(UserInputError, match="--headline must be one of scene-mean, pooled, got 'median'"):
        EvalConfig(headline="median").validate()  # type: ignore[arg-type]


def test_a_scene_not_in_metres_scales_the_metre_lengths_and_an_option_still_wins():
    # 1 m = 2.5 units: δ 0.05 m -> 0.125 (source 'scene'); OpenMask3D's δ 0.2 and DBSCAN radius 0.95 -> 0.5, 2.375
    s = resolve_run_settings(EvalConfig(), SCANNETPP, "capture", True, unit_scale=2.5)
    assert (s.depth_threshold, s.sources["depth_threshold"], s.unit_scale) == (0.125, "scene", 2.5)
    assert s.record()["unit_scale"] == 2.5 and s.record()["sources"]["depth_threshold"] == "scene"
    s = resolve_run_settings(EvalConfig(protocol="openmask3d"), SCANNETPP, "capture", True, unit_scale=2.5)
    assert (s.depth_threshold, s.proposal_dbscan_eps) == (0.5, 2.375)
    assert s.sources["depth_threshold"] == s.sources["proposal_dbscan_eps"] == "scene"
    s = resolve_run_settings(EvalConfig(depth_threshold=0.3, proposal_dbscan_eps=0.1), SCANNETPP, "capture", True,
                             unit_scale=2.5)
    assert (s.depth_threshold, s.proposal_dbscan_eps, s.unit_scale) == (0.3, 0.1, 2.5)
    assert s.sources["depth_threshold"] == s.sources["proposal_dbscan_eps"] == "option"
    s = resolve_run_settings(EvalConfig(), SCANNETPP, "scannetpp", True)  # metres: as given, unit_scale 1
    assert (s.depth_threshold, s.sources["depth_threshold"], s.unit_scale) == (0.05, "dataset", 1.0)


def test_the_occlusion_tolerance_follows_the_scene_unit():
    from nvsmask3d.nvs.views import views_config

    metres = views_config(resolve_run_settings(EvalConfig(), SCANNETPP, "scannetpp", True))
    scaled = views_config(resolve_run_settings(EvalConfig(), SCANNETPP, "capture", True, unit_scale=2.5))
    assert (metres.prompts.occlusion_abs_tol, scaled.prompts.occlusion_abs_tol) == (0.05, 0.125)
    assert (metres.visibility.delta, scaled.visibility.delta) == (0.05, 0.125)


def test_without_sensor_depth_depth_is_rendered():
    assert resolve_run_settings(EvalConfig(), REPLICA, "capture", has_sensor_depth=False).depth_source == "rendered"


def test_a_vocabulary_replaces_the_class_list():
    s = resolve_run_settings(EvalConfig(vocabulary="chair, lamp"), REPLICA, "replica", True, ("chair", "lamp"))
    assert s.class_list == "vocabulary" and s.vocabulary == ("chair", "lamp") and s.sources["class_list"] == "option"
    assert s.record()["vocabulary"] == ["chair", "lamp"]


def test_sam_implies_multi_level_crops_and_its_checkpoint_only_with_sam(tmp_path):
    assert resolve_run_settings(EvalConfig(sam_checkpoint=tmp_path / "s.pth"), REPLICA, "r", True).sam_checkpoint is None
    s = resolve_run_settings(EvalConfig(sam=True, sam_checkpoint=tmp_path / "s.pth"), REPLICA, "r", True)
    assert s.multi_level and s.sam_checkpoint == str(tmp_path / "s.pth")


def test_the_record_holds_every_field_and_is_frozen():
    s = resolve_run_settings(EvalConfig(), REPLICA, "replica", True)
    record = s.record()
    assert set(record) == {f.name for f in dataclasses.fields(RunSettings)}
    assert record["top_k"] == 15 and record["depth_threshold"] == 0.4
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.top_k = 3  # type: ignore[misc]


def test_every_option_reaches_the_settings():
    """No EvalConfig field is lost on the way (the cache and label options are settings too)."""
    names = {f.name for f in dataclasses.fields(RunSettings)}
    assert {f.name for f in dataclasses.fields(EvalConfig)} <= names


def test_the_floor_imports_without_torch_nerfstudio_or_open_clip():
    code = textwrap.dedent("""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("torch", "nerfstudio", "open_clip"):
                    raise ImportError("blocked: " + name)
        sys.meta_path.insert(0, Block())
        import importlib, pkgutil
        import nvsmask3d.settings as floor
        for module in pkgutil.iter_modules(floor.__path__):
            importlib.import_module("nvsmask3d.settings." + module.name)
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_every_dataset_profile_resolves_to_its_own_values():
    from nvsmask3d.datasets.registry import get_profile, profile_names

    for name in profile_names():
        defaults = get_profile(name).defaults
        s = resolve_run_settings(EvalConfig(), defaults, name, has_sensor_depth=True)
        assert (s.top_k, s.depth_threshold, s.class_list) == (defaults.top_k, defaults.depth_tolerance,
                                                              defaults.class_list), name


def test_the_anchors_departures_resolve_and_key_the_caches_as_they_act():
    """The four departures land in RunSettings; those that change a prompt (view score, CLIP input) key the feature
    cache, those that act after the features (unseen, reference-crop weighting) do not; all key the label cache."""
    from nvsmask3d.eval.feature_cache import NOT_FEATURE_FIELDS
    from nvsmask3d.eval.label_cache import NOT_LABEL_FIELDS

    s = resolve_run_settings(EvalConfig(view_score="pixels", clip_input="center-crop", unseen="class0",
                                        sam_reference_crops="last-k"), REPLICA, "replica", True)
    assert (s.view_score, s.clip_input, s.unseen, s.sam_reference_crops) == ("pixels", "center-crop", "class0", "last-k")
    assert {"view_score", "clip_input"}.isdisjoint(NOT_FEATURE_FIELDS)
    assert {"unseen", "sam_reference_crops"} <= NOT_FEATURE_FIELDS
    assert {"view_score", "clip_input", "unseen", "sam_reference_crops"}.isdisjoint(NOT_LABEL_FIELDS)


def test_an_unscored_scene_scores_by_softmax_unless_the_confidence_is_given():
    scored = resolve_run_settings(EvalConfig(), REPLICA, "ds", has_sensor_depth=True)
    assert (scored.confidence, scored.sources["confidence"]) == ("one", "protocol")  # the paper's, as before
    unscored = resolve_run_settings(EvalConfig(), REPLICA, "ds", has_sensor_depth=True, scored=False)
    assert (unscored.confidence, unscored.sources["confidence"]) == ("softmax", "no-ap")
    assert unscored.record()["sources"]["confidence"] == "no-ap"
    for given in ("one", "cosine"):
        s = resolve_run_settings(EvalConfig(confidence=given), REPLICA, "ds", has_sensor_depth=True, scored=False)
        assert (s.confidence, s.sources["confidence"]) == (given, "option")
    # another protocol's confidence is replaced too: without AP there is no table to be comparable with
    s = resolve_run_settings(EvalConfig(protocol="openmask3d"), REPLICA, "ds", has_sensor_depth=True, scored=False)
    assert (s.confidence, s.sources["confidence"]) == ("softmax", "no-ap")
