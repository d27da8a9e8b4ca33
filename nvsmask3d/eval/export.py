"""Export instance predictions for the benchmarks' official scripts (and our own ``nvsmask3d ap``).

- ScanNet benchmark (``BenchmarkScripts/3d_evaluation/evaluate_semantic_instance.py``): ``<out>/<scene>.txt`` with
  lines ``pred_mask/<scene>_<i>.txt <label_id> <confidence>``, each mask file one 0/1 per point.
- ScanNet++ submission (toolkit ``semantic/eval/eval_instance.py``): ``<out>/<scene>.txt`` with lines
  ``predicted_masks/<scene>_<iii>.json <label_id> <confidence>``, each mask run-length JSON
  ``{"length": N, "counts": "start len ..."}`` (runs of ones, 1-based starts). The toolkit's checker demands
  confidences in [0, 1] and label ids in the top-100 range; the evaluation skips labels outside the 84 instance
  classes.

Both are written by :func:`nvsmask3d.data.benchmark_io.write_predictions` (the one writer/reader pair of the
package); this module validates what the pipeline hands over (``[M, N]`` boolean masks over the scene's points in
Gaussian order, label ids, scores) and replaces an earlier export of the same scene whole:

* the scene's files are written and flushed to disk in a staging folder inside the export folder (same
  filesystem, a hidden name ``.exporting-<scene>.*`` that no reader takes for a scene), while the earlier export
  stays as it was: a full disk or any other failure there leaves it untouched, and the staging folder is removed;
* only then are they renamed into place: the earlier ``<scene>.txt`` first (so no reader ever pairs it with new
  masks), its masks aside, the new masks in, the new ``<scene>.txt`` last. Renames need no room; should one fail,
  the earlier export is put back. The earlier export's masks are deleted once the new one is complete, so no stale
  mask file is left beside the new list;
* the export folder carries the marker of a predictions folder (:mod:`nvsmask3d.data.ownership`): a folder without
  it that holds anything is the user's and is refused in one line; staging folders of a killed export (whose
  process is gone) are removed by the next export into the folder, ones another export still builds in are left.

Order and confidences (docs/method.md#evaluation-protocol): the lines keep the order of the predictions handed
over, and confidences are written exactly (``repr``). Both matter to the official scripts: each ground-truth
instance takes the first matching prediction *of the file*, so with the paper's confidence 1.0 for every
prediction (``--confidence one``) the file order is the only tie-break, and an exported file scores what
:func:`nvsmask3d.eval.ap.evaluate_instances` gives for the same predictions in memory.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import List, Optional, Tuple, Union

import numpy as np
import torch
from rich.markup import escape

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.io import fsync_directory, full_disk_reported
from nvsmask3d.data.ownership import PREDICTIONS, check_owned_folder, mark_folder, owned_staging, remove_stale_staging
from nvsmask3d.data.scene_metadata import ExportFormat

ArrayLike = Union[np.ndarray, torch.Tensor]


def _numpy(x: ArrayLike) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _validate(masks: ArrayLike, label_ids: ArrayLike, scores: ArrayLike, num_points: Optional[int]):
    m = _numpy(masks)
    if m.ndim != 2:
        raise ValueError(f"masks must be [M, N] (instances x points), got shape {m.shape}")
    if m.dtype != np.bool_:
        if not np.all((m == 0) | (m == 1)):
            raise ValueError("masks must be boolean (or 0/1)")
        m = m != 0
    labels = _numpy(label_ids).reshape(-1)
    conf = _numpy(scores).astype(np.float64).reshape(-1)
    if labels.shape[0] != m.shape[0] or conf.shape[0] != m.shape[0]:
        raise ValueError(f"{m.shape[0]} masks but {labels.shape[0]} label ids and {conf.shape[0]} scores")
    if labels.size and not np.all(np.mod(labels, 1) == 0):
        raise ValueError("label ids must be integers")
    if not np.all(np.isfinite(conf)):
        raise ValueError("scores must be finite")
    if num_points is not None and m.shape[1] != num_points:
        raise ValueError(f"masks cover {m.shape[1]} points, the scene has {num_points}")
    return m, labels.astype(np.int64), conf


STAGING_PREFIX = ".exporting-"
"""Name prefix of the folder, inside the export folder, in which a scene's export is built before it is swapped
in (followed by the scene name, a dot and the 8 random characters of ``tempfile.mkdtemp``)."""


COMMAND = "nvsmask3d eval --export-predictions"
"""What writes a predictions folder (its marker names it)."""


def check_predictions_folder(out_dir: Path, option: str = "--export-predictions") -> None:
    """Refuse (one line) a predictions folder that holds files but no predictions marker: the user's own folder."""
    check_owned_folder(Path(out_dir), PREDICTIONS, COMMAND, option)


def _previous_masks(out_dir: Path, scene: str, mask_dir: str, ext: str) -> List[Path]:
    """Mask files of an earlier export of ``scene`` (only names this module writes)."""
    folder = out_dir / mask_dir
    if not folder.is_dir():
        return []
    pattern = re.compile(re.escape(scene) + r"_\d+\." + ext)
    return sorted(p for p in folder.iterdir() if pattern.fullmatch(p.name) and p.is_file())


def _swap_in(staging: Path, out_dir: Path, scene: str, mask_dir: str, ext: str) -> int:
    """Move the complete export built in ``staging`` into ``out_dir`` in place of an earlier one (renames only);
    returns how many earlier mask files it replaced. On any failure the earlier export is put back."""
    old_masks = _previous_masks(out_dir, scene, mask_dir, ext)
    aside = staging / "replaced"
    (aside / mask_dir).mkdir(parents=True)
    moves: List[Tuple[Path, Path]] = []

    def move(src: Path, dst: Path) -> None:
        os.replace(src, dst)
        moves.append((src, dst))

    scene_file = out_dir / f"{scene}.txt"
    try:
        if scene_file.exists():
            move(scene_file, aside / scene_file.name)  # first: the old list never meets a new mask
        for old in old_masks:
            move(old, aside / mask_dir / old.name)
        new_masks = sorted((staging / mask_dir).iterdir()) if (staging / mask_dir).is_dir() else []
        if new_masks:
            (out_dir / mask_dir).mkdir(exist_ok=True)
        for new in new_masks:
            move(new, out_dir / mask_dir / new.name)
        move(staging / scene_file.name, scene_file)  # the new export is complete from here
    except BaseException:
        for src, dst in reversed(moves):
            os.replace(dst, src)
        raise
    for folder in (out_dir / mask_dir, out_dir):
        if folder.is_dir():
            fsync_directory(folder)
    return len(old_masks)


def _export(out_dir, scene, masks, label_ids, scores, fmt, num_points) -> Path:
    from nvsmask3d.data.benchmark_io import SCANNET_MASK_DIR, SCANNETPP_MASK_DIR, prediction_files, write_predictions
    from nvsmask3d.eval.ap import ScenePredictions

    m, labels, conf = _validate(masks, label_ids, scores, num_points)
    if fmt == "scannetpp":
        bad = np.flatnonzero((conf < 0) | (conf > 1))
        if bad.size:
            raise ValueError(
                f"ScanNet++ confidences must lie in [0, 1] (the toolkit's checker rejects others); "
                f"prediction {bad[0]} has {conf[bad[0]]}"
            )
    out_dir = Path(out_dir)
    mask_dir, ext = (SCANNETPP_MASK_DIR, "json") if fmt == "scannetpp" else (SCANNET_MASK_DIR, "txt")
    preds = ScenePredictions(m, labels, conf)

    def needed() -> int:  # only on a full disk: the bytes of the whole scene's export
        return sum(len(data) for _, data in prediction_files(scene, preds, fmt))

    check_predictions_folder(out_dir)
    with full_disk_reported(out_dir, needed):
        mark_folder(out_dir, PREDICTIONS, COMMAND)
        remove_stale_staging(out_dir, STAGING_PREFIX)
        with owned_staging(out_dir, f"{STAGING_PREFIX}{scene}.", COMMAND) as staging:
            write_predictions(staging, scene, preds, fmt=fmt)  # each file flushed to disk (atomic_open)
            fsync_directory(staging / mask_dir)
            removed = _swap_in(staging, out_dir, scene, mask_dir, ext)
    path = out_dir / f"{scene}.txt"
    CONSOLE.log(
        f"Wrote {len(labels)} {'ScanNet++' if fmt == 'scannetpp' else 'ScanNet'} predictions of {escape(scene)} to {escape(str(path))}"
        + (f" (replaced {removed} old mask files)" if removed else "")
    )
    return path


def export_scannet_predictions(
    out_dir: Union[str, Path],
    scene: str,
    masks: ArrayLike,
    label_ids: ArrayLike,
    scores: ArrayLike,
    num_points: Optional[int] = None,
) -> Path:
    """Write one scene's predictions in the ScanNet benchmark format (0/1 text masks).

    Args:
        out_dir: prediction folder (created); ``<scene>.txt`` goes here, masks under ``pred_mask/``.
        scene: scene name (no spaces or path separators).
        masks: [M, N] bool over the scene's points (Gaussian order).
        label_ids: [M] integer label ids (the class list's ids).
        scores: [M] finite confidences.
        num_points: when given, N must equal it.

    Returns:
        the path of ``<out_dir>/<scene>.txt``.
    """
    return _export(out_dir, scene, masks, label_ids, scores, "scannet", num_points)


def export_scannetpp_predictions(
    out_dir: Union[str, Path],
    scene: str,
    masks: ArrayLike,
    label_ids: ArrayLike,
    scores: ArrayLike,
    num_points: Optional[int] = None,
) -> Path:
    """Write one scene's predictions as a ScanNet++ submission (run-length JSON masks, 1-based starts).

    Same arguments as :func:`export_scannet_predictions`; label ids index ``top100.txt`` and scores must lie in
    [0, 1]. Masks go under ``predicted_masks/<scene>_<iii>.json``.
    """
    return _export(out_dir, scene, masks, label_ids, scores, "scannetpp", num_points)


def export_predictions(
    fmt: ExportFormat,
    out_dir: Union[str, Path],
    scene: str,
    masks: ArrayLike,
    label_ids: ArrayLike,
    scores: ArrayLike,
    num_points: Optional[int] = None,
) -> Path:
    """Write one scene's predictions in a benchmark format (a scene's ``SceneMetadata.defaults.export_format``):
    :func:`export_scannet_predictions` or :func:`export_scannetpp_predictions`, same arguments."""
    return _export(out_dir, scene, masks, label_ids, scores, fmt, num_points)
