"""Faster pieces of the CLIP image tower (:mod:`nvsmask3d.features.clip`, ``ClipConfig.image_tower`` /
``attention`` / ``fp8``): a fused QuickGELU, the choice of torch's attention kernel, FP8 linear layers.

Each keeps the tower's function and its state dict (keys and values):
    * :func:`fuse_layer_norms` makes open_clip's fp32 LayerNorms read and write half-precision activations
      directly (fp32 statistics and weights) instead of through fp32 copies.
    * :class:`FusedQuickGELU` replaces open_clip's ``QuickGELU`` (``x * sigmoid(1.702 x)``: three elementwise
      kernels over [B, 577, 4096] per block of ViT-L-14-336) by one ``torch.compile``'d kernel on CUDA, compiled
      once with a dynamic batch. Elsewhere (the CPU), inside a ``torch.compile`` of the whole tower, or where
      compiling fails, it computes open_clip's expression op for op, so the CPU result is bit-identical.
    * :func:`attention_kernel` runs ``nn.MultiheadAttention`` through ``F.scaled_dot_product_attention`` restricted
      to one kernel (flash, memory-efficient, cuDNN or math) instead of torch's own choice.
    * :func:`convert_mlp_to_fp8` turns the MLP linears of the tower's blocks (``mlp.c_fc``, ``mlp.c_proj``: two
      thirds of a block's matmul FLOPs) into torchao float8 linears (dynamic activation scales, float8 weights);
      conv1, the LayerNorms, attention (its projections included) and the output projection stay as they were.
      :func:`fp8_unsupported` says in one line why a device cannot run them.

torch.compile and torchao are imported or used only when these run.
"""

from __future__ import annotations

import contextlib
import types
from typing import Any, Callable, Dict, Iterator, Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from nvsmask3d.console import exception_line, print_warning

QUICK_GELU_SCALE = 1.702
"""The constant of open_clip's QuickGELU, ``x * sigmoid(1.702 x)``."""


def quick_gelu(x: Tensor) -> Tensor:
    """open_clip's ``QuickGELU.forward``, op for op (the reference and the eager fallback)."""
    return x * torch.sigmoid(QUICK_GELU_SCALE * x)


_COMPILED: Dict[str, object] = {"fn": None, "failed": False}


def compiled_quick_gelu() -> Callable[[Tensor], Tensor]:
    """:func:`quick_gelu` through ``torch.compile`` (one fused kernel, dynamic shapes: the last, smaller chunk of
    a batch does not recompile), created once per process."""
    if _COMPILED["fn"] is None:
        _COMPILED["fn"] = torch.compile(quick_gelu, dynamic=True, fullgraph=True)
    return _COMPILED["fn"]  # type: ignore[return-value]


def fused_quick_gelu(x: Tensor) -> Tensor:
    """QuickGELU in one kernel on CUDA; :func:`quick_gelu` on other devices, while the whole tower is being
    compiled (inductor fuses it there), or after a failed compile (one warning)."""
    if not x.is_cuda or _COMPILED["failed"] or torch.compiler.is_compiling():
        return quick_gelu(x)
    try:
        return compiled_quick_gelu()(x)
    except Exception as exc:  # inductor / triton missing or failing on this machine
        _COMPILED["failed"] = True
        print_warning(f"torch.compile of QuickGELU failed ({exception_line(exc, 160)}); using open_clip's "
                      "elementwise QuickGELU")
        return quick_gelu(x)


class FusedQuickGELU(nn.Module):
    """open_clip's QuickGELU through :func:`fused_quick_gelu`; no parameters, so the state dict is unchanged."""

    def forward(self, x: Tensor) -> Tensor:
        return fused_quick_gelu(x)


def fuse_quick_gelus(module: nn.Module) -> int:
    """Replace every open_clip ``QuickGELU`` under ``module`` by a :class:`FusedQuickGELU` (in place; idempotent);
    returns how many were replaced. An nn.GELU tower (open_clip's plain configs) has none."""
    from open_clip.transformer import QuickGELU

    changed = 0
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if type(child) is QuickGELU:
                setattr(parent, name, FusedQuickGELU())
                changed += 1
    return changed


def activation_name(module: nn.Module) -> str:
    """The MLP activation of a tower in words: 'QuickGELU', 'QuickGELU (fused)', 'GELU' or 'none found'."""
    from open_clip.transformer import QuickGELU

    kinds = {type(m) for m in module.modules()}
    if FusedQuickGELU in kinds:
        return "QuickGELU (fused)"
    if any(issubclass(k, QuickGELU) for k in kinds):
        return "QuickGELU"
    if any(issubclass(k, nn.GELU) for k in kinds):
        return "GELU"
    return "none found"


# ------------------------------------------------------------------------------------------------ LayerNorm
#: (device type, dtype) -> whether torch's LayerNorm takes that half dtype with fp32 weight/bias on that device.
_MIXED_LAYER_NORM: Dict[Any, bool] = {}


def _mixed_layer_norm_ok(device: torch.device, dtype: torch.dtype) -> bool:
    key = (device.type, dtype)
    if key not in _MIXED_LAYER_NORM:
        x = torch.ones(2, 8, device=device, dtype=dtype)
        w = torch.ones(8, device=device)
        try:
            F.layer_norm(x, (8,), w, torch.zeros_like(w), 1e-5)
            _MIXED_LAYER_NORM[key] = True
        except RuntimeError:
            _MIXED_LAYER_NORM[key] = False
    return _MIXED_LAYER_NORM[key]


def _layer_norm_half_io(self, x: Tensor) -> Tensor:
    """LayerNorm of half-precision ``x`` with fp32 statistics and fp32 weight/bias, output in ``x``'s dtype: what
    open_clip's ``LayerNormFp32`` computes, without materialising fp32 copies of the activations."""
    weight, bias = self.weight, self.bias
    if x.dtype != torch.float32 and not _MIXED_LAYER_NORM.get((x.device.type, x.dtype), False):
        weight = None if weight is None else weight.to(x.dtype)  # no mixed-dtype kernel: half weights
        bias = None if bias is None else bias.to(x.dtype)
    return F.layer_norm(x, self.normalized_shape, weight, bias, self.eps)


def fuse_layer_norms(module: torch.nn.Module) -> int:
    """Make every open_clip ``LayerNormFp32`` under ``module`` run :func:`_layer_norm_half_io` (in place, once);
    returns how many were changed. The result is the same function where torch's LayerNorm kernels take half
    inputs with fp32 weights (they accumulate in fp32; checked once per device and dtype)."""
    from open_clip.transformer import LayerNormFp32

    changed = 0
    for m in module.modules():
        if isinstance(m, LayerNormFp32) and not getattr(m, "_half_io", False):
            device = m.weight.device if m.weight is not None else torch.device("cpu")
            for dtype in (torch.float16, torch.bfloat16):
                _mixed_layer_norm_ok(device, dtype)
            m.forward = types.MethodType(_layer_norm_half_io, m)
            m._half_io = True
            changed += 1
    return changed


# ------------------------------------------------------------------------------------------------ attention
def _sdp_backend(name: str):
    from torch.nn.attention import SDPBackend

    return {"flash": SDPBackend.FLASH_ATTENTION, "efficient": SDPBackend.EFFICIENT_ATTENTION,
            "cudnn": SDPBackend.CUDNN_ATTENTION, "math": SDPBackend.MATH}[name]


@contextlib.contextmanager
def attention_kernel(name: str) -> Iterator[None]:
    """Within: ``nn.MultiheadAttention`` goes through ``F.scaled_dot_product_attention`` (its inference fast path,
    which picks a kernel itself, is switched off) restricted to the kernel ``name`` ('flash', 'efficient',
    'cudnn', 'math'); 'auto' changes nothing. A kernel that cannot run the inputs raises RuntimeError."""
    if name == "auto":
        yield
        return
    from torch.nn.attention import sdpa_kernel

    mha = torch.backends.mha
    previous = mha.get_fastpath_enabled()
    mha.set_fastpath_enabled(False)
    try:
        with sdpa_kernel([_sdp_backend(name)]):
            yield
    finally:
        mha.set_fastpath_enabled(previous)


# ------------------------------------------------------------------------------------------------ FP8
FP8_MIN_CAPABILITY = (8, 9)
"""CUDA compute capability of float8 matmuls (torch._scaled_mm): Ada (8.9), Hopper (9.0) and newer."""


def fp8_unsupported(device: torch.device, precision: str) -> Optional[str]:
    """Why FP8 linears cannot run on ``device`` at ``precision``, in one line (None: they can)."""
    how = "--clip.fp8 off"
    if device.type != "cuda":
        return f"FP8 CLIP linears need a CUDA GPU of compute capability 8.9 or newer (Ada, Hopper), not {device.type}; pass {how}"
    if not torch.cuda.is_available():
        return f"FP8 CLIP linears need CUDA, which is not available; pass {how}"
    cap = torch.cuda.get_device_capability(device)
    if tuple(cap) < FP8_MIN_CAPABILITY:
        name = torch.cuda.get_device_name(device)
        return (f"FP8 CLIP linears need compute capability 8.9 or newer (Ada, Hopper); {name} has "
                f"{cap[0]}.{cap[1]}; pass {how}")
    if precision not in ("fp16", "bf16"):
        return f"FP8 CLIP linears need --clip.precision fp16 or bf16 (the layers around them), not {precision}"
    try:
        import torchao  # noqa: F401
    except ImportError as exc:
        return f"FP8 CLIP linears need torchao ({exception_line(exc)}): pip install 'nvsmask3d[fp8]'"
    return None


def is_fp8_mlp_linear(module: nn.Module, name: str) -> bool:
    """Whether ``module`` (at ``name`` in the tower) is one of the MLP linears FP8 converts."""
    return isinstance(module, nn.Linear) and name.rsplit(".", 2)[-2:] in (["mlp", "c_fc"], ["mlp", "c_proj"])


def convert_mlp_to_fp8(visual: nn.Module, granularity: str) -> int:
    """Turn the MLP linears of ``visual`` (:func:`is_fp8_mlp_linear`) into torchao float8 linears in place
    (``Float8DynamicActivationFloat8WeightConfig``: activations scaled dynamically, weights stored in float8
    e4m3), with per-tensor or per-row scales (``granularity``: 'per-tensor', 'per-row'). Returns how many."""
    from torchao.quantization import Float8DynamicActivationFloat8WeightConfig, PerRow, PerTensor, quantize_

    names = [n for n, m in visual.named_modules() if is_fp8_mlp_linear(m, n)]
    if not names:
        return 0
    gran = PerRow() if granularity == "per-row" else PerTensor()
    config = Float8DynamicActivationFloat8WeightConfig(granularity=gran, set_inductor_config=False)
    quantize_(visual, config, filter_fn=is_fp8_mlp_linear)
    return len(names)
