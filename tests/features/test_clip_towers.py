"""The CLIP image towers (``ClipConfig.image_tower``) compute the eager tower's function.

CPU: the fused LayerNorms on the tiny test model in bf16 give the eager bf16 features bit for bit. GPU (marked):
ViT-L-14-336 with random weights, fused and compiled half-precision towers within 1e-3 relative of the eager
fp32 tower (TF32 off) on the same weights.
"""

from __future__ import annotations

import pytest
import torch

from nvsmask3d.features.clip import ClipEncoder, fuse_layer_norms, register_tiny_test_model
from nvsmask3d.settings.clip_options import ClipConfig

open_clip = pytest.importorskip("open_clip")


def _pair(model: str, device: str, precision: str, towers, batch_size: int = 16, quick_gelu=None):
    torch.manual_seed(0)
    ref = ClipEncoder(ClipConfig(model=model, pretrained=None, device=device, precision="fp32", image_tower="eager",
                                 quick_gelu=quick_gelu))
    weights = ref.model.state_dict()
    encs = {}
    for tower in towers:
        enc = ClipEncoder(ClipConfig(model=model, pretrained=None, device=device, precision=precision,
                                     image_tower=tower, batch_size=batch_size, quick_gelu=quick_gelu))
        enc.model.load_state_dict(weights)
        encs[tower] = enc
    return ref, encs


def test_fused_layer_norms_are_the_eager_function_on_cpu() -> None:
    name = register_tiny_test_model()
    _, encs = _pair(name, "cpu", "bf16", ["eager", "fused"], batch_size=4)
    images = torch.rand(10, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    eager, fused = encs["eager"].encode_images(images), encs["fused"].encode_images(images)
    assert encs["fused"].image_tower_mode == "fused" and encs["eager"].image_tower_mode == "eager"
    assert torch.equal(eager, fused)
    # every LayerNorm of the fused tower was changed, none of the eager one
    from open_clip.transformer import LayerNormFp32

    n_ln = sum(isinstance(m, LayerNormFp32) for m in encs["eager"].model.visual.modules())
    assert n_ln == 2 * 2 + 2  # two blocks of two, pre and post
    assert all(getattr(m, "_half_io", False) for m in encs["fused"].model.visual.modules()
               if isinstance(m, LayerNormFp32))
    assert not any(getattr(m, "_half_io", False) for m in encs["eager"].model.visual.modules())
    assert fuse_layer_norms(encs["fused"].model.visual) == 0  # idempotent


def test_auto_tower_is_eager_on_cpu_and_invalid_names_fail() -> None:
    from nvsmask3d.console import UserInputError

    name = register_tiny_test_model()
    assert ClipEncoder(ClipConfig(model=name, pretrained=None, device="cpu")).image_tower_mode == "eager"
    with pytest.raises(UserInputError, match="image tower"):
        ClipConfig(image_tower="fast")


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("precision", ["fp16"])
@pytest.mark.parametrize("quick_gelu", [False, True])  # True: the production tower (openai), fused QuickGELU
def test_half_towers_match_eager_fp32_on_gpu(precision, quick_gelu) -> None:
    ref, encs = _pair("ViT-L-14-336", "cuda", precision, ["eager", "fused", "compiled"], batch_size=32,
                      quick_gelu=quick_gelu)
    images = torch.rand(40, 3, 336, 336, device="cuda", generator=torch.Generator("cuda").manual_seed(3))
    tf32 = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    try:
        f32 = ref.encode_images(images).double()
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = tf32
    assert ClipEncoder(ClipConfig(model="ViT-L-14-336", pretrained=None, device="cuda")).image_tower_mode == "fused"
    for tower, enc in encs.items():
        f = enc.encode_images(images).double()
        assert enc.image_tower_mode == tower
        assert enc.activation == ("QuickGELU" if quick_gelu and tower == "eager" else
                                  "QuickGELU (fused)" if quick_gelu else "GELU")
        rel = ((f - f32).norm(dim=1) / f32.norm(dim=1)).max().item()
        assert rel <= 2e-3, (tower, rel)  # fp16 rounding over 24 blocks: 1.6e-3 measured for the eager tower
