"""What a result is keyed by: one digest of a JSON-able payload, one stamp of a file, one identity of a CLIP model.

Every cache (prompt features, labels, a dataparser's derived files) and every benchmark hash calls these, so two
caches never disagree about whether an input changed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Dict, List, Optional

DIGEST_HEX = 16
"""Hex digits of :func:`digest` (64 bits: a collision between two settings of one scene is not a concern)."""

CLIP_RUNTIME_FIELDS = ("batch_size", "device", "cache_dir", "image_tower", "attention")
"""ClipConfig fields that say where, in what chunks and through which (numerically equivalent) tower and attention
kernel CLIP runs, not which features it gives."""


def jsonable(value: Any) -> Any:
    """``value`` with dataclasses, paths, tuples and mappings turned into JSON types (other objects by ``str``)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def digest(payload: Any, length: int = DIGEST_HEX) -> str:
    """``length`` hex digits of the SHA-256 of ``payload`` as sorted-key JSON (:func:`jsonable` first)."""
    text = json.dumps(jsonable(payload), sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:length]


def file_stamp(path: Optional[os.PathLike | str], hash_contents: bool = False) -> Optional[List]:
    """[resolved path, size, mtime_ns] of a file, or [resolved path, size, sha256] with ``hash_contents`` (for
    files rewritten with preserved timestamps); None for no path; [path, None, None] for a file that does not
    exist. A replaced, rewritten or moved file gets a new stamp."""
    if not path:
        return None
    p = Path(path)
    if not p.exists():
        return [str(p), None, None]
    st = p.stat()
    if not hash_contents:
        return [str(p.resolve()), st.st_size, st.st_mtime_ns]
    h = hashlib.sha256()
    with open(p, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            h.update(block)
    return [str(p.resolve()), st.st_size, h.hexdigest()]


def clip_identity(clip: Any) -> Dict[str, Any]:
    """What decides a CLIP model's features, from its options alone (no model is built, so a cached entry is found
    without CLIP): the architecture name and JSON (by :func:`file_stamp`), the weights (pretrained tag, or the
    checkpoint by stamp, or the seed of random weights), the precision and QuickGELU as resolved, and the input
    QuickGELU option, and FP8 linears when they are on (absent when off, so keys made before the option stay
    valid). Not the batch size, device, cache folder, tower or attention kernel (:data:`CLIP_RUNTIME_FIELDS`).

    ``clip``: a :class:`~nvsmask3d.settings.clip_options.ClipConfig` (its ``precision`` "auto" is resolved by
    :func:`resolved_precision`, since it means fp16 on CUDA and fp32 on the CPU)."""
    random_weights = clip.pretrained is None and clip.checkpoint is None
    key: Dict[str, Any] = {
        "model": clip.model,
        "model_config": file_stamp(clip.model_config),
        "pretrained": clip.pretrained,  # with a checkpoint too: with quick_gelu None the tag decides QuickGELU
        "checkpoint": file_stamp(clip.checkpoint),
        "precision": resolved_precision(clip),
        "quick_gelu": clip.quick_gelu,  # None: as the pretrained tag records it, which (model, pretrained) fix
    }
    if random_weights:
        key["seed"] = int(clip.seed)
    fp8 = getattr(clip, "fp8", "off")
    if fp8 != "off":  # quantised linears: other features (beyond rounding) from the same weights
        key["fp8"] = fp8
    return key


def _file_name_and_size(path: Optional[os.PathLike | str]) -> Optional[List]:
    """[file name, size] of a file (None for no path, size None when it does not exist): a stamp that a copy on
    another machine keeps."""
    if not path:
        return None
    p = Path(path)
    return [p.name, p.stat().st_size if p.is_file() else None]


def clip_weights_identity(clip: Any) -> Dict[str, Any]:
    """Which CLIP weights made a feature, comparable across machines (exported features, ``query --features``):
    the architecture name and its JSON, the pretrained tag, the checkpoint, QuickGELU and, for random weights, the
    seed. Files by name and size (a checkpoint copied elsewhere is the same weights), not by resolved path and
    modification time as :func:`clip_identity` keys the caches; and no precision: fp16 and fp32 features of the
    same weights differ by rounding, not by model. ``clip``: a ClipConfig."""
    key: Dict[str, Any] = {
        "model": clip.model,
        "model_config": _file_name_and_size(clip.model_config),
        "pretrained": clip.pretrained,  # with a checkpoint too, as clip_identity: it may decide QuickGELU
        "checkpoint": _file_name_and_size(clip.checkpoint),
        "quick_gelu": clip.quick_gelu,
    }
    if clip.pretrained is None and clip.checkpoint is None:
        key["seed"] = int(clip.seed)
    return key


def resolved_device(device: Optional[str]) -> str:
    """'cuda' or 'cpu' for None (torch is asked only then, and only if it is already imported or importable)."""
    if device:
        return str(device)
    try:
        import torch  # noqa: PLC0415  (the floor imports no torch at module top; a None device needs it)

        return "cuda" if torch.cuda.is_available() else "cpu"
    except ImportError:
        return "cpu"


def resolved_precision(clip: Any) -> str:
    """The precision CLIP runs at: 'auto' is fp16 on CUDA and fp32 elsewhere."""
    if clip.precision != "auto":
        return str(clip.precision)
    return "fp16" if resolved_device(clip.device).startswith("cuda") else "fp32"

