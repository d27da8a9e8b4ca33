"""`nvsmask3d eval` end to end on the trained demo scene (CPU): random-weight CLIP, and an oracle test double."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.features.encoder import EncoderProtocol
from nvsmask3d.testing.doubles import ClassTextDouble, PixelOracle, majority_labels


@pytest.fixture(scope="module")
def demo_eval(tiny_trained_demo, tiny_demo_root: Path):
    """The trained tiny demo loaded as ``nvsmask3d eval`` loads it, its ground truth [N], the oracle (ground-truth)
    proposals and the class-text double for them."""
    from types import SimpleNamespace

    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.scene import load_trained_scene

    _, config_path = tiny_trained_demo
    classes = get_class_list("replica")
    gt = np.loadtxt(tiny_demo_root / "ground_truth" / "demo.txt", dtype=np.int64)
    oracle = proposals_from_ground_truth(gt)
    return SimpleNamespace(trained=load_trained_scene(config_path), classes=classes, gt=gt, oracle=oracle,
                           double=ClassTextDouble(classes.eval_names, oracle.gt_labels, classes))


@pytest.mark.slow
def test_oracle_chain_gives_ap_one(demo_eval) -> None:
    from nvsmask3d.eval.labelling import evaluate_scene, score_results
    from nvsmask3d.settings.eval_options import EvalConfig

    trained, classes, oracle, double = demo_eval.trained, demo_eval.classes, demo_eval.oracle, demo_eval.double
    result = evaluate_scene(trained, double, EvalConfig(proposals="gt", top_k=5, use_cache=False), classes)
    assert result.dropped_no_view == 0
    assert torch.equal(result.label_ids, oracle.gt_labels)
    scores = score_results([result], classes)
    assert scores["AP"] == pytest.approx(1.0, abs=1e-12)
    assert scores["AP50"] == pytest.approx(1.0, abs=1e-12) and scores["AP25"] == pytest.approx(1.0, abs=1e-12)
    # A wrong label for one proposal lowers the AP.
    result.label_ids[0] = next(i for i in classes.eval_ids if i != int(result.label_ids[0]))
    assert score_results([result], classes)["AP"] < 1.0


@pytest.mark.slow
def test_eval_command_with_random_clip_writes_results(tiny_trained_demo, tmp_path: Path) -> None:
    import open_clip

    from nvsmask3d.features.clip import TINY_TEST_MODEL, register_tiny_test_model
    from nvsmask3d.scripts.eval import Eval
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.settings.eval_options import EvalConfig

    register_tiny_test_model()
    weights = tmp_path / "tiny.pt"
    torch.save(open_clip.create_model(TINY_TEST_MODEL, pretrained=None).state_dict(), weights)
    _, config_path = tiny_trained_demo
    out = tmp_path / "results.json"
    settings = EvalConfig(top_k=4)
    clip = ClipConfig(model=TINY_TEST_MODEL, pretrained=None, checkpoint=weights)
    Eval(load_config=[config_path], settings=settings, clip=clip, output=out,
         export_predictions=tmp_path / "pred").main()
    report = json.loads(out.read_text())
    res = report["results"]
    for key in ("AP", "AP50", "AP25"):
        assert 0.0 <= res[key] <= 1.0
    assert set(res["per_scene"]) == {"demo"}
    scene = report["scenes"]["demo"]
    assert scene["proposals"] > 0 and scene["labelled"] + scene["dropped_no_view"] == scene["proposals"]
    assert set(scene["timings_s"]) >= {"views", "prompts", "clip", "fusion", "labels"}
    assert report["config"]["top_k"] == 4
    # The protocol, option by option (the paper's defaults), and which number is the headline.
    assert {k: report["config"][k] for k in ("confidence", "drop_occluded_views", "min_mask_pixels", "sam_rounds",
                                             "sam_points_per_round")} == {
        "confidence": "one", "drop_occluded_views": False, "min_mask_pixels": 10, "sam_rounds": 10,
        "sam_points_per_round": 5}
    assert report["headline"].startswith("scene-mean: results.AP / AP50 / AP25 are results.scene_mean, the mean "
                                         "over scenes")
    assert res["headline"] == "scene-mean" and res["AP"] == res["scene_mean"]["AP"] and set(res["pooled"]) == {"AP", "AP50", "AP25"}
    assert (tmp_path / "pred" / "demo.txt").exists()
    # A second run reuses the cached prompt features and gives the same AP.
    Eval(load_config=[config_path], settings=settings, clip=clip, output=out).main()
    again = json.loads(out.read_text())
    assert again["scenes"]["demo"]["cached_features"] is True
    assert again["results"]["AP"] == res["AP"]


@pytest.mark.slow
def test_query_highlights_the_matching_instance(demo_eval, tmp_path: Path) -> None:
    from nvsmask3d.eval.labelling import scene_features
    from nvsmask3d.features.labels import query
    from nvsmask3d.settings.eval_options import EvalConfig

    trained, classes, oracle, double = demo_eval.trained, demo_eval.classes, demo_eval.oracle, demo_eval.double
    sf = scene_features(trained, double, EvalConfig(proposals="gt", top_k=3, use_cache=False))
    ranked = query(sf.fused.features, sf.fused.has_features, double, "chair")
    chair = classes.name_to_id["chair"]
    n_chairs = int((oracle.gt_labels == chair).sum())
    assert n_chairs >= 1
    assert all(int(oracle.gt_labels[m]) == chair for m, _ in ranked[:n_chairs])
    assert all(int(oracle.gt_labels[m]) != chair for m, _ in ranked[n_chairs:])


class SpyRefiner:
    """Records the reference views it is asked to refine and returns their projected masks unchanged."""

    def __init__(self) -> None:
        self.calls = []

    def refine(self, images, point_masks):
        self.calls.append((tuple(images.shape), int(point_masks.flatten(1).any(1).sum())))
        return point_masks.clone(), torch.ones(point_masks.shape[0])


@pytest.mark.slow
def test_sam_refines_reference_views_then_three_level_crops(demo_eval) -> None:
    from nvsmask3d.eval.labelling import scene_features
    from nvsmask3d.settings.eval_options import EvalConfig

    trained, double = demo_eval.trained, demo_eval.double
    spy = SpyRefiner()
    cfg = EvalConfig(proposals="gt", top_k=3, use_cache=False, sam=True, n_interp=1)
    sf = scene_features(trained, double, cfg, refiner_override=spy)
    # One call per proposal with views, on its reference views only (at most top-k of them).
    assert len(spy.calls) == int(sf.fused.has_features.sum())
    assert all(shape[0] <= 3 for shape, _ in spy.calls)
    assert int(sf.fused.num_reference.sum()) > 0


@pytest.mark.slow
def test_ns_eval_reports_instance_ap(tiny_trained_demo, tmp_path: Path) -> None:
    """ns-eval's pipeline adds instance AP next to the image metrics; offline (no CLIP weights) it says so."""
    import subprocess
    import sys

    import open_clip
    from nerfstudio.utils.eval_utils import eval_setup

    from nvsmask3d.features.clip import TINY_TEST_MODEL, build_encoder, register_tiny_test_model
    from nvsmask3d.settings.clip_options import ClipConfig

    _, config_path = tiny_trained_demo
    _, pipeline, _, _ = eval_setup(config_path, test_mode="inference")
    register_tiny_test_model()
    weights = tmp_path / "tiny.pt"
    torch.save(open_clip.create_model(TINY_TEST_MODEL, pretrained=None).state_dict(), weights)
    encoder = build_encoder(ClipConfig(model=TINY_TEST_MODEL, pretrained=None, checkpoint=weights))
    metrics = pipeline.instance_ap_metrics(encoder=encoder)
    assert set(metrics) == {"instance_AP", "instance_AP50", "instance_AP25"}
    assert all(0.0 <= v <= 1.0 for v in metrics.values())
    # The real command, offline: image metrics are written and the missing CLIP weights are reported in one line.
    out = tmp_path / "eval.json"
    import os

    env = {"HF_HUB_OFFLINE": "1"}

    proc = subprocess.run(
        [str(Path(sys.executable).parent / "ns-eval"), "--load-config", str(config_path), "--output-path", str(out)],
        capture_output=True, text=True, timeout=600, env={**os.environ, **env},
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Instance AP not reported" in proc.stdout + proc.stderr
    results = json.loads(out.read_text())["results"]
    assert "psnr" in results


def test_encoder_doubles_implement_the_whole_protocol() -> None:
    """The doubles stand in for ClipEncoder everywhere the evaluation reads an encoder."""
    classes = get_class_list("replica")
    labels = torch.tensor(classes.eval_ids[:2])
    for double in (ClassTextDouble(classes.eval_names, labels, classes),
                   PixelOracle(classes.eval_names, labels, classes, pixels=3 * 32 * 32)):
        assert isinstance(double, EncoderProtocol)
        assert double.image_size == (32, 32) and double.random_weights is False
        assert double.cache_key() == {"type": type(double).__name__}


@pytest.mark.slow
def test_batched_and_one_by_one_evaluations_agree(demo_eval) -> None:
    """The optimised (batched) prompt path and the straightforward one give the same labels, scores and AP."""
    from nvsmask3d.eval.labelling import evaluate_scene, score_results
    from nvsmask3d.scene import load_scene_proposals
    from nvsmask3d.settings.eval_options import EvalConfig

    trained, classes = demo_eval.trained, demo_eval.classes
    gt = torch.from_numpy(demo_eval.gt)
    masks = load_scene_proposals(trained).masks  # the dataset's proposals (merges, splits, spurious masks)
    majority = majority_labels(masks, gt, classes)
    double = PixelOracle(classes.eval_names, majority, classes, pixels=3 * 32 * 32)
    results = {}
    for batched in (False, True):
        # Softmax confidences: with the protocol's 1.0 every score would be equal and the comparison empty.
        cfg = EvalConfig(top_k=15, n_interp=1, use_cache=False, batched=batched, confidence="softmax")
        result = evaluate_scene(trained, double, cfg, classes)
        results[batched] = (result, score_results([result], classes))
    (a, ap_a), (b, ap_b) = results[False], results[True]
    assert torch.equal(a.label_ids, b.label_ids)
    assert torch.allclose(a.scores, b.scores, atol=1e-6, rtol=0)
    assert torch.equal(a.masks, b.masks)
    for key in ("AP", "AP50", "AP25"):
        assert ap_a[key] == pytest.approx(ap_b[key], abs=1e-6)
    assert 0.05 < ap_a["AP50"] < 0.999  # a real ranking, not a degenerate one


def test_protocol_options_default_to_the_paper_and_reach_the_prompt_and_sam_settings() -> None:
    """EvalConfig's defaults are the paper's protocol; each departure reaches PromptConfig / SamConfig."""
    from nvsmask3d.console import UserInputError
    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.nvs.sam import sam_config
    from nvsmask3d.nvs.views import views_config
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.settings.run import resolve_run_settings

    paper = EvalConfig()
    replica = get_profile("replica").defaults
    assert resolve_run_settings(paper, replica, "replica", True).confidence == "one"  # the paper's protocol
    assert paper.drop_occluded_views is False and paper.min_mask_pixels == 10
    assert (paper.sam_rounds, paper.sam_points_per_round) == (10, 5)
    prompts = views_config(resolve_run_settings(paper, replica, "replica", True)).prompts
    assert prompts.drop_occluded_views is False and prompts.min_mask_pixels == 10
    assert prompts.min_view_pixels(interpolated=True) == 1 and prompts.min_view_pixels(interpolated=False) == 10
    sam = sam_config(resolve_run_settings(paper, replica, "replica", True))
    assert (sam.rounds, sam.points_per_round) == (10, 5)

    departed = EvalConfig(drop_occluded_views=True, min_mask_pixels=25, sam_rounds=3, sam_points_per_round=7)
    prompts = views_config(resolve_run_settings(departed, replica, "replica", True)).prompts
    assert prompts.drop_occluded_views is True and prompts.min_mask_pixels == 25
    assert prompts.min_view_pixels(interpolated=True) == 25
    sam = sam_config(resolve_run_settings(departed, replica, "replica", True))
    assert (sam.rounds, sam.points_per_round) == (3, 7)

    for bad, message in ((EvalConfig(confidence="max"), "confidence must be one of one, softmax, cosine"),
                         (EvalConfig(min_mask_pixels=0), r"--min-mask-pixels must be in \[1, 10000000\], got 0"),
                         (EvalConfig(sam_rounds=0), "--sam-rounds")):
        with pytest.raises(UserInputError, match=message):
            bad.validate()


@pytest.mark.slow
def test_confidence_option_reaches_the_predictions(demo_eval) -> None:
    """--confidence one writes 1.0 for every prediction; softmax the chosen class's probability; cosine
    (1 + cos) / 2 of it. Labels and masks do not change."""
    from nvsmask3d.eval.labelling import evaluate_scene, scene_features
    from nvsmask3d.features.labels import classify, cosine, text_features_for_classes
    from nvsmask3d.settings.eval_options import EvalConfig

    trained, classes, oracle = demo_eval.trained, demo_eval.classes, demo_eval.oracle
    double = PixelOracle(classes.eval_names, oracle.gt_labels, classes, pixels=3 * 32 * 32)
    base = dict(proposals="gt", top_k=3, use_cache=False)
    one, soft, cos = (evaluate_scene(trained, double, EvalConfig(**base, confidence=c), classes)
                      for c in ("one", "softmax", "cosine"))
    assert torch.equal(one.scores, torch.ones_like(one.scores))
    for other in (soft, cos):
        assert torch.equal(one.label_ids, other.label_ids) and torch.equal(one.masks, other.masks)
    sf = scene_features(trained, double, EvalConfig(**base))
    keep = sf.fused.has_features
    text = text_features_for_classes(double, list(classes.eval_names))
    ids = torch.as_tensor([classes.name_to_id[n] for n in classes.eval_names])
    assert torch.equal(soft.scores, classify(sf.fused.features, keep, text, ids).class_probability[keep])
    best_cos = cosine(sf.fused.features, text).max(dim=-1).values[keep]
    assert torch.allclose(cos.scores, 0.5 * (1.0 + best_cos), atol=1e-6, rtol=0)
    assert bool((cos.scores < 0.999).all())  # the pixel term moves every feature off its one-hot class text


@pytest.mark.slow
def test_eval_save_prompts_writes_the_sheets_of_the_encoded_prompts_and_records_the_protocol(
    demo_eval, tmp_path: Path
) -> None:
    """--save-prompts writes one sheet per proposal of the very batch that is encoded, even when the features are
    cached; results.json records every protocol option and labels its headline."""
    import dataclasses

    from nvsmask3d.eval.labelling import evaluate_scene, scene_features
    from nvsmask3d.settings.eval_options import EvalConfig

    trained = dataclasses.replace(demo_eval.trained, cache_dir=tmp_path / "cache")
    classes = demo_eval.classes

    class Recording(ClassTextDouble):
        batches = []

        def encode_prompts(self, batch):
            self.batches.append(batch)
            return super().encode_prompts(batch)

    double = Recording(classes.eval_names, demo_eval.oracle.gt_labels, classes)
    cfg = EvalConfig(proposals="gt", top_k=3, drop_occluded_views=True, min_mask_pixels=20)
    scene_features(trained, double, cfg)  # fills the cache
    assert len(double.batches) == 1
    result = evaluate_scene(trained, double, cfg, classes, save_prompts=tmp_path / "sheets")
    assert result.cached_features is False and len(double.batches) == 2  # recomputed, not read from the cache
    encoded = double.batches[-1]
    sheets = sorted((tmp_path / "sheets" / "demo").glob("proposal_*.png"))
    ids = torch.cat([encoded.instance, encoded.dropped_instance]).unique().tolist()
    assert [p.name for p in sheets] == [f"proposal_{i:04d}.png" for i in ids]
    assert torch.equal(encoded.images, double.batches[0].images)  # the same prompts as the cached features


def test_the_anchors_departures_reach_the_view_and_prompt_settings() -> None:
    """--view-score reaches VisibilityConfig, --clip-input PromptConfig; the paper's values by default."""
    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.nvs.views import views_config
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.settings.run import resolve_run_settings

    replica = get_profile("replica").defaults
    paper = views_config(resolve_run_settings(EvalConfig(), replica, "replica", True))
    assert (paper.visibility.score, paper.prompts.clip_input) == ("points", "stretch")
    departed = views_config(resolve_run_settings(EvalConfig(view_score="pixels", clip_input="center-crop"),
                                                 replica, "replica", True))
    assert (departed.visibility.score, departed.prompts.clip_input) == ("pixels", "center-crop")


@pytest.mark.slow
def test_streamed_evaluation_equals_every_prompt_encoded_at_once(demo_eval, monkeypatch) -> None:
    """Prompts built group by group and encoded as they come (groups of a few proposals, the encoder called on runs
    of 8 prompts) give the features, labels, scores and AP of every prompt built first and encoded in one call (the
    evaluation before streaming, which the --save-prompts hook still sees)."""
    import dataclasses

    from nvsmask3d.eval import labelling
    from nvsmask3d.eval.labelling import evaluate_scene, score_results
    from nvsmask3d.scene import load_scene_proposals
    from nvsmask3d.settings.eval_options import EvalConfig

    trained, classes = demo_eval.trained, demo_eval.classes
    gt = torch.from_numpy(demo_eval.gt)
    masks = load_scene_proposals(trained).masks
    calls = []

    class Recording(PixelOracle):
        def encode_prompts(self, batch):
            calls.append(len(batch))
            return super().encode_prompts(batch)

    double = Recording(classes.eval_names, majority_labels(masks, gt, classes), classes, pixels=3 * 32 * 32)
    real = labelling.views_config_of
    monkeypatch.setattr(labelling, "views_config_of", lambda s, size: dataclasses.replace(real(s, size), group_views=6))
    groups = []
    real_iter = labelling.iter_view_prompts

    def counting(*args, **kwargs):
        for batch in real_iter(*args, **kwargs):
            groups.append(len(batch))
            yield batch

    monkeypatch.setattr(labelling, "iter_view_prompts", counting)
    cfg = EvalConfig(top_k=15, n_interp=1, use_cache=False, confidence="softmax")
    seen = []
    whole = evaluate_scene(trained, double, cfg, classes, on_prompts=lambda proposals, batch: seen.append(batch))
    assert calls == [len(seen[0])] and not groups  # one batch, one call
    calls.clear()
    monkeypatch.setattr(labelling, "STREAM_IMAGES", 8)
    streamed = evaluate_scene(trained, double, cfg, classes)
    assert len(groups) > 3 and sum(groups) == len(seen[0])
    assert len(calls) > 3 and all(n % 8 == 0 for n in calls[:-1]) and sum(calls) == len(seen[0])
    assert torch.equal(streamed.fused.features, whole.fused.features)
    assert torch.equal(streamed.fused.num_reference, whole.fused.num_reference)
    assert torch.equal(streamed.fused.num_interpolated, whole.fused.num_interpolated)
    assert torch.equal(streamed.label_ids, whole.label_ids) and torch.equal(streamed.scores, whole.scores)
    assert torch.equal(streamed.masks, whole.masks)
    ap_whole, ap_streamed = score_results([whole], classes), score_results([streamed], classes)
    for key in ("AP", "AP50", "AP25"):
        assert ap_streamed[key] == ap_whole[key]
    assert 0.05 < ap_whole["AP50"] < 0.999
