"""ScanNet instance ground truth from ScanNet's own files, in the benchmark's per-vertex ids.

Inputs of a scene ``<scene>`` (ScanNet v2 ``scans/<scene>/``):

- ``<scene>_vh_clean_2.0.010000.segs.json``: ``segIndices``, one segment id per vertex of ``<scene>_vh_clean_2.ply``;
- ``<scene>.aggregation.json`` (or ``<scene>_vh_clean.aggregation.json``): ``segGroups``, each an object
  (``objectId``, 0-based) with its raw ``label`` and its ``segments``;
- ``scannetv2-labels.combined.tsv``: ``raw_category`` → ``nyu40id`` (ScanNet20) or ``id`` (ScanNet200: the ids of
  ``scannet200_constants.py``).

Output, per vertex: ``label_id * 1000 + objectId + 1`` for vertices of an object, 0 for the others (ScanNet's
``export_train_mesh_for_evaluation.py`` numbers instances ``objectId + 1``; the ``label * 1000 + instance`` ids are
what ``evaluate_semantic_instance.py`` reads). Objects are written in the file's order, so a vertex claimed by two
objects gets the later one (as ScanNet's export). A raw label missing from the tsv (or with an empty id) gives label
id 0, i.e. void, as do the classes the benchmark does not evaluate (their ids are not in the class list).
The JSON readers are ScanNet++'s, whose annotation files have ScanNet's format (:mod:`nvsmask3d.data.segment_annotation`).

Refused in one line: an annotation without its label table (it would read as "no ground truth"), an aggregation
whose ``sceneId`` names another scene, and a file reached through a link that leaves its folder (the scene folder
for the annotation, the folder the table was found in).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Dict, List, Literal, Optional

import numpy as np
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.benchmark_io import write_ids
from nvsmask3d.data.io import atomic_write_bytes, read_json
from nvsmask3d.data.segment_annotation import read_segments_anno_json, read_segments_json
from nvsmask3d.data.untrusted import resolve_listed
from nvsmask3d.settings.identity import digest, file_stamp

LabelSpace = Literal["scannet20", "scannet200"]
LABEL_COLUMN: Dict[str, str] = {"scannet20": "nyu40id", "scannet200": "id"}
"""The tsv column that gives a raw category its label id, per class list."""
LABELS_TSV = "scannetv2-labels.combined.tsv"
GT_CACHE_VERSION = 1
"""Bumped whenever the conversion changes (part of the cached file's key)."""


def read_label_map(path: Path, column: str) -> Dict[str, int]:
    """``scannetv2-labels.combined.tsv`` → {raw_category: int(column)}; rows whose ``column`` is empty are left out."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle, delimiter="\t"))
    except (OSError, UnicodeDecodeError) as err:
        raise UserInputError(f"{path}: cannot read the ScanNet label table ({err})") from None
    if not rows or "raw_category" not in rows[0] or column not in rows[0]:
        raise UserInputError(f"{path}: expected a tab-separated table with columns raw_category and {column}")
    out: Dict[str, int] = {}
    for k, row in enumerate(rows):
        value = (row.get(column) or "").strip()
        if not value:
            continue
        try:
            out[row["raw_category"]] = int(value)
        except ValueError:
            raise UserInputError(f"{path}: line {k + 2}: {column} {value!r} is not an integer") from None
    return out


def convert_scannet_annotation(segs_json: Path, aggregation_json: Path, label_map: Dict[str, int],
                               num_points: int) -> np.ndarray:
    """[N] int64 instance ids (``label_id * 1000 + objectId + 1``, 0 unannotated) of a scene's vertices.

    Args:
        segs_json: ``<scene>_vh_clean_2.0.010000.segs.json`` (must list ``num_points`` vertices).
        aggregation_json: ``<scene>.aggregation.json``.
        label_map: raw category → label id (:func:`read_label_map`).
        num_points: vertices of ``<scene>_vh_clean_2.ply``.
    """
    seg = read_segments_json(segs_json, num_points)
    ids = np.zeros(num_points, dtype=np.int64)
    for k, group in enumerate(read_segments_anno_json(aggregation_json)):
        object_id = k if group.object_id is None else group.object_id
        if object_id < 0 or object_id >= 999:
            raise UserInputError(f"{aggregation_json}: segGroups[{k}] has objectId {object_id}, outside 0..998")
        ids[np.isin(seg, group.segments)] = label_map.get(group.label, 0) * 1000 + object_id + 1
    return ids


def annotation_files(scene_dir: Path, scene: str) -> Optional[List[Path]]:
    """(segs.json, aggregation.json) of a scene folder, or None when either is missing; a link that leaves the
    scene folder is one line."""
    segs = scene_dir / f"{scene}_vh_clean_2.0.010000.segs.json"
    aggs = [scene_dir / f"{scene}.aggregation.json", scene_dir / f"{scene}_vh_clean.aggregation.json"]
    agg = next((p for p in aggs if p.is_file()), None)
    if not segs.is_file() or agg is None:
        return None
    for path in (segs, agg):
        resolve_listed(path, scene_dir, "annotation file of the scene")
    return [segs, agg]


def check_scene_id(aggregation_json: Path, scene: str) -> None:
    """The aggregation's ``sceneId`` (``scannet.<scene>``, as ScanNet writes it) names ``scene``, else one line: the
    annotation of another scene would give this scene's vertices its objects. A file without one passes."""
    data = read_json(aggregation_json, "segment annotation file")
    found = data.get("sceneId") if isinstance(data, dict) else None
    if not isinstance(found, str):
        return
    named = found[len("scannet."):] if found.startswith("scannet.") else found
    if named != scene:
        raise UserInputError(
            f"{aggregation_json}: sceneId {found!r} names another scene than {scene}; restore {scene}'s own "
            f"{aggregation_json.name} from the ScanNet download"
        )


def find_labels_tsv(given: Optional[Path], scene_dir: Path) -> Optional[Path]:
    """The label table: ``given`` (must exist), else the first ``scannetv2-labels.combined.tsv`` in the scene
    folder, the dataset root or the root's parent (where ScanNet's download script puts it); a table found there
    through a link that leaves its folder is one line."""
    if given is not None:
        if not Path(given).is_file():
            raise UserInputError(f"{given}: label table not found (ScanNet's {LABELS_TSV})")
        return Path(given)
    for folder in (scene_dir, scene_dir.parent, scene_dir.parent.parent, scene_dir.parent.parent.parent):
        if (folder / LABELS_TSV).is_file():
            resolve_listed(folder / LABELS_TSV, folder, "label table")
            return folder / LABELS_TSV
    return None


def gt_from_annotation(scene_dir: Path, scene: str, labels: LabelSpace, labels_tsv: Optional[Path],
                       cache_dir: Path, num_points: int) -> Optional[Path]:
    """The scene's ground truth converted once (:func:`convert_scannet_annotation`) into ``cache_dir``, keyed by its
    inputs and the label space; None when the scene has no annotation. An annotation without its label table, or
    of another scene, is one line."""
    files = annotation_files(scene_dir, scene)
    if files is None:
        return None
    tsv = find_labels_tsv(labels_tsv, scene_dir)
    if tsv is None:
        raise UserInputError(
            f"{scene_dir}: has ScanNet's annotation ({files[0].name}, {files[1].name}) but not its label table "
            f"{LABELS_TSV} (not in the scene folder nor the 3 folders above it), so no ground truth; pass "
            "--labels-tsv FILE, or --gt-from-annotation False to train without ground truth"
        )
    check_scene_id(files[1], scene)
    inputs = files + [tsv]
    key = {"version": GT_CACHE_VERSION, "labels": labels,
           "inputs": [file_stamp(p) for p in inputs]}
    out = Path(cache_dir) / f"{scene}_{labels}_gt_{digest(key)}.txt"
    if out.is_file():
        CONSOLE.log(f"Reusing ground truth converted from the ScanNet annotation: {escape(str(out))}")
    else:
        ids = convert_scannet_annotation(files[0], files[1], read_label_map(tsv, LABEL_COLUMN[labels]), num_points)
        write_ids(out, ids)  # atomic
        CONSOLE.log(f"Converted {escape(str(files[1]))} into {labels} ground truth "
                    f"({len(np.unique(ids[ids >= 1000]))} labelled instances): {escape(str(out))}")
    named = ground_truth_folder(cache_dir, labels) / f"{scene}.txt"
    named.parent.mkdir(parents=True, exist_ok=True)
    if not named.is_file() or named.read_bytes() != out.read_bytes():
        atomic_write_bytes(named, out.read_bytes())  # the benchmark's name, for `nvsmask3d ap --gt-path`
    return out


def ground_truth_folder(cache_dir: Path, labels: LabelSpace) -> Path:
    """The folder of the converted ground truth under its benchmark name ``<scene>.txt``: what ``nvsmask3d ap
    --gt-path`` reads (the scenes of one dataset root share it when they share the cache folder)."""
    return Path(cache_dir) / f"ground_truth_{labels}"
