"""A configuration's labelled proposals on disk: ``DIR/scenes/<scene>/<config-id>/predictions.pt``.

The evaluation step writes them beside results.json; the report reads them back to score every configuration over
all its finished scenes at once (pooled AP needs the masks, not only each scene's numbers). Masks are stored sparse
(the point indices of each mask), written atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import torch

from nvsmask3d.data.benchmark_io import read_ids
from nvsmask3d.data.io import atomic_open, load_torch_file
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


def load_predictions(path: Path) -> SceneResult:
    """The :class:`~nvsmask3d.eval.labelling.SceneResult` of a saved predictions.pt (with its ground truth)."""
    # Read as data only: a predictions.pt from elsewhere that holds pickled objects is refused, never unpickled.
    fix = f"remove {Path(path).parent} and run the benchmark again, which evaluates that configuration anew"
    p = load_torch_file(path, "predictions file", fix)
    n, offsets = p["num_points"], p["offsets"]
    masks = torch.zeros(len(offsets) - 1, n, dtype=torch.bool)
    for i in range(len(offsets) - 1):
        masks[i, p["indices"][offsets[i]:offsets[i + 1]].long()] = True
    gt = torch.from_numpy(read_ids(p["gt_path"], n)) if p["gt_path"] else None
    return SceneResult(name=p["name"], dataset=p["dataset"], masks=masks, label_ids=p["label_ids"],
                       scores=p["scores"], num_proposals=int(len(offsets) - 1), dropped_no_view=0, gt_ids=gt,
                       ignore_path=p["ignore_path"])
