"""`nvsmask3d eval` end to end on the trained demo scene (CPU): random-weight CLIP, and an oracle test double."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.encoders import ClassTextDouble

from nvsmask3d.data.classes import get_class_list
from nvsmask3d.features.encoder import EncoderProtocol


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
    from nvsmask3d.eval.labelling import EvalConfig, evaluate_scene, score_results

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

    from nvsmask3d.eval.labelling import EvalConfig
    from nvsmask3d.features.clip import TINY_TEST_MODEL, ClipConfig, register_tiny_test_model
    from nvsmask3d.scripts.eval import Eval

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
    assert (tmp_path / "pred" / "demo.txt").exists()
    # A second run reuses the cached prompt features and gives the same AP.
    Eval(load_config=[config_path], settings=settings, clip=clip, output=out).main()
    again = json.loads(out.read_text())
    assert again["scenes"]["demo"]["cached_features"] is True
    assert again["results"]["AP"] == res["AP"]


@pytest.mark.slow
def test_query_highlights_the_matching_instance(demo_eval, tmp_path: Path) -> None:
    from nvsmask3d.eval.labelling import EvalConfig, scene_features
    from nvsmask3d.features.labels import query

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
    from nvsmask3d.eval.labelling import EvalConfig, scene_features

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

    from nvsmask3d.features.clip import TINY_TEST_MODEL, ClipConfig, build_encoder, register_tiny_test_model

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


class PixelOracle(ClassTextDouble):
    """The proposal's majority ground-truth class, plus a fixed random projection of the prompt's pixels: labels are
    mostly right (so AP is far from 0 and 1) and every score depends on the prompt images."""

    def __init__(self, class_names, proposal_labels, class_list, pixels: int, weight: float = 0.5) -> None:
        super().__init__(class_names, proposal_labels, class_list)
        g = torch.Generator().manual_seed(0)
        self.projection = torch.randn(pixels, self.embedding_dim, generator=g, dtype=torch.float64)
        self.weight = weight

    def encode_prompts(self, batch):
        base = super().encode_prompts(batch).double()
        pix = batch.images.flatten(1).double().cpu() @ self.projection
        return (base + self.weight * torch.nn.functional.normalize(pix, dim=1)).float()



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
    from nvsmask3d.eval.labelling import EvalConfig, evaluate_scene, score_results
    from nvsmask3d.scene import load_scene_proposals

    trained, classes = demo_eval.trained, demo_eval.classes
    gt = torch.from_numpy(demo_eval.gt)
    masks = load_scene_proposals(trained).masks  # the dataset's proposals (merges, splits, spurious masks)
    labels = gt // 1000
    majority = torch.stack([torch.bincount(labels[m], minlength=labels.max() + 1).argmax() for m in masks])
    fallback = torch.tensor(classes.eval_ids[0])
    majority = torch.where(torch.isin(majority, torch.tensor(classes.eval_ids)), majority, fallback)
    double = PixelOracle(classes.eval_names, majority, classes, pixels=3 * 32 * 32)
    results = {}
    for batched in (False, True):
        cfg = EvalConfig(top_k=15, n_interp=1, use_cache=False, batched=batched)
        result = evaluate_scene(trained, double, cfg, classes)
        results[batched] = (result, score_results([result], classes))
    (a, ap_a), (b, ap_b) = results[False], results[True]
    assert torch.equal(a.label_ids, b.label_ids)
    assert torch.allclose(a.scores, b.scores, atol=1e-6, rtol=0)
    assert torch.equal(a.masks, b.masks)
    for key in ("AP", "AP50", "AP25"):
        assert ap_a[key] == pytest.approx(ap_b[key], abs=1e-6)
    assert 0.05 < ap_a["AP50"] < 0.999  # a real ranking, not a degenerate one
