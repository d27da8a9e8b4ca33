"""Exported per-proposal CLIP features (``nvsmask3d eval --export-features DIR``), read back by ``nvsmask3d query
--features`` without any CLIP image pass (docs/evaluation.md#exported-features).

Per scene, two files in ``DIR``:

* ``<scene>_features.npy``: [P, D] float32, the fused (WFB or averaged) L2-normalised CLIP feature of every proposal
  of the scene, one row per proposal in proposal order (the rows of the scene's proposals after the proposal
  filters); a proposal no view saw has a row of zeros and ``has_feature`` False;
* ``<scene>_features.json``: what the rows are: ``proposal_ids`` (each row's column in the proposals file),
  ``has_feature``, ``points`` (points per proposal), ``reference_views`` and ``interpolated_views`` (the views that
  fed each row), the scene's point count, the CLIP that made them (``clip.weights``: the comparable identity of
  :func:`~nvsmask3d.settings.identity.clip_weights_identity`; ``clip.identity``: the caches' identity, with the
  checkpoint's stamp and the precision), every resolved setting (``settings``), and the SHA-256 and shape of the
  ``.npy`` it describes (written after it, so a ``.npy`` of another export is never taken for this one's).

Both are read as untrusted files: ``np.load`` with ``allow_pickle=False``, the array's dtype, shape and finiteness
and every JSON field checked against each other; anything off is one :class:`UserInputError` line. numpy only.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np

import nvsmask3d
from nvsmask3d.console import UserInputError
from nvsmask3d.data.io import atomic_write_bytes
from nvsmask3d.data.ownership import FEATURES, mark_folder
from nvsmask3d.data.untrusted import printable_path

FORMAT = "nvsmask3d-proposal-features"
"""The JSON's ``format``."""
VERSION = 1
"""The JSON's ``version``; bumped when the content changes."""
MAX_JSON_BYTES = 64 << 20
"""A features JSON larger than this is refused (a scene's is a few hundred kilobytes)."""
NORM_TOLERANCE = 1e-3
"""A row with a feature must have unit norm within this (the features are L2-normalised)."""
COMMAND = "nvsmask3d eval --export-features"


@dataclass(frozen=True)
class ExportedFeatures:
    """One scene's exported features, checked."""

    scene: str
    """The scene's name."""
    features: np.ndarray
    """[P, D] float32 fused features in proposal order (zero rows where ``has_feature`` is False)."""
    proposal_ids: np.ndarray
    """[P] int64: each row's column in the proposals file."""
    has_feature: np.ndarray
    """[P] bool: the rows that are features."""
    points: np.ndarray
    """[P] int64 points per proposal."""
    reference_views: np.ndarray
    """[P] int64 reference views per proposal."""
    interpolated_views: np.ndarray
    """[P] int64 interpolated views per proposal."""
    num_points: int
    """Points of the scene."""
    clip: Mapping[str, Any]
    """``weights`` (compared by ``query --features``) and ``identity`` of the CLIP that made them."""
    settings: Mapping[str, Any]
    """The resolved settings that made them (``RunSettings.record()``)."""
    path: Path
    """The ``.npy`` read."""


def features_paths(folder: Path, scene: str) -> Tuple[Path, Path]:
    """(``folder/<scene>_features.npy``, ``folder/<scene>_features.json``)."""
    return Path(folder) / f"{scene}_features.npy", Path(folder) / f"{scene}_features.json"


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def write_scene_features(
    folder: Path,
    scene: str,
    features: np.ndarray,
    has_feature: np.ndarray,
    proposal_ids: np.ndarray,
    points: np.ndarray,
    reference_views: np.ndarray,
    interpolated_views: np.ndarray,
    num_points: int,
    clip: Mapping[str, Any],
    settings: Mapping[str, Any],
) -> Tuple[Path, Path]:
    """Write one scene's features into ``folder`` (created and marked as a features folder,
    :mod:`nvsmask3d.data.ownership`): the ``.npy`` first, then the JSON that describes it; each atomically.

    Args:
        folder: the export folder (``--export-features``); the caller checked that it may be written.
        scene: the scene's name (names the files).
        features: [P, D] fused features (NaN rows allowed where ``has_feature`` is False: written as zeros).
        has_feature: [P] bool.
        proposal_ids: [P] each row's column in the proposals file.
        points, reference_views, interpolated_views: [P] counts per proposal.
        num_points: the scene's points.
        clip: ``{"weights": clip_weights_identity(...), "identity": clip_identity(...)}`` and anything more.
        settings: the resolved settings (``RunSettings.record()``).

    Returns:
        (the ``.npy``, the JSON).
    """
    has = np.asarray(has_feature, dtype=bool).reshape(-1)
    rows = np.asarray(features, dtype=np.float32)
    assert rows.ndim == 2 and rows.shape[0] == has.shape[0], (rows.shape, has.shape)
    rows = np.where(has[:, None], rows, np.float32(0.0)).astype(np.float32)
    assert np.all(np.isfinite(rows)), "a proposal with a feature has a non-finite one"
    data = _npy_bytes(np.ascontiguousarray(rows))
    npy, meta = features_paths(folder, scene)
    record = {
        "format": FORMAT,
        "version": VERSION,
        "written_by": {"command": COMMAND, "version": nvsmask3d.__version__},
        "scene": scene,
        "num_points": int(num_points),
        "features_file": npy.name,
        "shape": [int(rows.shape[0]), int(rows.shape[1])],
        "dtype": "float32",
        "sha256": hashlib.sha256(data).hexdigest(),
        "proposal_ids": [int(i) for i in np.asarray(proposal_ids).tolist()],
        "has_feature": [bool(h) for h in has.tolist()],
        "points": [int(n) for n in np.asarray(points).tolist()],
        "reference_views": [int(n) for n in np.asarray(reference_views).tolist()],
        "interpolated_views": [int(n) for n in np.asarray(interpolated_views).tolist()],
        "clip": dict(clip),
        "settings": dict(settings),
    }
    mark_folder(folder, FEATURES, COMMAND)
    atomic_write_bytes(npy, data)
    atomic_write_bytes(meta, json.dumps(record, indent=1, default=str).encode("utf-8"))
    return npy, meta


def _ints(record: Dict[str, Any], name: str, count: int, low: int = 0) -> np.ndarray:
    value = record.get(name)
    if (not isinstance(value, list) or len(value) != count
            or any(isinstance(v, bool) or not isinstance(v, int) or v < low for v in value)):
        raise ValueError(f"{name} must be a list of {count} integers >= {low}")
    return np.asarray(value, dtype=np.int64).reshape(count)


def _check(record: Any, array: np.ndarray, data_digest: str, npy: Path) -> ExportedFeatures:
    """The :class:`ExportedFeatures` of a JSON record and its array; ValueError says what does not fit."""
    if not isinstance(record, dict) or record.get("format") != FORMAT or record.get("version") != VERSION:
        raise ValueError(f"its JSON is not a version {VERSION} {FORMAT} record")
    if record.get("features_file") != npy.name:
        raise ValueError(f"its JSON describes {record.get('features_file')!r}, not {npy.name}")
    if record.get("sha256") != data_digest:
        raise ValueError("its content is not what its JSON records (another export's, or edited since)")
    if array.dtype != np.float32 or array.ndim != 2:
        raise ValueError(f"a {array.dtype} array of shape {array.shape}, not [P, D] float32")
    if list(array.shape) != record.get("shape"):
        raise ValueError(f"shape {list(array.shape)}, its JSON says {record.get('shape')}")
    p = int(array.shape[0])
    if array.shape[1] < 1:
        raise ValueError("features of dimension 0")
    if not np.all(np.isfinite(array)):
        raise ValueError("non-finite features")
    has = record.get("has_feature")
    if not isinstance(has, list) or len(has) != p or any(not isinstance(h, bool) for h in has):
        raise ValueError(f"has_feature must be a list of {p} booleans")
    has_np = np.asarray(has, dtype=bool).reshape(p)
    norms = np.linalg.norm(array.astype(np.float64), axis=1)
    if np.any(np.abs(norms[has_np] - 1.0) > NORM_TOLERANCE) or np.any(norms[~has_np] != 0):
        raise ValueError("rows with a feature must have unit norm and rows without one be zero")
    ids = _ints(record, "proposal_ids", p)
    if len(set(ids.tolist())) != p:
        raise ValueError("proposal_ids repeat an id")
    num_points = record.get("num_points")
    if isinstance(num_points, bool) or not isinstance(num_points, int) or num_points < 1:
        raise ValueError("num_points must be a positive integer")
    points = _ints(record, "points", p)
    if np.any(points > num_points):
        raise ValueError(f"a proposal has more points than the scene's {num_points}")
    clip, settings, scene = record.get("clip"), record.get("settings"), record.get("scene")
    if not isinstance(clip, dict) or not isinstance(clip.get("weights"), dict):
        raise ValueError("no CLIP identity (clip.weights)")
    if not isinstance(settings, dict) or not isinstance(scene, str) or not scene:
        raise ValueError("no settings or no scene name")
    return ExportedFeatures(scene, np.array(array), ids, has_np, points, _ints(record, "reference_views", p),
                            _ints(record, "interpolated_views", p), num_points, clip, settings, npy)


def read_scene_features(path: Path, option: str = "--features") -> ExportedFeatures:
    """One scene's exported features: ``path`` is its ``<scene>_features.npy`` or its ``<scene>_features.json``
    (the other file is found beside it). Whatever cannot be read or does not fit is one :class:`UserInputError`
    line naming ``option`` and the file."""
    path = Path(path)
    if path.name.endswith("_features.json"):
        npy, meta = path.with_name(path.name[: -len(".json")] + ".npy"), path
    else:
        npy, meta = path, path.with_suffix(".json")
    shown = printable_path(path)
    fix = "pass a <scene>_features.npy that nvsmask3d eval --export-features wrote"
    for file in (npy, meta):
        if not file.is_file():
            raise UserInputError(f"{option} {shown}: {printable_path(file)} not found; {fix}")
    if meta.stat().st_size > MAX_JSON_BYTES:
        raise UserInputError(f"{option} {shown}: {printable_path(meta)} is larger than a features record can be; "
                             f"{fix}")
    try:
        record = json.loads(meta.read_bytes().decode("utf-8"))
        data = npy.read_bytes()
        array = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(array, np.ndarray):
            raise ValueError("not one array")
        return _check(record, array, hashlib.sha256(data).hexdigest(), npy)
    except (OSError, ValueError, UnicodeDecodeError, EOFError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err).splitlines()[0][:160]
        raise UserInputError(f"{option} {shown}: {reason}; {fix}") from None


def clip_mismatch(found: Mapping[str, Any], asked: Mapping[str, Any]) -> Optional[str]:
    """Why features of CLIP ``found`` (``ExportedFeatures.clip["weights"]``) cannot be compared with texts of CLIP
    ``asked`` (:func:`~nvsmask3d.settings.identity.clip_weights_identity` of ``--clip.*``), in words; None when they
    are the same weights."""
    if dict(found) == dict(asked):
        return None

    def words(identity: Mapping[str, Any]) -> str:
        checkpoint = identity.get("checkpoint")
        weights = (f"checkpoint {checkpoint[0]}" if isinstance(checkpoint, list) and checkpoint
                   else identity.get("pretrained") or f"random weights (seed {identity.get('seed')})")
        return f"{identity.get('model')} {weights}"

    was, now = words(found), words(asked)
    if was == now:
        differs = sorted(k for k in set(found) | set(asked) if found.get(k) != asked.get(k))
        was, now = f"{was} ({', '.join(f'{k} {found.get(k)}' for k in differs)})", \
            f"({', '.join(f'{k} {asked.get(k)}' for k in differs)})"
    return f"made with CLIP {was}, not with {now}, which the --clip.* options name"
