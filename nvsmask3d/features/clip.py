"""CLIP image and text features through open_clip (paper: CLIP ViT-L/14 at 336 px; docs/method.md#clip).

One :class:`ClipConfig` says which model to load and how to run it; :func:`build_encoder` is the one place that
turns it into a :class:`ClipEncoder` (an :class:`~nvsmask3d.features.encoder.EncoderProtocol`). open_clip is
imported inside the functions that need it, so importing this module (and every ``ns-*`` start-up that imports the
plugin) stays light.

Decisions:
    * Weights come from exactly one source: ``checkpoint`` (a local file) if given, else the open_clip
      ``pretrained`` tag (downloaded and cached by open_clip / huggingface_hub on a connected machine), else random
      weights when ``pretrained`` is None (tests, plumbing checks; :attr:`ClipEncoder.random_weights` says so).
      A local file is handed to open_clip as ``pretrained=<path>``: open_clip state dicts (``.pt``/``.bin``/
      ``.safetensors``, also wrapped as ``{"state_dict": ...}``), loaded as data only (``weights_only``); a file
      holding pickled objects or TorchScript code (OpenAI's ``.pt`` archives) is refused in one line.
    * QuickGELU: OpenAI's weights were trained with QuickGELU while open_clip's plain ``ViT-L-14-336`` config uses
      GELU. ``quick_gelu=None`` follows the ``pretrained`` tag's own record (True for ``openai``), also when the
      weights come from ``checkpoint`` (the file is taken to hold the weights of that tag); set it explicitly for
      other files.
    * Benchmarks build random weights of the tower production runs (:func:`random_weights_config`): the same
      architecture and activation (QuickGELU for the default ``pretrained="openai"``), only the weights random.
    * Precision: open_clip's "fp16"/"bf16" modes (half-precision weights, LayerNorm in fp32: OpenAI's own
      behaviour). "auto" = fp16 on CUDA, fp32 elsewhere. Features always come back as float32.
    * Preprocessing of prompt images (already square crops in 0..1, see :mod:`nvsmask3d.nvs.prompts`): resized to
      the model's input size (``model.visual.image_size`` via open_clip's preprocess config) with bicubic
      interpolation and anti-aliasing, clamped to 0..1 (CLIP's PIL pipeline rounds to uint8, so it never sees
      bicubic overshoot), then normalised with the model's mean/std (OpenAI's for CLIP models). No centre crop:
      the prompts are square already.
    * Outputs of :meth:`ClipEncoder.encode_images` and :meth:`ClipEncoder.encode_text` are L2-normalised float32
      on the encoder's device.
    * Offline or missing weights raise :class:`~nvsmask3d.console.UserInputError` with one line saying which tag or
      file is missing and how to provide it. :func:`check_clip_config` makes these checks without creating the
      model, so commands run it before any scene work and build the encoder only once their own checks passed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import torch
import torch.nn.functional as F
from jaxtyping import Float
from rich.markup import escape
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError, exception_line, print_warning, progress_bar
from nvsmask3d.data.untrusted import refused_torch_load
from nvsmask3d.features.encoder import EncoderProtocol
from nvsmask3d.features.tower_kernels import (
    activation_name,
    attention_kernel,
    convert_mlp_to_fp8,
    fp8_unsupported,
    fuse_layer_norms,
    fuse_quick_gelus,
)
from nvsmask3d.nvs.prompts import PromptBatch
from nvsmask3d.offline import host_unreachable
from nvsmask3d.settings.clip_options import ClipConfig, Precision
from nvsmask3d.settings.identity import clip_identity
from nvsmask3d.settings.template import fill_template

#: open_clip architecture registered by :func:`register_tiny_test_model`: a 2-layer ViT (width 64, 32 px input,
#: patch 8) and a 2-layer text transformer (width 64) with the real tokenizer's vocabulary, 32-d embeddings.
#: Random weights only: for tests and plumbing checks without network.
TINY_TEST_MODEL = "nvsmask3d-tiny-test"
TINY_TEST_MODEL_CONFIG: Dict[str, Any] = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 2, "width": 64, "head_width": 32, "patch_size": 8},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 64, "heads": 2, "layers": 2},
}


def _import_open_clip():
    try:
        import open_clip  # noqa: F401  (heavy: imported only when an encoder is built)
    except ImportError as exc:
        raise UserInputError(
            f"open_clip could not be imported ({exception_line(exc)}): pip install open_clip_torch ftfy"
        ) from None
    return open_clip


def register_model_config(name: str, config: Dict[str, Any], directory: Optional[Path] = None) -> str:
    """Register an open_clip architecture (the JSON open_clip's own ``model_configs`` hold) under ``name``.

    Written to ``directory`` (default: a fresh temporary directory) as ``<name>.json`` and added with
    ``open_clip.add_model_config``. Returns ``name``.
    """
    open_clip = _import_open_clip()
    directory = Path(directory) if directory is not None else Path(tempfile.mkdtemp(prefix="nvsmask3d-clip-cfg-"))
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.json"
    path.write_text(json.dumps(config, indent=2))
    open_clip.add_model_config(path)
    return name


def register_tiny_test_model(directory: Optional[Path] = None) -> str:
    """Register :data:`TINY_TEST_MODEL` (random weights only: tests, offline plumbing) and return its name."""
    open_clip = _import_open_clip()
    if open_clip.get_model_config(TINY_TEST_MODEL) is None:
        register_model_config(TINY_TEST_MODEL, TINY_TEST_MODEL_CONFIG, directory)
    return TINY_TEST_MODEL


_OFFLINE: Dict[str, bool] = {}


def hub_offline(timeout_s: float = 2.0) -> bool:
    """Whether the Hugging Face hub is out of reach: ``HF_HUB_OFFLINE`` set, or one TCP connection to the hub's
    host (``HF_ENDPOINT``) failing within ``timeout_s``. Decided once per process, so no command retries."""
    return host_unreachable(os.environ.get("HF_ENDPOINT") or "https://huggingface.co", timeout_s, cache=_OFFLINE)


def pretrained_weights_cached(tag_cfg: Dict[str, Any], cache_dir: Optional[Path] = None) -> bool:
    """Whether the weights of an open_clip pretrained tag (its ``get_pretrained_cfg``) are in the local cache
    (the huggingface_hub cache for ``hf_hub`` tags, open_clip's ``~/.cache/clip`` for URL tags)."""
    if "file" in tag_cfg:
        return Path(tag_cfg["file"]).is_file()
    hub = tag_cfg.get("hf_hub", "")
    if hub:
        from huggingface_hub import try_to_load_from_cache

        repo_id, filename = os.path.split(hub)
        filename = filename or "open_clip_pytorch_model.bin"
        stem = os.path.splitext(filename)[0]
        candidates = [f"{stem}.safetensors", "open_clip_model.safetensors", filename]
        for name in candidates:
            found = try_to_load_from_cache(repo_id, name, cache_dir=None if cache_dir is None else str(cache_dir))
            if isinstance(found, str):
                return True
        return False
    url = tag_cfg.get("url", "")
    if url:
        root = Path(cache_dir) if cache_dir is not None else Path.home() / ".cache" / "clip"
        return (root / os.path.basename(url)).is_file()
    return False


def resolve_device(device: Optional[str]) -> torch.device:
    """The torch device of ``ClipConfig.device`` (None: CUDA when available)."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(device)
    except RuntimeError as exc:
        raise UserInputError(f"invalid CLIP device {device!r} ({exception_line(exc)})") from None


def resolve_precision(precision: Precision, device: torch.device) -> str:
    """open_clip precision string for ``precision`` on ``device`` ('auto': fp16 on CUDA, fp32 otherwise)."""
    if precision == "auto":
        return "fp16" if device.type == "cuda" else "fp32"
    return precision


def _tag_config(config: ClipConfig) -> Dict[str, Any]:
    """open_clip's record of ``config.pretrained`` for ``config.model`` ({} for no tag, a file path, or a tag
    open_clip does not know)."""
    if config.pretrained is None or os.path.exists(config.pretrained):
        return {}
    open_clip = _import_open_clip()
    return open_clip.get_pretrained_cfg(config.model, config.pretrained) or {}


def resolve_quick_gelu(config: ClipConfig) -> bool:
    """Whether the image and text towers of ``config`` use QuickGELU: ``config.quick_gelu`` when set, else the
    ``pretrained`` tag's record (True for 'openai'), else False (open_clip's plain configs use nn.GELU). Needs no
    weights and no network."""
    if config.quick_gelu is not None:
        return bool(config.quick_gelu)
    return bool(_tag_config(config).get("quick_gelu", False))


def random_weights_config(config: ClipConfig, quick_gelu: Optional[bool] = None) -> ClipConfig:
    """``config`` with random weights (``pretrained`` and ``checkpoint`` None) but the tower production builds
    from ``config``: the activation :func:`resolve_quick_gelu` decides (QuickGELU for the default 'openai' tag)
    unless ``quick_gelu`` says otherwise. Benchmarks time this tower (speed does not depend on the weights)."""
    chosen = resolve_quick_gelu(config) if quick_gelu is None else bool(quick_gelu)
    return dataclasses.replace(config, pretrained=None, checkpoint=None, quick_gelu=chosen)


@dataclass(frozen=True)
class ClipPlan:
    """What :func:`check_clip_config` resolved from a :class:`ClipConfig`: the model and the weights to load."""

    model_name: str
    """open_clip architecture name (or ``hf-hub:org/name``)."""
    weights: Optional[str]
    """What open_clip's ``pretrained`` gets: a local file, a pretrained tag, or None (random weights)."""
    weights_source: str
    """The weights in words (messages and the feature cache key)."""
    random_weights: bool
    """No weights are loaded (``pretrained`` None, no checkpoint)."""
    quick_gelu: bool
    """QuickGELU activations (``ClipConfig.quick_gelu``, or the pretrained tag's record)."""
    device: torch.device
    """The resolved torch device."""
    precision: str
    """The open_clip precision string ('fp32', 'fp16', 'bf16')."""


def check_clip_config(config: ClipConfig) -> ClipPlan:
    """The cheap checks of building a :class:`ClipEncoder`, without creating the model: the device exists, the
    architecture (and ``model_config`` file) is known, the checkpoint file exists, the pretrained tag is known
    and its weights are in the local cache or the hub can be reached. Commands call it before any scene work, so
    a missing-weights error comes at once; the encoder itself is built only when it is needed. Each failure is
    one :class:`~nvsmask3d.console.UserInputError` line saying what is missing and how to provide it."""
    open_clip = _import_open_clip()
    device = resolve_device(config.device)
    precision = resolve_precision(config.precision, device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserInputError(f"CLIP device {config.device!r} asked for, but CUDA is not available: pass --clip.device cpu")

    model_name = config.model
    registered = ""
    if config.model_config is not None:
        arch = config.model_config.expanduser()
        if not arch.is_file():
            raise UserInputError(
                f"CLIP model config {arch} does not exist: pass --clip.model-config an open_clip architecture JSON"
            )
        open_clip.add_model_config(arch)
        registered = f" (--clip.model-config {arch} registers {arch.stem!r})"
    if not model_name.startswith("hf-hub:") and open_clip.get_model_config(model_name.replace("/", "-")) is None:
        raise UserInputError(
            f"unknown open_clip model {model_name!r}{registered}: pick one of open_clip.list_models() "
            f"(e.g. ViT-L-14-336)"
        )

    fp8_refusal = fp8_unsupported(device, precision) if config.fp8 != "off" else None
    if fp8_refusal is not None:
        raise UserInputError(fp8_refusal)

    # Which weights, from where.
    tag_cfg = _tag_config(config)
    weights: Optional[str]
    if config.checkpoint is not None:
        ckpt = config.checkpoint.expanduser()
        if not ckpt.is_file():
            raise UserInputError(
                f"CLIP checkpoint {ckpt} does not exist: pass --clip.checkpoint an existing weights file of "
                f"{model_name} (.pt/.bin/.safetensors)"
            )
        weights = str(ckpt)
        weights_source = f"{model_name} from {ckpt}"
    elif config.pretrained is not None:
        if not tag_cfg and not os.path.exists(config.pretrained) and not model_name.startswith("hf-hub:"):
            tags = list(open_clip.list_pretrained_tags_by_model(model_name))
            known = ", ".join(tags[:6]) + (f", … ({len(tags)} in all)" if len(tags) > 6 else "") if tags else "none"
            raise UserInputError(
                f"open_clip has no pretrained tag {config.pretrained!r} for {model_name} (known: {known}): "
                f"pass a known tag or --clip.checkpoint FILE"
            )
        if tag_cfg and not pretrained_weights_cached(tag_cfg, config.cache_dir) and hub_offline():
            raise UserInputError(
                f"CLIP weights {model_name}/{config.pretrained} are not in the local cache and the hub cannot be "
                f"reached (offline): download them on a connected machine (open_clip caches them under "
                f"~/.cache/huggingface) or pass --clip.checkpoint FILE"
            )
        weights = config.pretrained
        weights_source = f"{model_name}/{config.pretrained}"
    else:
        weights = None
        weights_source = f"{model_name} (random weights)"

    quick_gelu = resolve_quick_gelu(config)
    return ClipPlan(model_name=model_name, weights=weights, weights_source=weights_source,
                    random_weights=weights is None and not model_name.startswith("hf-hub:"),
                    quick_gelu=bool(quick_gelu), device=device, precision=precision)


class ClipEncoder:
    """An open_clip model, loaded once, that turns prompt images and texts into L2-normalised features.

    Satisfies :class:`EncoderProtocol`.
    """

    def __init__(self, config: Optional[ClipConfig] = None) -> None:
        self.config = config = config or ClipConfig()
        plan = check_clip_config(config)
        open_clip = _import_open_clip()
        self.device, self.precision = plan.device, plan.precision
        self.weights_source, self.random_weights = plan.weights_source, plan.random_weights
        model_name, weights, quick_gelu = plan.model_name, plan.weights, plan.quick_gelu

        try:
            # Random weights come from a private generator state seeded with ``seed``: the same model every run,
            # whatever ran before, and the caller's RNG state is left as it was.
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(config.seed)
                model = open_clip.create_model(
                    model_name,
                    pretrained=weights,
                    precision=self.precision,
                    device=self.device,
                    force_quick_gelu=quick_gelu,
                    cache_dir=None if config.cache_dir is None else str(config.cache_dir),
                    load_weights_only=True,
                )
        except UserInputError:
            raise
        except Exception as exc:  # open_clip / huggingface_hub / torch.load raise many kinds
            refused = refused_torch_load(exc)  # open_clip loads with weights_only: pickled code never runs
            if refused is not None:
                source = config.checkpoint if config.checkpoint is not None else f"{model_name}/{weights}"
                raise UserInputError(
                    f"{source}: this CLIP checkpoint holds {refused}, not loaded for safety; pass --clip.checkpoint "
                    f"a state dict of tensors (.pt/.bin/.safetensors)"
                ) from None
            if config.checkpoint is not None:
                raise UserInputError(
                    f"could not load CLIP checkpoint {config.checkpoint} as {model_name} ({exception_line(exc)}): pass "
                    f"--clip.checkpoint a weights file of that architecture, or the matching --clip.model"
                ) from None
            if weights is not None:
                raise UserInputError(
                    f"open_clip could not load {model_name}/{weights} (no network? {exception_line(exc, 120)}): download "
                    f"it on a connected machine (open_clip caches it under ~/.cache/huggingface) or pass "
                    f"--clip.checkpoint FILE"
                ) from None
            raise UserInputError(f"open_clip could not build {model_name} ({exception_line(exc)})") from None
        model.eval()
        model.requires_grad_(False)
        self.model = model
        # The architecture as open_clip resolved it: a --clip.model-config JSON edited in place changes the key.
        self._architecture = open_clip.get_model_config(model_name.replace("/", "-"))
        if self.random_weights:
            CONSOLE.print(
                f"[yellow]CLIP {escape(model_name)} has random weights: features measure the plumbing, not CLIP[/yellow]",
                highlight=False,
            )

        pre = open_clip.get_model_preprocess_cfg(model)
        size = pre.get("size", getattr(model.visual, "image_size", 224))
        if isinstance(size, int):
            size = (size, size)
        self.image_size = (int(size[0]), int(size[1]))
        mean = pre.get("mean", open_clip.OPENAI_DATASET_MEAN)
        std = pre.get("std", open_clip.OPENAI_DATASET_STD)
        self._mean = torch.tensor(mean, dtype=torch.float32, device=self.device).view(1, 3, 1, 1)
        self._std = torch.tensor(std, dtype=torch.float32, device=self.device).view(1, 3, 1, 1)
        conv = getattr(model.visual, "conv1", None)
        self._input_dtype = conv.weight.dtype if conv is not None else next(model.visual.parameters()).dtype
        self.tokenizer = open_clip.get_tokenizer(model_name)
        self._embedding_dim: Optional[int] = None

    # ------------------------------------------------------------------------------------------------------
    def cache_key(self) -> Dict[str, Any]:
        """What identifies these features: the one CLIP identity of the options
        (:func:`nvsmask3d.settings.identity.clip_identity`: architecture, weights, precision, QuickGELU; not where or
        in what chunks CLIP runs), the precision as it was resolved here."""
        return {"type": type(self).__name__, **clip_identity(self.config), "precision": str(self.precision)}

    @property
    def embedding_dim(self) -> int:
        """Feature dimension D (768 for ViT-L-14-336)."""
        if self._embedding_dim is None:
            proj = getattr(self.model.visual, "proj", None)
            if isinstance(proj, torch.Tensor):
                self._embedding_dim = int(proj.shape[-1])
            else:
                probe = torch.zeros(1, 3, *self.image_size)
                self._embedding_dim = int(self.encode_images(probe).shape[-1])
        return self._embedding_dim

    def preprocess(self, images: Tensor) -> Tensor:
        """CLIP input of a chunk of prompt images: float32 on the encoder's device, resized, clamped, normalised,
        cast to the model's input dtype. ``images``: [B, 3, H, W] floats in 0..1 (uint8 is scaled by 1/255)."""
        if images.dtype == torch.uint8:
            x = images.to(self.device, non_blocking=True).float().div_(255.0)
        else:
            x = images.to(self.device, dtype=torch.float32, non_blocking=True)
        if tuple(x.shape[-2:]) != self.image_size:
            x = F.interpolate(x, size=self.image_size, mode="bicubic", align_corners=False, antialias=True)
            x = x.clamp_(0.0, 1.0)
        x = (x - self._mean) / self._std
        return x.to(self._input_dtype)

    @property
    def image_tower_mode(self) -> str:
        """The image tower in use: 'eager', 'fused' or 'compiled' (``ClipConfig.image_tower`` resolved)."""
        mode = getattr(self.config, "image_tower", "auto")
        if mode == "auto":
            half = self.precision in ("fp16", "bf16")
            mode = "fused" if half and self.device.type == "cuda" else "eager"
        if mode == "compiled" and getattr(self, "_compile_failed", False):
            mode = "fused"
        return mode

    @property
    def activation(self) -> str:
        """The image tower's MLP activation as built: 'QuickGELU', 'QuickGELU (fused)' or 'GELU'."""
        return activation_name(self.model.visual)

    @property
    def attention_mode(self) -> str:
        """The attention kernel in use (``ClipConfig.attention``; 'auto' after a kernel could not run)."""
        if getattr(self, "_attention_failed", False):
            return "auto"
        return getattr(self.config, "attention", "auto")

    def _image_tower(self):
        """The callable that maps preprocessed images [B, 3, S, S] to unnormalised features [B, D] (set up once)."""
        mode = self.image_tower_mode
        cached = getattr(self, "_tower", None)
        if cached is not None and cached[0] == mode:
            return cached[1]
        visual = self.model.visual
        fp8 = getattr(self.config, "fp8", "off")
        if fp8 != "off" and not getattr(self, "_fp8_done", False):  # check_clip_config refused unsupported devices
            convert_mlp_to_fp8(visual, fp8)
            self._fp8_done = True
        if mode in ("fused", "compiled"):
            fuse_layer_norms(visual)
            fuse_quick_gelus(visual)
        fn = visual
        if mode == "compiled":
            fn = torch.compile(visual, dynamic=False)
        self._tower = (mode, fn)
        return fn

    def _encode_chunk(self, x: Tensor) -> Tensor:
        """Unnormalised features of one preprocessed chunk [B, 3, S, S], B <= batch_size, with the attention
        kernel of ``ClipConfig.attention`` (torch's own choice after that kernel failed once, one warning)."""
        attention = self.attention_mode
        if attention == "auto":
            return self._run_tower(x)
        try:
            with attention_kernel(attention):
                return self._run_tower(x)
        except torch.OutOfMemoryError:
            raise
        except RuntimeError as exc:
            print_warning(f"CLIP attention kernel {attention!r} cannot run here ({exception_line(exc, 160)}); "
                          "letting torch choose (--clip.attention auto)")
            self._attention_failed = True
            return self._run_tower(x)

    def _run_tower(self, x: Tensor) -> Tensor:
        tower = self._image_tower()
        if self.image_tower_mode != "compiled":
            return tower(x)
        bs = self.config.batch_size
        n = x.shape[0]
        if n < bs:  # one fixed shape: no recompilation for the last chunk
            x = torch.cat([x, x.new_zeros((bs - n, *x.shape[1:]))])
        try:
            return tower(x)[:n]
        except Exception as exc:  # inductor/triton missing or failing on this machine: the fused tower instead
            print_warning(f"torch.compile of the CLIP image tower failed ({exception_line(exc, 160)}); "
                          "using the fused eager tower")
            self._compile_failed = True
            return self._image_tower()(x[:n])

    @torch.inference_mode()
    def encode_images(self, images: Float[Tensor, "p 3 s s"]) -> Float[Tensor, "p d"]:
        """L2-normalised float32 features [P, D] (encoder's device) of prompt images [P, 3, S, S] in 0..1.

        Encoded in chunks of ``batch_size`` through the image tower of ``ClipConfig.image_tower``; the result does
        not depend on the chunking or the tower beyond float rounding.
        """
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be [P, 3, H, W], got {tuple(images.shape)}")
        out: List[Tensor] = []
        bs = self.config.batch_size
        n = images.shape[0]
        # On a CPU this is the longest stage; one chunk (a viewer query) needs no bar.
        with progress_bar("CLIP image features", unit="prompts", disable=n <= bs) as bar:
            task = bar.add_task("clip", total=n)
            for start in range(0, n, bs):
                x = self.preprocess(images[start : start + bs])
                f = self._encode_chunk(x)
                out.append(F.normalize(f.float(), dim=-1))
                bar.advance(task, x.shape[0])
        if not out:
            return torch.zeros(0, self.embedding_dim, device=self.device)
        return torch.cat(out, dim=0)

    def encode_prompts(self, batch: PromptBatch) -> Float[Tensor, "p d"]:
        """[P, D] features of a prompt batch: :meth:`encode_images` of its images."""
        return self.encode_images(batch.images)

    @torch.inference_mode()
    def encode_text(self, texts: Sequence[str], template: Optional[str] = None) -> Float[Tensor, "t d"]:
        """L2-normalised float32 features [T, D] (encoder's device) of ``texts``; with ``template`` (e.g.
        ``"a photo of a {}."``) each text is ``template.format(text)``."""
        if isinstance(texts, str):
            texts = [texts]
        strings = [format_text(t, template) for t in texts]
        for text in strings:
            check_clip_text(text, self.tokenizer)
        out: List[Tensor] = []
        bs = self.config.batch_size
        with progress_bar("CLIP text features", unit="texts", disable=len(strings) <= bs) as bar:
            task = bar.add_task("clip", total=len(strings))
            for start in range(0, len(strings), bs):
                tokens = self.tokenizer(strings[start : start + bs]).to(self.device)
                f = self.model.encode_text(tokens)
                out.append(F.normalize(f.float(), dim=-1))
                bar.advance(task, tokens.shape[0])
        if not out:
            return torch.zeros(0, self.embedding_dim, device=self.device)
        return torch.cat(out, dim=0)

    def __repr__(self) -> str:
        return f"ClipEncoder({self.weights_source}, {self.precision} on {self.device}, input {self.image_size})"


def format_text(text: str, template: Optional[str] = None) -> str:
    """``template.format(text)``, or ``text`` when no template; a template ``str.format`` cannot fill with one
    name is one line (:mod:`nvsmask3d.settings.template`)."""
    return fill_template(template, text)


def check_clip_text(text: str, tokenizer: Any) -> None:
    """One line for a text CLIP cannot read as given: empty, or longer than the tokenizer's context (77 tokens for
    open_clip's models, start and end tokens included), which the tokenizer would silently cut."""
    if not text.strip():
        raise UserInputError(f"CLIP text {text!r} is empty; pass a word or phrase (class names, template, query)")
    context = getattr(tokenizer, "context_length", None)
    encode = getattr(tokenizer, "encode", None)
    if context is None or encode is None:  # a tokenizer without a public encode: nothing to count with
        return
    count = len(encode(text)) + 2  # the start and end tokens
    if count > context:
        short = text if len(text) <= 60 else text[:57] + "..."
        raise UserInputError(
            f"CLIP text {short!r} is {count} tokens, more than the {context} CLIP reads; shorten it"
        )


def check_clip_texts(config: ClipConfig, texts: Sequence[str], template: Optional[str] = None) -> None:
    """:func:`check_clip_text` of every text (formatted with ``template``) with the tokenizer of ``config.model``,
    before any model is loaded (the tokenizer needs no weights)."""
    open_clip = _import_open_clip()
    tokenizer = open_clip.get_tokenizer(config.model)
    for text in texts:
        check_clip_text(format_text(text, template), tokenizer)


def build_encoder(config: Union[ClipConfig, EncoderProtocol, None] = None) -> EncoderProtocol:
    """The one factory of encoders: a :class:`ClipEncoder` loaded from ``config`` (None: the default
    :class:`ClipConfig`), or an encoder passed in, unchanged (so callers may take either)."""
    if config is None or isinstance(config, ClipConfig):
        return ClipEncoder(config)
    if isinstance(config, EncoderProtocol):
        return config
    raise TypeError(f"expected a ClipConfig or an encoder, got {type(config).__name__}")
