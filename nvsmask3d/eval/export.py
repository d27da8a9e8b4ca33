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
Gaussian order, label ids, scores) and removes a previous export of the same scene first, so that no stale mask
files are left beside the new list.

Order and confidences (docs/method.md#evaluation-protocol): the lines keep the order of the predictions handed
over, and confidences are written exactly (``repr``). Both matter to the official scripts: each ground-truth
instance takes the first matching prediction *of the file*, so with the paper's confidence 1.0 for every
prediction (``--confidence one``) the file order is the only tie-break, and an exported file scores what
:func:`nvsmask3d.eval.ap.evaluate_instances` gives for the same predictions in memory.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional, Union

import numpy as np
import torch
from rich.markup import escape

from nvsmask3d.console import CONSOLE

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


def _remove_previous(out_dir: Path, scene: str, mask_dir: str, ext: str) -> int:
    """Delete mask files of an earlier export of ``scene`` (only names this module writes)."""
    folder = out_dir / mask_dir
    if not folder.is_dir():
        return 0
    pattern = re.compile(re.escape(scene) + r"_\d+\." + ext)
    removed = 0
    for path in folder.iterdir():
        if pattern.fullmatch(path.name) and path.is_file():
            path.unlink()
            removed += 1
    return removed


def _export(out_dir, scene, masks, label_ids, scores, fmt, num_points) -> Path:
    from nvsmask3d.data.benchmark_io import SCANNET_MASK_DIR, SCANNETPP_MASK_DIR, write_predictions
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
    removed = _remove_previous(out_dir, scene, mask_dir, ext)
    preds = ScenePredictions(m, labels, conf)
    path = write_predictions(out_dir, scene, preds, fmt=fmt)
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
