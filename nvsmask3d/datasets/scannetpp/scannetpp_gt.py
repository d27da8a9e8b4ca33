"""ScanNet++ instance ground truth for the dataparser: the release's file, or one converted from the annotation.

See :mod:`nvsmask3d.data.ground_truth` for the conversion (the toolkit's, quirks included) and
``docs/method.md#datasets``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.benchmark_io import write_ids
from nvsmask3d.data.ground_truth import convert_scannetpp_annotation
from nvsmask3d.data.io import key_digest, stat_key

GT_CACHE_VERSION = 1
"""Bumped whenever the conversion changes (part of the cached file's key)."""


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
    (:func:`nvsmask3d.data.ground_truth.convert_scannetpp_annotation`), cached in ``cache_dir`` keyed by the inputs;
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
        "inputs": {str(p.resolve()): stat_key(p) for p in inputs + [c for c in (semantic, instance) if c is not None]},
    }
    digest = key_digest(key)
    out = Path(cache_dir) / f"{scene_id}_inst_gt_{digest}.txt"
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
