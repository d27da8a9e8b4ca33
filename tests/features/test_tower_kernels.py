"""The image tower's faster pieces (nvsmask3d/features/tower_kernels.py) keep open_clip's function on the CPU:
the fused QuickGELU's fallback is open_clip's QuickGELU bit for bit and its compiled kernel agrees to 1e-6, the
module replacement keeps the state dict and the features, FP8 refuses in one line where it cannot run, and the
benchmarks build the tower production builds (QuickGELU for the openai weights)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from nvsmask3d.console import UserInputError
from nvsmask3d.features import tower_kernels
from nvsmask3d.features.clip import (
    ClipEncoder,
    check_clip_config,
    random_weights_config,
    register_tiny_test_model,
    resolve_quick_gelu,
)
from nvsmask3d.features.tower_kernels import (
    FusedQuickGELU,
    attention_kernel,
    fp8_unsupported,
    fuse_quick_gelus,
    fused_quick_gelu,
    is_fp8_mlp_linear,
    quick_gelu,
)
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.identity import clip_identity

open_clip = pytest.importorskip("open_clip")
from open_clip.transformer import QuickGELU  # noqa: E402


def _clip_benchmark():
    """benchmarks/clip.py as a module (loaded by path: the benchmarks folder is not put on sys.path)."""
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "clip.py"
    spec = importlib.util.spec_from_file_location("nvsmask3d_clip_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _x(dtype=torch.float32) -> torch.Tensor:
    return (torch.randn(3, 7, 64, generator=torch.Generator().manual_seed(0)) * 4).to(dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float16])
def test_fused_quick_gelu_falls_back_to_open_clips_exactly_on_cpu(dtype) -> None:
    x = _x(dtype)
    assert torch.equal(fused_quick_gelu(x), QuickGELU()(x))
    assert torch.equal(quick_gelu(x), QuickGELU()(x))
    assert torch.equal(FusedQuickGELU()(x), QuickGELU()(x))


def test_compiled_quick_gelu_agrees_with_open_clips() -> None:
    x = _x()
    try:
        y = tower_kernels.compiled_quick_gelu()(x)
    except Exception as exc:  # no C++ compiler for inductor here
        pytest.skip(f"torch.compile unavailable: {exc}")
    assert (y - QuickGELU()(x)).abs().max().item() <= 1e-6


def _tiny(precision="fp32", tower="eager", quick=True, **kw) -> ClipEncoder:
    name = register_tiny_test_model()
    return ClipEncoder(ClipConfig(model=name, pretrained=None, device="cpu", precision=precision,
                                  image_tower=tower, quick_gelu=quick, **kw))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_replacing_quick_gelus_keeps_state_dict_and_features(precision) -> None:
    torch.manual_seed(0)
    eager, fused = _tiny(precision, "eager"), _tiny(precision, "fused")
    fused.model.load_state_dict(eager.model.state_dict())
    keys = list(fused.model.state_dict())
    images = torch.rand(5, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    a, b = eager.encode_images(images), fused.encode_images(images)
    assert torch.equal(a, b)
    assert eager.activation == "QuickGELU" and fused.activation == "QuickGELU (fused)"
    assert list(fused.model.state_dict()) == keys
    for k, v in eager.model.state_dict().items():
        assert torch.equal(v, fused.model.state_dict()[k])
    # the image tower's two blocks only; the text tower keeps open_clip's modules
    assert sum(isinstance(m, FusedQuickGELU) for m in fused.model.visual.modules()) == 2
    assert not any(isinstance(m, FusedQuickGELU) for m in fused.model.transformer.modules())
    assert fuse_quick_gelus(fused.model.visual) == 0  # idempotent
    # a GELU tower has nothing to replace
    gelu = _tiny(precision, "fused", quick=False)
    gelu.encode_images(images[:1])
    assert gelu.activation == "GELU"


def test_attention_kernel_math_gives_the_same_features_on_cpu() -> None:
    torch.manual_seed(0)
    auto, math_ = _tiny(), _tiny(attention="math")
    math_.model.load_state_dict(auto.model.state_dict())
    images = torch.rand(4, 3, 32, 32, generator=torch.Generator().manual_seed(2))
    assert torch.allclose(auto.encode_images(images), math_.encode_images(images), atol=1e-5)
    assert math_.attention_mode == "math"
    before = torch.backends.mha.get_fastpath_enabled()
    with attention_kernel("math"):
        assert not torch.backends.mha.get_fastpath_enabled()
    assert torch.backends.mha.get_fastpath_enabled() == before
    with pytest.raises(UserInputError, match="attention"):
        ClipConfig(attention="fastest")


def test_fp8_refuses_on_cpu_in_one_line() -> None:
    reason = fp8_unsupported(torch.device("cpu"), "fp16")
    assert reason is not None and "\n" not in reason and "compute capability 8.9" in reason
    assert "--clip.fp8 off" in reason
    name = register_tiny_test_model()
    config = ClipConfig(model=name, pretrained=None, device="cpu", fp8="per-row")
    with pytest.raises(UserInputError, match="FP8") as info:
        check_clip_config(config)
    assert "\n" not in str(info.value)
    with pytest.raises(UserInputError, match="FP8"):
        ClipEncoder(config)
    with pytest.raises(UserInputError, match="fp8"):
        ClipConfig(fp8="e5m2")


def test_fp8_converts_only_the_mlp_linears_and_keys_the_cache() -> None:
    enc = _tiny()
    picked = [n for n, m in enc.model.visual.named_modules() if is_fp8_mlp_linear(m, n)]
    assert picked == ["transformer.resblocks.0.mlp.c_fc", "transformer.resblocks.0.mlp.c_proj",
                      "transformer.resblocks.1.mlp.c_fc", "transformer.resblocks.1.mlp.c_proj"]
    off = clip_identity(ClipConfig(device="cpu"))
    assert "fp8" not in off  # keys made before the option stay valid
    assert clip_identity(ClipConfig(device="cpu", fp8="per-row"))["fp8"] == "per-row"
    assert clip_identity(ClipConfig(device="cpu", attention="cudnn")) == off


def test_production_activation_of_random_weight_towers() -> None:
    # the default (pretrained openai) runs QuickGELU, which open_clip's plain ViT-L-14-336 config does not say
    assert resolve_quick_gelu(ClipConfig()) is True
    assert resolve_quick_gelu(ClipConfig(model="ViT-B-32")) is True
    assert resolve_quick_gelu(ClipConfig(pretrained=None)) is False
    assert resolve_quick_gelu(ClipConfig(quick_gelu=False)) is False
    assert resolve_quick_gelu(ClipConfig(model="ViT-B-32", pretrained="laion2b_s34b_b79k")) is False
    cfg = random_weights_config(ClipConfig(precision="fp16", image_tower="fused"))
    assert (cfg.pretrained, cfg.checkpoint, cfg.quick_gelu, cfg.precision, cfg.image_tower) == (
        None, None, True, "fp16", "fused")
    assert random_weights_config(ClipConfig(), quick_gelu=False).quick_gelu is False

    clip_bench = _clip_benchmark()

    assert clip_bench.tower_config("ViT-L-14-336").quick_gelu is True
    assert clip_bench.tower_config("ViT-L-14-336", "gelu").quick_gelu is False
    assert clip_bench.tower_config("ViT-L-14-336", "quick-gelu", precision="bf16").precision == "bf16"
    with pytest.raises(ValueError, match="activation"):
        clip_bench.tower_config("ViT-L-14-336", "relu")
    # what the benchmark builds runs QuickGELU, as production with openai weights does
    name = register_tiny_test_model()
    enc = ClipEncoder(clip_bench.tower_config(name, "quick-gelu", device="cpu"))
    assert enc.activation == "QuickGELU" and enc.random_weights
