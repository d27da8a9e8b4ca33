"""A configuration's labelled proposals on disk: ``DIR/scenes/<scene>/<config-id>/predictions.pt``.

The evaluation step writes them beside results.json; the report reads them back to score every configuration over
all its finished scenes at once (pooled AP needs the masks, not only each scene's numbers). Masks are stored sparse
(the point indices of each mask), written atomically.

The scene's ground truth (and ScanNet++'s ignore list) is kept beside them, as ``DIR/scenes/<scene>/truth/``, a copy
of the dataset's files made when the scene is evaluated: the tables score from the benchmark folder alone, so
they can be made (``--collect``) where the dataset is not.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import torch

from nvsmask3d.data.benchmark_io import read_ids
from nvsmask3d.data.io import atomic_open, atomic_write_bytes
from nvsmask3d.data.untrusted import load_torch_file
from nvsmask3d.eval.labelling import SceneResult


def save_predictions(path: Path, result: SceneResult, gt_path: Optional[str], num_points: int) -> None:
    """A scene's labelled proposals (sparse point indices per mask, label ids, scores, where the ground truth is),
    atomically."""
    masks = result.masks.bool()
    counts = masks.sum(dim=1)
    indices = masks.nonzero()[:, 1].to(torch.int32)
    payload = {"name": result.name, "dataset": result.dataset, "num_points": int(num_points),
               "indices": indices, "offsets": torch.cat([counts.new_zeros(1), counts.cumsum(0)]),
               "label_ids": result.label_ids.cpu(), "scores": result.scores.cpu(),
               "gt_path": gt_path, "ignore_path": result.ignore_path}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as f:
        torch.save(payload, f)


TRUTH_DIR = "truth"
GT_COPY = "ground_truth.txt"
IGNORE_COPY = "ignore.txt"


def keep_truth(scene_folder: Path, gt_path: Optional[Path], ignore_path: Optional[Path]) -> None:
    """Copy the scene's ground truth and ignore list into ``scene_folder/truth/`` (atomically; an absent one is
    removed from there), for :func:`load_predictions`."""
    folder = Path(scene_folder) / TRUTH_DIR
    folder.mkdir(parents=True, exist_ok=True)
    for source, name in ((gt_path, GT_COPY), (ignore_path, IGNORE_COPY)):
        target = folder / name
        if source is None:
            target.unlink(missing_ok=True)
        elif not target.is_file() or target.read_bytes() != Path(source).read_bytes():
            atomic_write_bytes(target, Path(source).read_bytes())


def load_predictions(path: Path) -> SceneResult:
    """The :class:`~nvsmask3d.eval.labelling.SceneResult` of a saved predictions.pt (with its ground truth)."""
    # Read as data only: a predictions.pt from elsewhere that holds pickled objects is refused, never unpickled.
    fix = f"remove {Path(path).parent} and run the benchmark again, which evaluates that configuration anew"
    p = load_torch_file(path, "predictions file", fix)
    n, offsets = p["num_points"], p["offsets"]
    masks = torch.zeros(len(offsets) - 1, n, dtype=torch.bool)
    for i in range(len(offsets) - 1):
        masks[i, p["indices"][offsets[i]:offsets[i + 1]].long()] = True
    # The scene's copies (scenes/<scene>/truth/) when there are, else the dataset's files of earlier versions.
    truth = Path(path).parent.parent / TRUTH_DIR
    gt_path = truth / GT_COPY if (truth / GT_COPY).is_file() else p["gt_path"]
    ignore_path = str(truth / IGNORE_COPY) if (truth / IGNORE_COPY).is_file() else p["ignore_path"]
    gt = torch.from_numpy(read_ids(gt_path, n)) if p["gt_path"] else None
    return SceneResult(name=p["name"], dataset=p["dataset"], masks=masks, label_ids=p["label_ids"],
                       scores=p["scores"], num_proposals=int(len(offsets) - 1), dropped_no_view=0, gt_ids=gt,
                       ignore_path=ignore_path if p["ignore_path"] else None)
