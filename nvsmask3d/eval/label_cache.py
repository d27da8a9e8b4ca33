"""The labels ``nvsmask3d eval`` gave a scene, kept beside its feature cache for ``nvsmask3d export``
(docs/export.md#labels).

One JSON file per scene and configuration, ``<run>/nvsmask3d_cache/labels_<key>.json``. The key covers what makes
the labels: the scene's input files (checkpoints, images, points, proposals, sensor depth; the fingerprints of the
feature cache), every evaluation option except the pure scheduling ones (:data:`NOT_LABEL_FIELDS`; ``--vocabulary`` by its names) and the CLIP
identity (:func:`nvsmask3d.settings.identity.clip_identity`: which weights, not where they run). An entry holds the rows of the scene's
proposals that got a label, their label ids, the class names, their scores, and the class list they were chosen
from, so a class list other than the dataset's (a vocabulary) reaches the export unchanged.

The entry is data only (JSON, read with checks on every field, never unpickled); one that cannot be read or does not
fit the scene is one warning line, deleted, and the labels are recomputed. An entry also records the key it was
written under and a SHA-256 of its content, and is checked against what is asked now: its class list (names, ids,
evaluated names) must be the one the settings imply (:func:`asked_classes`: ``--vocabulary``, else the dataset's
list), so an entry copied from another vocabulary, or edited by hand, is a miss and never another list's labels.
Writing is best effort, like the feature cache: a full disk is one warning line and the command goes on.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import numpy as np
from rich.markup import escape

from nvsmask3d.console import CONSOLE, exception_line, print_warning
from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.io import DiskFullError, atomic_write_bytes
from nvsmask3d.data.vocabulary import VOCABULARY, labelling_classes
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval import feature_cache
from nvsmask3d.scene import run_settings
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.identity import clip_identity

LABEL_CACHE_VERSION = 2
"""Bumped when the entries' content changes (v2: the key and a digest of the content are recorded)."""

NOT_LABEL_FIELDS = frozenset({"use_cache", "hash_inputs", "batched", "sources", "protocol", "headline"})
""":class:`~nvsmask3d.settings.run.RunSettings` fields that never change a label or a score (caching and
scheduling only, where a value came from, and which AP a report leads with)."""


@dataclass(frozen=True)
class CachedLabels:
    """The labelled proposals of one scene."""

    rows: np.ndarray
    """[K] int64 rows of the scene's proposals that got a label."""
    label_ids: np.ndarray
    """[K] int64 label ids."""
    label_names: Tuple[str, ...]
    """[K] class names of the label ids."""
    scores: np.ndarray
    """[K] float64 scores."""
    class_list: ClassList
    """The classes the labels were chosen from."""
    num_proposals: int
    """Proposals of the scene when it was labelled."""
    num_points: int
    """Points of the scene when it was labelled."""


def labels_key(trained: Any, settings: EvalConfig, clip: ClipConfig) -> str:
    """The 16-hex-digit key of a scene's labels (see the module docstring); ``trained`` a
    :class:`~nvsmask3d.scene.TrainedScene`."""
    ckpt_dir = trained.checkpoint_dir
    ckpts = sorted(Path(ckpt_dir).glob("*.ckpt")) if ckpt_dir and Path(ckpt_dir).exists() else []
    meta = trained.metadata
    source = meta.proposals_path if settings.proposals == "file" else meta.gt_path
    inputs = feature_cache.scene_inputs_key(ckpts, trained.image_filenames, meta.points_path, source,
                                            trained.depth_source, meta.depth_filenames)
    # resolved, so --top-k 15 and the Replica default are one key; the vocabulary by its names (an edited file is
    # another key)
    options = feature_cache.config_key(run_settings(trained, settings), NOT_LABEL_FIELDS)
    return feature_cache.digest({
        "labels": LABEL_CACHE_VERSION,
        "inputs": inputs,
        "eval": options,
        "clip": clip_identity(clip),
    })


def labels_path(trained: Any, settings: EvalConfig, clip: ClipConfig) -> Optional[Path]:
    """Where the scene's labels of these settings are cached; None when the scene has no cache folder."""
    if trained.cache_dir is None:
        return None
    return Path(trained.cache_dir) / f"labels_{labels_key(trained, settings, clip)}.json"


def asked_classes(trained: Any, settings: EvalConfig) -> ClassList:
    """The classes a scene is labelled with under these settings, as ``nvsmask3d eval`` and ``export`` choose them:
    ``--vocabulary`` (with the dataset's ids when its ground truth can score every name), else the dataset's list."""
    dataset = get_class_list(trained.metadata.defaults.class_list)
    return labelling_classes(settings.vocabulary, dataset, bool(trained.metadata.gt_path))[0]


def _content_digest(entry: Dict[str, Any]) -> str:
    """SHA-256 of an entry's content without its digest field (canonical JSON)."""
    body = {k: v for k, v in entry.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _classes_in_words(classes: ClassList) -> str:
    if classes.name != VOCABULARY:
        return f"the {classes.name} class list"
    names = ", ".join(classes.names)
    return f"the vocabulary {names if len(names) <= 60 else names[:57] + '...'!r}"


def _class_list_problem(found: ClassList, asked: ClassList) -> Optional[str]:
    """Why labels chosen from ``found`` are not labels of ``asked`` (None when the lists are one)."""
    def fields(c: ClassList):
        return c.name, tuple(c.names), tuple(c.ids), tuple(c.eval_names)

    if fields(found) == fields(asked):
        return None
    was, now = _classes_in_words(found), _classes_in_words(asked)
    if was == now:  # the same names with other ids (scored against the ground truth, or not)
        was, now = f"{was} with ids {list(found.ids)[:8]}", f"with ids {list(asked.ids)[:8]}"
    return f"labels {was}, not {now} asked now"


def store_labels(trained: Any, settings: EvalConfig, clip: ClipConfig, result: Any,
                 class_list: ClassList) -> Optional[Path]:
    """Cache the labels of ``result`` (a :class:`~nvsmask3d.eval.labelling.SceneResult` of ``trained``) chosen from
    ``class_list``. Returns the file, or None when nothing was written (no cache folder, a full disk)."""
    rows = getattr(result, "proposal_rows", None)
    if rows is None or trained.cache_dir is None:
        return None
    path = labels_path(trained, settings, clip)
    names = class_list.id_to_name
    label_ids = [int(i) for i in result.label_ids.tolist()]
    entry = {
        "version": LABEL_CACHE_VERSION,
        "key": labels_key(trained, settings, clip),
        "scene": trained.name,
        "num_points": int(trained.scene.points.shape[0]),
        "num_proposals": int(result.num_proposals),
        "class_list": {"name": class_list.name, "names": list(class_list.names), "ids": list(class_list.ids),
                       "eval_names": list(class_list.eval_names)},
        "rows": [int(r) for r in rows.tolist()],
        "label_ids": label_ids,
        "label_names": [names.get(i, "") for i in label_ids],
        "scores": [float(s) for s in result.scores.tolist()],
    }
    entry["digest"] = _content_digest(entry)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, json.dumps(entry, indent=1).encode())
    except (OSError, DiskFullError) as err:
        reason = err.reason if isinstance(err, DiskFullError) else (err.strerror or exception_line(err, 140))
        CONSOLE.print(f"[yellow]warning:[/yellow] {escape(str(path))}: labels not cached: {escape(reason)}",
                      soft_wrap=True, highlight=False)
        return None
    return path


def _int_list(value: Any, what: str) -> np.ndarray:
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, int) for v in value):
        raise ValueError(f"{what} must be a list of integers")
    return np.asarray(value, dtype=np.int64)


def parse_entry(text: str, num_points: int, num_proposals: int, asked: Optional[ClassList] = None,
                key: Optional[str] = None) -> CachedLabels:
    """The :class:`CachedLabels` of an entry's JSON text, checked field by field against a scene of
    ``num_points`` points and ``num_proposals`` proposals; ValueError says what is wrong.

    With ``asked``, the entry's class list must be that list; with ``key``, the entry must have been written under
    that key and its content must match its digest (an entry copied from another key, or edited)."""
    entry = json.loads(text)
    if not isinstance(entry, dict) or entry.get("version") != LABEL_CACHE_VERSION:
        raise ValueError(f"not a version {LABEL_CACHE_VERSION} label entry")
    if entry.get("num_points") != num_points or entry.get("num_proposals") != num_proposals:
        raise ValueError(f"made for {entry.get('num_points')} points and {entry.get('num_proposals')} proposals, "
                         f"the scene has {num_points} and {num_proposals}")
    classes = entry.get("class_list")
    if not isinstance(classes, dict) or not isinstance(classes.get("name"), str):
        raise ValueError("no class list")
    names, evaluated = classes.get("names"), classes.get("eval_names")
    if any(not isinstance(n, list) or any(not isinstance(s, str) for s in n) for n in (names, evaluated)):
        raise ValueError("class names must be lists of strings")
    class_list = ClassList(classes["name"], tuple(names), tuple(_int_list(classes.get("ids"), "class ids").tolist()),
                           tuple(evaluated))
    problem = None if asked is None else _class_list_problem(class_list, asked)
    if problem is not None:
        raise ValueError(problem)
    rows = _int_list(entry.get("rows"), "rows")
    label_ids = _int_list(entry.get("label_ids"), "label ids")
    label_names = entry.get("label_names")
    scores = entry.get("scores")
    if not isinstance(scores, list) or any(isinstance(s, bool) or not isinstance(s, (int, float)) for s in scores):
        raise ValueError("scores must be a list of numbers")
    if not isinstance(label_names, list) or not (len(rows) == len(label_ids) == len(label_names) == len(scores)):
        raise ValueError("rows, label ids, label names and scores differ in length")
    if len(rows) and (rows.min() < 0 or rows.max() >= num_proposals or len(set(rows.tolist())) != len(rows)):
        raise ValueError("rows must be distinct proposal rows")
    lookup = class_list.id_to_name
    for label, name in zip(label_ids.tolist(), label_names):
        if lookup.get(label) != name:
            raise ValueError(f"label id {label} is not the class {name!r} of the class list")
    if not np.all(np.isfinite(np.asarray(scores, dtype=np.float64))):
        raise ValueError("scores must be finite")
    if key is not None and entry.get("key") != key:
        raise ValueError(f"written for the settings of key {str(entry.get('key'))[:16]!r}, not these ({key})")
    if key is not None and entry.get("digest") != _content_digest(entry):
        raise ValueError("its content differs from what was written (edited since)")
    return CachedLabels(rows, label_ids, tuple(label_names), np.asarray(scores, dtype=np.float64), class_list,
                        num_proposals, num_points)


def load_labels(trained: Any, settings: EvalConfig, clip: ClipConfig, num_proposals: int) -> Optional[CachedLabels]:
    """The cached labels of ``trained`` (with ``num_proposals`` proposals) for these settings, or None when there
    are none. An entry that cannot be read, does not fit the scene, labels other classes than these settings ask
    for, or was copied or edited, is one warning line and deleted."""
    path = labels_path(trained, settings, clip)
    if path is None or not path.is_file():
        return None
    key = path.stem[len("labels_"):]
    try:
        return parse_entry(path.read_text(encoding="utf-8"), int(trained.scene.points.shape[0]), num_proposals,
                           asked_classes(trained, settings), key)
    except Exception as err:  # torn, foreign or stale content: all mean "label again"
        print_warning(f"{path}: unusable label cache entry ({exception_line(err, 160)}); discarded, labelling again")
        try:
            path.unlink()
        except OSError:
            pass
        return None
