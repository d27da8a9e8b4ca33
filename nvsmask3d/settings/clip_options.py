"""The CLIP options (:class:`ClipConfig`), apart from the encoder in :mod:`nvsmask3d.features.clip`: every command
nests one, and the command line is built from it, so this module imports no torch or open_clip (``nvsmask3d --help``
stays fast)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

from nvsmask3d.console import UserInputError

Precision = Literal["auto", "fp32", "fp16", "bf16"]
Attention = Literal["auto", "flash", "efficient", "cudnn", "math"]
Fp8 = Literal["off", "per-tensor", "per-row"]

ATTENTION_BACKENDS = ("auto", "flash", "efficient", "cudnn", "math")
"""The values of ``ClipConfig.attention``."""
FP8_MODES = ("off", "per-tensor", "per-row")
"""The values of ``ClipConfig.fp8``."""


@dataclass
class ClipConfig:
    """Which CLIP model to load and how to run it (every command and config that needs CLIP nests one of these as
    ``clip``; :func:`build_encoder` builds the encoder from it)."""

    model: str = "ViT-L-14-336"
    """open_clip architecture name (``open_clip.list_models()``), or ``hf-hub:org/name``."""
    pretrained: Optional[str] = "openai"
    """open_clip pretrained tag of ``model`` (``open_clip.list_pretrained_tags_by_model(model)``). Ignored for
    loading when ``checkpoint`` is given (it still decides QuickGELU, see ``quick_gelu``). None, with no
    checkpoint: random weights (tests and plumbing checks only; the numbers then do not measure CLIP)."""
    checkpoint: Optional[Path] = None
    """Local weights file for ``model``: an open_clip state dict of tensors (``.pt``/``.bin``/``.safetensors``).
    Takes precedence over ``pretrained``; no network is used."""
    batch_size: int = 128
    """Images (or texts) per forward pass."""
    precision: Precision = "auto"
    """'fp32', 'fp16', 'bf16' (half-precision weights, LayerNorm in fp32), or 'auto': fp16 on CUDA, fp32 on CPU."""
    device: Optional[str] = None
    """Torch device; None: 'cuda' when available, else 'cpu'."""
    quick_gelu: Optional[bool] = None
    """Use QuickGELU activations. None: as the ``pretrained`` tag was trained (True for 'openai')."""
    cache_dir: Optional[Path] = None
    """Where open_clip caches downloaded weights; None: its default (the huggingface_hub cache)."""
    image_tower: Literal["auto", "eager", "fused", "compiled"] = "auto"
    """How the image tower runs (same weights, same function; see docs/method.md#clip). 'eager': open_clip's modules
    as built. 'fused': half-precision LayerNorms read and write the half-precision activations directly (fp32
    statistics and affine parameters, as open_clip's fp32 LayerNorm computes them) instead of going through fp32
    copies; attention is torch's fused scaled-dot-product kernel either way. 'compiled': the fused tower through
    ``torch.compile`` (kernels fused further), run at one fixed batch shape (the last chunk is padded to
    ``batch_size``); the first call compiles (about a minute), and a failed compile falls back to 'fused'. 'auto':
    'fused' for half precision on CUDA, 'eager' otherwise. 'fused' and 'compiled' also fuse QuickGELU
    (``x * sigmoid(1.702 x)``, three elementwise kernels in eager) into one kernel on CUDA (a ``torch.compile``'d
    function with a dynamic batch, compiled once on the first call); on the CPU the activation stays open_clip's."""
    attention: Attention = "auto"
    """Which of torch's scaled-dot-product attention kernels the image tower uses (same function): 'auto' lets
    torch choose (nn.MultiheadAttention's fused inference path); 'flash', 'efficient', 'cudnn' or 'math' run the
    attention through ``F.scaled_dot_product_attention`` restricted to that kernel (``sdpa_kernel``); a kernel
    that cannot run these inputs falls back to 'auto' with one warning. ``benchmarks/clip.py`` times
    them all."""
    fp8: Fp8 = "off"
    """FP8 linear layers in the image tower's MLPs (torchao's dynamic float8 activations and float8 weights; needs
    ``pip install nvsmask3d[fp8]`` and a CUDA GPU of compute capability 8.9 or newer): 'per-tensor' or 'per-row'
    scales; conv1, the LayerNorms, attention and the projections stay in ``precision``. Off by default: the
    features change by the quantisation (``benchmarks/clip.py`` prints the error), and whether the labels
    of real weights agree with the half-precision tower has not been checked. Part of the feature cache key."""
    model_config: Optional[Path] = None
    """An open_clip architecture JSON registered under its file stem before the model is created, for custom
    architectures (``model`` then names that stem)."""
    seed: int = 0
    """Seed of the random weights (``pretrained`` None, no checkpoint): the same seed gives the same model, so a
    random-weight run is reproducible; part of the feature cache key. Unused when weights are loaded."""

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise UserInputError(f"CLIP batch size must be >= 1, got {self.batch_size}")
        if self.precision not in ("auto", "fp32", "fp16", "bf16"):
            raise UserInputError(f"CLIP precision must be auto, fp32, fp16 or bf16, got {self.precision!r}")
        if self.checkpoint is not None:
            self.checkpoint = Path(self.checkpoint)
        if self.model_config is not None:
            self.model_config = Path(self.model_config)
        if self.pretrained == "":
            self.pretrained = None
        if self.image_tower not in ("auto", "eager", "fused", "compiled"):
            raise UserInputError(f"CLIP image tower must be auto, eager, fused or compiled, got {self.image_tower!r}")
        if self.attention not in ATTENTION_BACKENDS:
            raise UserInputError(f"CLIP attention must be one of {', '.join(ATTENTION_BACKENDS)}, got {self.attention!r}")
        if self.fp8 not in FP8_MODES:
            raise UserInputError(f"CLIP fp8 must be one of {', '.join(FP8_MODES)}, got {self.fp8!r}")
