"""The batched and the one-by-one evaluation paths on the GPU: gsplat renders, CUDA tensors (skipped without CUDA).

The CPU tests (tests/nvs/test_views.py, tests/eval/test_labelling.py) show the two paths build bit-equal prompts
with the torch rasterizer. Here the scene is trained and rendered with gsplat on CUDA and evaluated through
``evaluate_scene``, and the prompt batches each path hands to the encoder are compared.
"""

from __future__ import annotations

import pytest
import torch

from nvsmask3d.datasets.registry import get_class_list

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (gsplat renders)"),
]

#: Largest difference allowed between the two paths' prompt images (0..1 floats). The paths render the same
#: Gaussians at the same poses; the batched path renders the occlusion depth only inside each object's window,
#: aligned to gsplat's 16-pixel tiles, so every pixel sees the same Gaussians in the same order.
PROMPT_ATOL = 0.0  # uint8 pixels are divided by 255 as an IEEE division on every device (prompts.unit_float)


@pytest.fixture(scope="module")
def gpu_demo(tiny_demo_root, tmp_path_factory):
    """The tiny demo trained with gsplat on CUDA and loaded as ``nvsmask3d eval`` loads it."""
    import numpy as np

    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.scene import load_trained_scene
    from nvsmask3d.train_run import build_trainer_config, train

    out = tmp_path_factory.mktemp("trained_gpu")
    config = build_trainer_config(tiny_demo_root, "demo", out, steps=300, rasterizer="gsplat", device_type="cuda",
                                  timestamp="g")
    train(config)
    trained = load_trained_scene(config.get_base_dir() / "config.yml")
    gt = np.loadtxt(tiny_demo_root / "ground_truth" / "demo.txt", dtype=np.int64)
    return trained, torch.from_numpy(gt), proposals_from_ground_truth(gt)


def _recording(double_cls):
    class Recording(double_cls):
        """The double, keeping every prompt batch it is given."""

        batches: list

        def encode_prompts(self, batch):
            self.batches.append(batch)
            return super().encode_prompts(batch)

    return Recording


def _majority_labels(trained, gt, classes):
    from nvsmask3d.scene import load_scene_proposals

    masks = load_scene_proposals(trained).masks
    labels = gt // 1000
    majority = torch.stack([torch.bincount(labels[m], minlength=int(labels.max()) + 1).argmax() for m in masks])
    fallback = torch.tensor(classes.eval_ids[0])
    return torch.where(torch.isin(majority, torch.tensor(classes.eval_ids)), majority, fallback)


@pytest.mark.parametrize("prompt", ["segmented-gaussian", "crop", "blur"])
def test_paths_give_equal_prompts_and_labels_on_gpu(gpu_demo, prompt) -> None:
    from nvsmask3d.eval.labelling import evaluate_scene, score_results
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.testing.doubles import ClassTextDouble

    trained, gt, _ = gpu_demo
    assert trained.model.gauss_params["means"].is_cuda
    classes = get_class_list("replica")
    majority = _majority_labels(trained, gt, classes)
    results, batches = {}, {}
    for batched in (False, True):
        double = _recording(ClassTextDouble)(classes.eval_names, majority, classes)
        double.batches = []
        cfg = EvalConfig(top_k=15, n_interp=1, use_cache=False, batched=batched, prompt=prompt)
        result = evaluate_scene(trained, double, cfg, classes)
        results[batched] = (result, score_results([result], classes))
        assert len(double.batches) == 1
        batches[batched] = double.batches[0]
    a, b = batches[False], batches[True]
    assert len(a) > 50 and a.num_dropped == b.num_dropped
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, torch.Tensor) and x.is_floating_point():
            diff = (x.float() - y.float()).abs().max().item() if x.numel() else 0.0
            assert x.shape == y.shape and diff <= PROMPT_ATOL, (name, diff)
        else:
            assert (torch.equal(x, y) if isinstance(x, torch.Tensor) else x == y), name
    (ra, ap_a), (rb, ap_b) = results[False], results[True]
    assert torch.equal(ra.label_ids, rb.label_ids)
    assert torch.equal(ra.masks, rb.masks)
    assert torch.allclose(ra.scores, rb.scores, atol=1e-6, rtol=0)
    for key in ("AP", "AP50", "AP25"):
        assert ap_a[key] == pytest.approx(ap_b[key], abs=1e-6)


def test_clip_features_do_not_depend_on_prompt_order_beyond_rounding() -> None:
    """Why real-CLIP labels can differ between runs that build equal prompts in another order or chunking: the
    half-precision image tower's result for one image moves by rounding with the other images of its batch (the
    matrix kernels cuBLAS picks depend on the batch shape). The move is tiny next to the feature itself."""
    from nvsmask3d.features.clip import ClipEncoder, register_tiny_test_model
    from nvsmask3d.settings.clip_options import ClipConfig

    torch.manual_seed(0)
    enc = ClipEncoder(ClipConfig(model=register_tiny_test_model(), pretrained=None, device="cuda", batch_size=64))
    images = torch.rand(200, 3, 32, 32, device="cuda", generator=torch.Generator("cuda").manual_seed(1))
    perm = torch.randperm(200, device="cuda", generator=torch.Generator("cuda").manual_seed(2))
    f = enc.encode_images(images)
    g = enc.encode_images(images[perm])
    assert torch.allclose(f[perm], g, atol=5e-3, rtol=0)
    assert torch.equal(enc.encode_images(images), f)  # same batches: bit-equal (deterministic kernels)
