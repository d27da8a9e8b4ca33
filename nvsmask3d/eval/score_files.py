"""Score saved benchmark files: a folder (or one file) of predictions against ground-truth files.

The file formats are read by :mod:`nvsmask3d.data.benchmark_io`; the scoring is
:func:`nvsmask3d.eval.ap.evaluate_instances` (see ``docs/method.md#evaluation-protocol``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from nvsmask3d.console import UserInputError, progress_bar
from nvsmask3d.data.benchmark_io import (
    SCANNETPP_IGNORE_FILE,
    PathLike,
    read_ground_truth,
    read_ignore,
    read_predictions,
)
from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.io import format_frames
from nvsmask3d.data.untrusted import resolve_inside
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.ap import ScenePredictions, evaluate_instances
from nvsmask3d.settings.headline import DEFAULT_HEADLINE, Headline

OFFICIAL_OUTPUT = "semantic_instance_evaluation.txt"
"""What the official script writes into the prediction folder (not a scene)."""


def _scene_files(path: Path, what: str, folder: str, skip: Sequence[str] = ()) -> Dict[str, Path]:
    """``{scene: <scene>.txt}`` of a folder (every file's links resolved inside it), or of the one file named."""
    if path.is_file():
        return {path.stem: path}  # the user named this file: its link, if it is one, is theirs to follow
    if not path.is_dir():
        raise UserInputError(f"{path}: {what} path not found")
    files = {}
    for file in sorted(path.glob("*.txt")):
        if file.is_file() and file.name not in skip:
            resolve_inside(file, path, folder)
            files[file.stem] = file  # read through its own name: mask paths are relative to its folder
    if not files:
        raise UserInputError(f"{path}: no {what} files (<scene>.txt) in this folder")
    return files


def _scored_scenes(
    pred_files: Mapping[str, Path],
    gt_files: Mapping[str, Path],
    pred_path: Path,
    gt_path: Path,
    scenes: Optional[Sequence[str]],
    require_predictions: bool,
) -> List[str]:
    """The scenes to score (see :func:`read_scored_files`); every mismatch of the two folders is one line naming
    the scenes, so the AP never covers other scenes than the user believes."""
    if scenes is not None:
        wanted = sorted(set(scenes))
        if not wanted:
            raise UserInputError("--scenes: name at least one scene")
        no_gt = [s for s in wanted if s not in gt_files]
        if no_gt:
            raise UserInputError(f"--scenes: no ground truth for {format_frames(no_gt, 10)} in {gt_path}")
        no_pred = [s for s in wanted if s not in pred_files]
        if no_pred:
            raise UserInputError(
                f"--scenes: no predictions for {format_frames(no_pred, 10)} in {pred_path}; an empty <scene>.txt "
                "there scores a scene with no predictions (all its instances missed)"
            )
        return wanted
    extra = sorted(set(pred_files) - set(gt_files))
    if extra:
        more = f" (and {len(extra) - 1} more: {format_frames(extra[1:], 10)})" if len(extra) > 1 else ""
        raise UserInputError(f"{pred_files[extra[0]]}: no ground truth for scene {extra[0]} in {gt_path}{more}")
    if not require_predictions:
        return sorted(gt_files)
    if pred_path.is_file():
        return sorted(pred_files)  # one prediction file names its scene, as --scenes would
    missing = sorted(set(gt_files) - set(pred_files))
    if missing:
        raise UserInputError(
            f"{pred_path}: no predictions for {len(missing)} of the {len(gt_files)} ground-truth scenes of {gt_path} "
            f"({format_frames(missing, 10)}); the AP would count them as all missed. Pass --scenes to score only "
            "some scenes, or write an empty <scene>.txt for a scene with no predictions"
        )
    return sorted(gt_files)


def _ignore_files(
    ignore_paths: Union[PathLike, Mapping[str, PathLike], None], scenes: Sequence[str]
) -> Dict[str, Path]:
    if ignore_paths is None:
        return {}
    if isinstance(ignore_paths, Mapping):
        unknown = sorted(set(ignore_paths) - set(scenes))
        if unknown:
            raise UserInputError(f"ignore mask given for scene(s) not scored: {', '.join(unknown[:5])}")
        return {s: Path(p) for s, p in ignore_paths.items()}
    root = Path(ignore_paths)
    if root.is_file():
        if len(scenes) != 1:
            raise UserInputError(f"{root}: one ignore file given for {len(scenes)} scenes; give a folder")
        return {scenes[0]: root}
    if not root.is_dir():
        raise UserInputError(f"{root}: ignore-mask path not found")
    out = {}
    for scene in scenes:
        candidates = [
            root / f"{scene}.txt",
            root / scene / "scans" / SCANNETPP_IGNORE_FILE,
            root / "data" / scene / "scans" / SCANNETPP_IGNORE_FILE,
        ]
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise UserInputError(
                f"{root}: no ignore mask for scene {scene} (looked for {candidates[0].name} and "
                f"{scene}/scans/{SCANNETPP_IGNORE_FILE})"
            )
        out[scene] = resolve_inside(found, root, "ignore-mask folder")
    return out


def evaluate_paths(
    pred_path: PathLike,
    gt_path: PathLike,
    classes: Union[ClassList, str],
    ignore_paths: Union[PathLike, Mapping[str, PathLike], None] = None,
    scenes: Optional[Sequence[str]] = None,
) -> Dict:
    """Score saved predictions against ground-truth files (see :func:`nvsmask3d.eval.ap.evaluate_instances`).

    ``pred_path``: a folder of ``<scene>.txt`` prediction files (ScanNet or ScanNet++ format, detected) or one file;
    ``gt_path``: a folder of ``<scene>.txt`` ground-truth files or one file; scenes are matched by file name. A
    prediction scene without ground truth is an error; a ground-truth scene without predictions counts as a scene with
    no predictions. ``ignore_paths`` (ScanNet++): ``{scene: mask file}``, one mask file (one scene), or a folder holding
    ``<scene>.txt``, ``<scene>/scans/mesh_aligned_0.05_mask.txt`` or ``data/<scene>/scans/...`` (a ScanNet++ root).
    ``scenes``: score these alone (each needs a ground-truth and a prediction file).
    """
    classes = get_class_list(classes) if isinstance(classes, str) else classes
    gt_ids, predictions, ignore = read_scored_files(pred_path, gt_path, ignore_paths, scenes=scenes)
    return evaluate_instances(gt_ids, predictions, classes, ignore=ignore)


def score_paths(
    pred_path: PathLike,
    gt_path: PathLike,
    classes: Union[ClassList, str],
    ignore_paths: Union[PathLike, Mapping[str, PathLike], None] = None,
    scenes: Optional[Sequence[str]] = None,
    headline: Headline = DEFAULT_HEADLINE,
) -> Tuple[Dict, Dict[str, int]]:
    """The ``ap`` command: :func:`evaluate_paths` of exactly the scenes both folders hold (a ground-truth scene
    without predictions is an error, see :func:`read_scored_files`), or of ``scenes``; and the
    :func:`class_coverage` of the same files (the command's warnings). ``headline``: the block the top level
    repeats."""
    classes = get_class_list(classes) if isinstance(classes, str) else classes
    gt_ids, predictions, ignore = read_scored_files(
        pred_path, gt_path, ignore_paths, scenes=scenes, require_predictions=True
    )
    scores = evaluate_instances(gt_ids, predictions, classes, ignore=ignore, headline=headline)
    return scores, class_coverage(gt_ids, predictions, classes)


def read_scored_files(
    pred_path: PathLike,
    gt_path: PathLike,
    ignore_paths: Union[PathLike, Mapping[str, PathLike], None] = None,
    scenes: Optional[Sequence[str]] = None,
    require_predictions: bool = False,
) -> Tuple[Dict[str, np.ndarray], Dict[str, ScenePredictions], Dict[str, np.ndarray]]:
    """Ground truth, predictions and ignore masks of the scenes of :func:`evaluate_paths`, matched by file name.

    Every file read stays inside the folder it was found in once symbolic links are resolved (a folder the user
    named may itself be a link). Which scenes: ``scenes`` when given (each needs both files); else every
    ground-truth scene, where a prediction scene without ground truth is an error and a ground-truth scene without
    predictions counts as all missed, unless ``require_predictions``: then that is an error too (one prediction
    file then names its one scene)."""
    pred_path, gt_path = Path(pred_path), Path(gt_path)
    gt_files = _scene_files(gt_path, "ground-truth", "ground-truth folder")
    pred_files = _scene_files(pred_path, "prediction", "predictions folder", skip=(OFFICIAL_OUTPUT,))
    scenes = _scored_scenes(pred_files, gt_files, pred_path, gt_path, scenes, require_predictions)
    ignore_files = _ignore_files(ignore_paths, scenes)
    pred_root = pred_path if pred_path.is_dir() else pred_path.parent
    gt_ids, predictions, ignore = {}, {}, {}
    with progress_bar("reading predictions", unit="scenes", disable=len(scenes) < 2) as progress:
        for scene in progress.track(scenes):
            gt_ids[scene] = read_ground_truth(gt_files[scene])
            n = gt_ids[scene].shape[0]
            if scene in pred_files:
                file = read_predictions(pred_files[scene], num_points=n, root=pred_root)
                predictions[scene] = ScenePredictions(file.masks, file.labels, file.scores)
            if scene in ignore_files:
                ignore[scene] = read_ignore(ignore_files[scene], n)
    return gt_ids, predictions, ignore


def class_coverage(
    gt_ids: Mapping[str, np.ndarray], predictions: Mapping[str, ScenePredictions], classes: ClassList
) -> Dict[str, int]:
    """How much of the input the class list scores: ground-truth instances (ids >= 1000, label_id * 1000 +
    instance) in all and of an evaluated class; predictions in all and those whose label is not an evaluated class
    (skipped by the protocol, docs/method.md#evaluation-protocol)."""
    eval_ids = np.asarray(sorted(classes.eval_ids), dtype=np.int64)
    gt_total = gt_in = pred_total = pred_skipped = 0
    for scene, ids in gt_ids.items():
        inst = np.unique(np.asarray(ids, dtype=np.int64))
        inst = inst[inst >= 1000]
        gt_total += int(inst.size)
        gt_in += int(np.isin(inst // 1000, eval_ids).sum())
        if scene in predictions:
            labels = np.asarray(predictions[scene].labels, dtype=np.int64).reshape(-1)
            pred_total += int(labels.size)
            pred_skipped += int((~np.isin(labels, eval_ids)).sum())
    return {"gt_instances": gt_total, "gt_instances_in_classes": gt_in, "predictions": pred_total,
            "predictions_skipped": pred_skipped}


def coverage_warnings(coverage: Mapping[str, int], classes: str) -> List[str]:
    """The warning lines of a :func:`class_coverage`: most ground truth outside the classes, skipped predictions."""
    lines = []
    total, inside = coverage["gt_instances"], coverage["gt_instances_in_classes"]
    if total and inside * 2 < total:
        lines.append(
            f"only {inside} of {total} ground-truth instances are of a --classes {classes} class: the AP covers "
            f"those alone (is --classes the ground truth's class list?)"
        )
    if coverage["predictions_skipped"]:
        lines.append(
            f"{coverage['predictions_skipped']} of {coverage['predictions']} predictions have a label id outside "
            f"--classes {classes}; skipped"
        )
    return lines
