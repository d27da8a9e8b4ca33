"""ScanNet++ instance ground truth for the dataparser: the release's file, or one converted from the annotation.

The release's file is the toolkit's ``<scene>.txt`` (``semantic.prep.prepare_training_data`` then
``prepare_semantic_gt``), label id = 0-based line of ``top100.txt``; plus ``scans/mesh_aligned_0.05_mask.txt``
(vertices the evaluation ignores). See ``docs/method.md#datasets``.

- :func:`scannetpp_gt_from_annotation`: the same GT straight from the raw annotation (``scans/segments.json``,
  ``scans/segments_anno.json``, ``metadata/semantic_benchmark/map_benchmark.csv``) for users who have not run the
  toolkit. It reproduces the toolkit step by step (``MapLabelToIndex``, ``GetLabelsOnVertices`` in single-label mode
  with at most 3 labels per vertex, then ``prepare_semantic_gt``'s ``inst_gt_format``), quirks included:

  * a raw label goes through ``map_benchmark.csv``'s ``semantic_map_to`` column: empty → kept as is, ``None`` →
    dropped, anything else → renamed; labels absent from the CSV (or from rows whose ``count`` is below the threshold
    or missing) are dropped; the (renamed) label must then be in the semantic class list, else the group is ignored;
  * the instance id of a group is its **0-based position among all segGroups** of the file (ignored groups still
    take a position), not its ``objectId``; only groups whose label is an instance class get one;
  * a vertex takes labels from at most the first 3 groups (file order) that cover it; with several, it keeps the
    semantic label and instance of the **smallest** of them (fewest vertices counted when it was added; first on
    ties), even when that one is not an instance class (the vertex then has no instance);
  * finally every vertex whose instance id is ``<= 0`` gets 0: unlabelled vertices, non-instance classes, **and the
    vertices of segGroup 0** (instance id 0). The first annotated object of every scene is thus dropped from the
    ground truth. This is the toolkit's behaviour and the benchmark's ground truth; we reproduce it, not fix it.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Union

import numpy as np
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.benchmark_io import write_ids
from nvsmask3d.data.segment_annotation import SegGroup, read_segments_anno_json, read_segments_json
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.settings.identity import digest, file_stamp

PathLike = Union[str, Path]

GT_CACHE_VERSION = 1
"""Bumped whenever the conversion changes (part of the cached file's key)."""
IGNORE_LABEL = -100
"""The toolkit's ignore label (``prepare_training_data.yml``)."""
MAX_LABELS_PER_VERTEX = 3
"""``GetLabelsOnVertices``' ``multilabel_max`` in single-label mode."""

# Strings pandas.read_csv reads as missing (NaN) by default; the toolkit reads map_benchmark.csv with pandas.
_PANDAS_NA = frozenset(
    ["", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND", "1.#QNAN", "<NA>", "N/A", "NA",
     "NULL", "NaN", "n/a", "nan", "null"]
)


def _count_lines(path: Path) -> int:
    """Non-empty lines up to the last one (trailing blank lines ignored, as the GT reader does)."""
    data = path.read_bytes().rstrip()
    return data.count(b"\n") + 1 if data else 0


def resolve_gt(
    given: Optional[Path],
    root: Path,
    scene_dir: Path,
    from_annotation: bool,
    cache_dir: Path,
    num_points: int,
    mesh_name: str,
) -> Optional[Path]:
    """The scene's instance GT file, checked for its length (one line per mesh vertex).

    Args:
        given: the user's GT file (must exist); None: ``<root>/ground_truth/<scene>.txt`` or ``<root>/gt/<scene>.txt``
            when present, else (``from_annotation``) converted from the raw annotation into ``cache_dir``.
        root: the ScanNet++ root; scene_dir: ``<root>/data/<scene>``.
        num_points: vertices of the mesh ``mesh_name``.

    Returns:
        the file, or None when there is none.
    """
    scene_id = scene_dir.name
    if given is not None:
        path = Path(given)
        if not path.is_file():
            raise UserInputError(f"{path}: ground-truth file not found")
    else:
        candidates = [root / sub / f"{scene_id}.txt" for sub in ("ground_truth", "gt")]
        path = next((p for p in candidates if p.is_file()), None)
        if path is None and from_annotation:
            path = gt_from_annotation(root, scene_dir, cache_dir, num_points)
        if path is None:
            return None
    lines = _count_lines(path)
    if lines != num_points:
        raise UserInputError(f"{path}: {lines} lines, expected {num_points} (one per vertex of {mesh_name})")
    return path


def gt_from_annotation(root: Path, scene_dir: Path, cache_dir: Path, num_points: int) -> Optional[Path]:
    """Instance GT converted once from ``scans/segments_anno.json`` + ``segments.json`` and the benchmark mapping
    (:func:`convert_scannetpp_annotation`), cached in ``cache_dir`` keyed by the inputs;
    None when an input is missing."""
    scene_id = scene_dir.name
    scans = scene_dir / "scans"
    bench = root / "metadata" / "semantic_benchmark"
    inputs = [scans / "segments.json", scans / "segments_anno.json", bench / "map_benchmark.csv"]
    if not all(p.is_file() for p in inputs):
        return None
    class_files = [bench / "top100.txt", bench / "top100_instance.txt"]
    semantic, instance = (p if p.is_file() else None for p in class_files)
    key = {
        "version": GT_CACHE_VERSION,
        "inputs": [file_stamp(p) for p in inputs + [c for c in (semantic, instance) if c is not None]],
    }
    out = Path(cache_dir) / f"{scene_id}_inst_gt_{digest(key)}.txt"
    if out.is_file():
        CONSOLE.log(f"Reusing ground truth converted from the raw annotation: {escape(str(out))}")
        return out
    ids = convert_scannetpp_annotation(scans, inputs[2], semantic, instance, num_points=num_points)
    write_ids(out, ids)  # atomic
    CONSOLE.log(
        f"Converted {escape(str(scans / 'segments_anno.json'))} into instance ground truth "
        f"({len(np.unique(ids[ids >= 1000]))} instances): {escape(str(out))}"
    )
    return out


def read_benchmark_mapping_csv(
    path: PathLike, count_thresh: float = 0, literal_none: bool = True
) -> Dict[str, str]:
    """``map_benchmark.csv`` → raw label → benchmark label, as the toolkit's ``filter_map_classes`` builds it.

    Rows whose ``count`` is below ``count_thresh`` or missing are dropped first (the toolkit's ``count >= thresh``
    filter; without a ``count`` column nothing is dropped). Then per row, in file order: an empty ``semantic_map_to``
    maps the class to itself (unless an earlier row already mapped it), ``None`` leaves it unmapped (the class is
    dropped), anything else maps it there (later rows override).

    Args:
        path: the CSV (columns ``class``, ``count``, ``semantic_map_to``, ...).
        count_thresh: the toolkit's ``count_thresh`` (default 0).
        literal_none: True: ``None`` drops the class, as the toolkit's code says (pandas < 2.0). False: treat ``None``
            as missing, as pandas >= 2.0 reads it, which keeps such classes under their own name.

    Returns:
        raw label → mapped label; raw labels not in the dict are dropped.
    """
    path = Path(path)
    if not path.is_file():
        raise UserInputError(
            f"{path}: label mapping file not found (expected metadata/semantic_benchmark/map_benchmark.csv)"
        )
    try:
        with open(path, "r", encoding="utf-8", newline="") as handle:
            rows = list(csv.DictReader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise UserInputError(f"{path}: unreadable CSV ({type(err).__name__}: {err})") from None
    if not rows or "class" not in rows[0] or "semantic_map_to" not in rows[0]:
        raise UserInputError(f"{path}: expected a CSV with columns 'class' and 'semantic_map_to' (and 'count')")
    missing = set(_PANDAS_NA) if literal_none else set(_PANDAS_NA) | {"None"}
    has_count = "count" in rows[0]
    mapping: Dict[str, str] = {}
    for row in rows:
        if has_count:
            raw = (row.get("count") or "").strip()
            try:
                count = float(raw) if raw not in _PANDAS_NA else float("nan")
            except ValueError:
                count = float("nan")
            if not count >= count_thresh:  # NaN fails, as in pandas
                continue
        name = row["class"]
        if name is None or name in _PANDAS_NA:
            continue  # pandas would give NaN, which never matches a label string
        target = row.get("semantic_map_to")
        target = "" if target is None else target
        if target in missing:
            mapping.setdefault(name, name)
        elif target == "None":
            pass
        else:
            mapping[name] = target
    return mapping


def scannetpp_gt_from_annotation(
    seg_indices: np.ndarray,
    seg_groups: Sequence[SegGroup],
    semantic_classes: Sequence[str],
    instance_classes: Sequence[str],
    label_mapping: Optional[Dict[str, str]],
    max_labels: int = MAX_LABELS_PER_VERTEX,
) -> np.ndarray:
    """The toolkit's instance GT (``label_id * 1000 + instance`` per vertex) from a raw annotation.

    See the module docstring for the exact rules (including the dropped segGroup 0).

    Args:
        seg_indices: [N] segment id of each mesh vertex.
        seg_groups: the annotation's segGroups in file order.
        semantic_classes: label space; label id = position (``top100.txt``).
        instance_classes: the classes that get instances (``top100_instance.txt``).
        label_mapping: raw label → benchmark label (:func:`read_benchmark_mapping_csv`); None: raw labels are used
            as they are.
        max_labels: at most this many groups label a vertex (the toolkit's 3).

    Returns:
        [N] int64.
    """
    seg_indices = np.asarray(seg_indices, dtype=np.int64).reshape(-1)
    n = seg_indices.shape[0]
    class_index = {name: i for i, name in enumerate(semantic_classes)}
    instance_set = set(instance_classes)

    # Vertices of each segment id, found once (instead of an isin over all vertices per group).
    order = np.argsort(seg_indices, kind="stable")
    seg_sorted = seg_indices[order]
    seg_ids, seg_start, seg_count = np.unique(seg_sorted, return_index=True, return_counts=True)

    sem = np.full((n, max_labels), IGNORE_LABEL, dtype=np.int64)
    inst = np.full((n, max_labels), IGNORE_LABEL, dtype=np.int64)
    size = np.full((n, max_labels), np.inf)
    used = np.zeros(n, dtype=np.int64)

    for group_index, group in enumerate(seg_groups):
        label = group.label if label_mapping is None else label_mapping.get(group.label)
        label_id = class_index.get(label, IGNORE_LABEL) if label is not None else IGNORE_LABEL
        if label_id == IGNORE_LABEL:
            continue
        wanted = np.unique(group.segments)
        pos = np.searchsorted(seg_ids, wanted)
        pos = pos[(pos < len(seg_ids)) & (seg_ids[np.minimum(pos, len(seg_ids) - 1)] == wanted)]
        if pos.size == 0:
            continue
        verts = np.concatenate([order[seg_start[p] : seg_start[p] + seg_count[p]] for p in pos])
        verts = verts[used[verts] < max_labels]
        if verts.size == 0:
            continue
        slot = used[verts]
        sem[verts, slot] = label_id
        if label in instance_set:
            inst[verts, slot] = group_index
        size[verts, slot] = verts.size
        used[verts] += 1

    sem_out = sem[:, 0].copy()
    inst_out = inst[:, 0].copy()
    multi = np.flatnonzero(used > 1)
    if multi.size:
        smallest = np.argmin(size[multi], axis=1)
        sem_out[multi] = sem[multi, smallest]
        inst_out[multi] = inst[multi, smallest]
    ids = sem_out * 1000 + inst_out
    ids[inst_out <= 0] = 0
    return ids


def _class_list_file(path: Optional[Path], packaged: Sequence[str]) -> List[str]:
    if path is None:
        return list(packaged)
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path}: class list not found")
    return path.read_text(encoding="utf-8").splitlines()


def convert_scannetpp_annotation(
    scans_dir: PathLike,
    mapping_path: PathLike,
    semantic_classes_path: Optional[PathLike] = None,
    instance_classes_path: Optional[PathLike] = None,
    num_points: Optional[int] = None,
    literal_none: bool = True,
    count_thresh: float = 0,
) -> np.ndarray:
    """Instance GT of one ScanNet++ scene from ``<scans_dir>/segments.json`` + ``segments_anno.json``.

    Args:
        scans_dir: the scene's ``scans/`` folder.
        mapping_path: ``metadata/semantic_benchmark/map_benchmark.csv``.
        semantic_classes_path: ``top100.txt``; None: the packaged copy (``get_class_list("scannetpp")``).
        instance_classes_path: ``top100_instance.txt``; None: the packaged copy.
        num_points: the mesh's vertex count (``segIndices`` must match it).
        literal_none, count_thresh: see :func:`read_benchmark_mapping_csv`.

    Returns:
        [N] int64 ids, label ids indexing the semantic class list.
    """
    scans_dir = Path(scans_dir)
    classes = get_class_list("scannetpp")
    semantic = _class_list_file(None if semantic_classes_path is None else Path(semantic_classes_path), classes.names)
    instance = _class_list_file(None if instance_classes_path is None else Path(instance_classes_path),
                                classes.eval_names)
    seg = read_segments_json(scans_dir / "segments.json", num_points)
    groups = read_segments_anno_json(scans_dir / "segments_anno.json")
    mapping = read_benchmark_mapping_csv(mapping_path, count_thresh=count_thresh, literal_none=literal_none)
    return scannetpp_gt_from_annotation(seg, groups, semantic, instance, mapping)
