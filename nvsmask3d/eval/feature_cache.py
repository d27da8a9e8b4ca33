"""The prompt-feature cache of a trained scene: keyed by the content of everything that makes a feature
(docs/method.md#clip, #prompts).

A cached entry is reused only when its key is unchanged. The key covers:

* every file the features are made from: the checkpoint(s), the proposals (or ground truth), the points, the
  dataset images and, with sensor depth, the depth maps, each as a cheap fingerprint (resolved path, size,
  modification time) or, with ``hash_contents``, the SHA-256 of its bytes;
* the depth source actually used (sensor or rendered);
* every evaluation option that can change a prompt or a feature: all :class:`~nvsmask3d.eval.labelling.EvalConfig`
  fields except the few in :data:`NOT_FEATURE_FIELDS` (options added later are covered by default), and the
  resolved view settings except the pure scheduling knobs;
* the encoder's identity (:meth:`EncoderProtocol.cache_key`: model, weights, precision; a random-weight encoder
  by its seed) and the SAM refiner's.

Entries are written atomically (temporary file, then rename), so concurrent writers never leave a torn file; an
entry that cannot be read (truncated, foreign) is reported in one line, deleted and recomputed. So is an entry that
reads but does not hold what the scene and settings make (:class:`ExpectedEntry`): features of another width than
the encoder's, a NaN or infinite feature, a proposal id outside the scene's proposals, a camera id outside the
scene's cameras (reference views) or the interpolated poses the settings can make: a key only says which inputs an
entry was made from, so an entry copied or edited under a key is checked against what that key promises. The cache
is best effort: an entry that cannot be written (full disk, read-only folder) is one warning line, and the run goes
on.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, Optional, Sequence

import torch
from rich.markup import escape
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError, exception_line, print_warning
from nvsmask3d.data.io import DiskFullError, atomic_write_bytes
from nvsmask3d.data.untrusted import load_torch_file
from nvsmask3d.settings import identity
from nvsmask3d.settings.identity import file_stamp, jsonable

CACHE_VERSION = 4
"""Bumped whenever the prompts or features of a configuration change (v3: SAM rounds of points without the +0.5
shift, the interpolated-view protocol's occlusion handling, content-based keys; v4: keyed by the resolved settings
and the one CLIP identity of :mod:`nvsmask3d.settings.identity`)."""

NOT_FEATURE_FIELDS = frozenset(
    {"use_cache", "hash_inputs", "batched", "confidence", "template", "fusion", "alpha", "vocabulary",
     "class_list", "dataset", "sources", "protocol", "query_names", "headline", "unseen", "sam_reference_crops"}
)
""":class:`~nvsmask3d.settings.run.RunSettings` fields that change neither a prompt nor a prompt feature (they act
after the features, only on scheduling, or say where a value came from); every other field is part of the key."""

SCHEDULING_KNOBS = frozenset(
    {"render_chunk", "batched", "group_views", "image_workers", "image_cache_bytes", "window_renders"}
)
"""View-setting fields that only schedule the work (the prompts are the same); left out of the key."""

ENTRY_KEYS = ("features", "is_interpolated", "instance", "camera")
"""What an entry holds: [P, D] features and, per prompt, whether it is interpolated, its proposal and camera."""


def files_fingerprint(paths: Iterable[os.PathLike | str], hash_contents: bool = False) -> Dict[str, Any]:
    """One digest over the fingerprints of many files (the images, the depth maps), and how many there are."""
    digest = hashlib.sha256()
    count = 0
    for path in paths:
        digest.update(json.dumps(file_stamp(path, hash_contents)).encode())
        count += 1
    return {"count": count, "digest": digest.hexdigest()}


def config_key(config: Any, exclude: Iterable[str] = ()) -> Dict[str, Any]:
    """The dataclass ``config`` as a dict, without the fields named in ``exclude`` (values made JSON-able)."""
    assert is_dataclass(config), type(config)
    skip = set(exclude)
    return {f.name: jsonable(getattr(config, f.name)) for f in fields(config) if f.name not in skip}


def views_key(views_config: Any) -> Dict[str, Any]:
    """The resolved view settings without the scheduling knobs (nested configs included)."""

    def strip(d: Any) -> Any:
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if k not in SCHEDULING_KNOBS}
        return d

    return strip(jsonable(views_config))


def digest(payload: Dict[str, Any]) -> str:
    """The key of a JSON-able payload, with the cache version (:func:`nvsmask3d.settings.identity.digest`)."""
    return identity.digest({"version": CACHE_VERSION, **payload})


def scene_inputs_key(
    checkpoints: Sequence[os.PathLike | str],
    image_files: Sequence[os.PathLike | str],
    points_file: Optional[os.PathLike | str],
    proposals_file: Optional[os.PathLike | str],
    depth_source: Optional[str],
    depth_files: Optional[Sequence[os.PathLike | str]],
    hash_contents: bool = False,
) -> Dict[str, Any]:
    """The file part of the key: checkpoints, images, points, proposals and (sensor depth only) the depth maps."""
    return {
        "checkpoints": [file_stamp(c, hash_contents) for c in sorted(str(c) for c in checkpoints)],
        "images": files_fingerprint(image_files, hash_contents),
        "points": file_stamp(points_file, hash_contents),
        "proposals": file_stamp(proposals_file, hash_contents),
        "depth_source": depth_source,
        "depth": files_fingerprint(depth_files or [], hash_contents) if depth_source == "sensor" else None,
    }


@dataclass(frozen=True)
class ExpectedEntry:
    """What an entry of one scene and one set of settings can hold; anything else is not that scene's features."""

    dim: int
    """Feature width D of the encoder (the CLIP identity in the key): every row has D values."""
    num_proposals: int
    """Proposals M of the scene: every proposal id lies in [0, M)."""
    num_cameras: int
    """Dataset cameras C of the scene: the camera id of a reference view lies in [0, C)."""
    num_interpolated: int
    """Most interpolated poses the settings make (M · N_interp · (k − 1)): the camera id of an interpolated view
    lies in [0, this)."""


def entry_problem(entry: Dict[str, Tensor], expected: ExpectedEntry) -> Optional[str]:
    """Why ``entry`` (tensors of :data:`ENTRY_KEYS`, consistent shapes) is not features of ``expected``'s scene and
    settings, in words; None when it can be."""
    features, interpolated = entry["features"], entry["is_interpolated"]
    instance, camera = entry["instance"], entry["camera"]
    if not features.is_floating_point():
        return f"features of type {features.dtype}, not floating point"
    if features.shape[1] != expected.dim:
        return f"features are {features.shape[1]}-d, this CLIP's are {expected.dim}-d"
    # NaN and infinity survive a row sum: only rows whose sum is not finite are looked at element by element (a full
    # isfinite pass costs more than the rest of the check on a large entry).
    suspect = ~torch.isfinite(features.sum(dim=1))
    bad = int((~torch.isfinite(features[suspect]).all(dim=1)).sum()) if bool(suspect.any()) else 0
    if bad:
        return f"{bad} of {features.shape[0]} features hold NaN or infinity"
    if interpolated.dtype != torch.bool or instance.is_floating_point() or instance.dtype == torch.bool or (
            camera.is_floating_point() or camera.dtype == torch.bool):
        return "ids of the wrong type (is_interpolated must be bool, instance and camera integers)"
    if features.shape[0] == 0:
        return None
    if int(instance.min()) < 0 or int(instance.max()) >= expected.num_proposals:
        return (f"proposal ids {int(instance.min())}..{int(instance.max())}, the scene has {expected.num_proposals} "
                "proposals")
    for kind, rows, count in (("reference", ~interpolated, expected.num_cameras),
                              ("interpolated", interpolated, expected.num_interpolated)):
        ids = camera[rows]
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= count):
            return f"{kind} camera ids {int(ids.min())}..{int(ids.max())}, these settings have {count}"
    return None


class _Misfit(ValueError):
    """An entry that reads but does not hold what its key promises."""


def load_entry(path: Path, expected: Optional[ExpectedEntry] = None) -> Optional[Dict[str, Tensor]]:
    """A cached entry, or None when there is none. An unreadable or malformed entry, or one that does not fit
    ``expected`` (:func:`entry_problem`), is reported in one line, deleted, and None returned (the caller recomputes
    and rewrites it)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        entry = load_torch_file(path, "feature cache entry", "discarded, recomputing")
        if not isinstance(entry, dict) or any(not isinstance(entry.get(k), Tensor) for k in ENTRY_KEYS):
            raise ValueError(f"expected tensors {', '.join(ENTRY_KEYS)}")
        n = entry["features"].shape[0]
        if entry["features"].ndim != 2 or any(entry[k].shape != (n,) for k in ENTRY_KEYS[1:]):
            raise ValueError("inconsistent tensor shapes")
        problem = None if expected is None else entry_problem(entry, expected)
        if problem is not None:
            raise _Misfit(problem)
    except Exception as err:  # truncated zip, pickled objects, wrong content: all mean "recompute"
        if isinstance(err, UserInputError):  # pickled objects: refused, never unpickled
            print_warning(err)
        elif isinstance(err, _Misfit):
            print_warning(f"{path}: feature cache entry does not fit this scene and these settings ({err}); "
                          "discarded, recomputing")
        else:
            print_warning(f"{path}: unreadable feature cache entry ({exception_line(err, 140)}); discarded, recomputing")
        try:
            path.unlink()
        except OSError:
            pass
        return None
    return {k: entry[k] for k in ENTRY_KEYS}


def store_entry(path: Path, features: Tensor, is_interpolated: Tensor, instance: Tensor, camera: Tensor) -> bool:
    """Write an entry atomically (concurrent writers of one key each rename a complete file into place).

    Best effort: the cache only saves time, so a cache that cannot be written (full disk, read-only folder) is one
    warning line and False; the evaluation goes on without it."""
    path = Path(path)
    entry = {"features": features, "is_interpolated": is_interpolated, "instance": instance, "camera": camera}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()  # in memory first: the size is known, so a full disk says how much it needed
        torch.save(entry, buf)
        atomic_write_bytes(path, buf.getvalue())
    except (OSError, DiskFullError) as err:
        reason = err.reason if isinstance(err, DiskFullError) else (err.strerror or exception_line(err, 140))
        CONSOLE.print(
            f"[yellow]warning:[/yellow] {escape(str(path))}: prompt features not cached: {escape(reason)}; "
            "the evaluation goes on without the cache",
            soft_wrap=True, highlight=False,
        )
        return False
    return True
