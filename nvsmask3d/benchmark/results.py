"""A configuration's labelled proposals on disk: ``DIR/scenes/<scene>/<config-id>/predictions.pt``.

The evaluation step writes them beside results.json; the report reads them back to score every configuration over
all its finished scenes at once (pooled AP needs the masks, not only each scene's numbers). Masks are stored sparse
(the point indices of each mask), written atomically.

The scene's ground truth (and ScanNet++'s ignore list) is kept beside them, as ``DIR/scenes/<scene>/truth/``, a copy
of the dataset's files made when the scene is evaluated: the tables score from the benchmark folder alone, so
they can be made (``--collect``) where the dataset is not.

A benchmark folder may come from elsewhere (copied from a cluster, handed over): :func:`load_predictions` reads
nothing outside it (every file's links resolved, the ground truth a predictions file names included), reads the
file as data only, checks its layout and bounds what it allocates; each problem is one line naming the file.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any, Dict, Optional

import torch

from nvsmask3d.console import UserInputError, exception_line
from nvsmask3d.data.benchmark_io import read_ids
from nvsmask3d.data.io import atomic_open, atomic_write_bytes
from nvsmask3d.data.untrusted import load_torch_file, printable_path, resolve_inside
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
    removed from there), for :func:`load_predictions`. A ``truth/`` that links out of the scene folder is refused
    (nothing is written through it)."""
    folder = Path(scene_folder) / TRUTH_DIR
    if os.path.lexists(folder):
        resolve_inside(folder, scene_folder, "scene folder")
    folder.mkdir(parents=True, exist_ok=True)
    for source, name in ((gt_path, GT_COPY), (ignore_path, IGNORE_COPY)):
        target = folder / name
        if source is None:
            target.unlink(missing_ok=True)
        elif not target.is_file() or target.read_bytes() != Path(source).read_bytes():
            atomic_write_bytes(target, Path(source).read_bytes())


MAX_MASK_ENTRIES = 1 << 32
"""Most entries (masks × points) of the masks a predictions file unpacks to: 4 GB of booleans (ScanNet++'s largest
scenes, a thousand masks over two million points, take half of it)."""

_FIELDS = ("name", "dataset", "num_points", "indices", "offsets", "label_ids", "scores", "gt_path", "ignore_path")
"""What :func:`save_predictions` writes."""


def _checked_payload(p: Any, path: Path, fix: str) -> Dict[str, Any]:
    """The fields of a loaded predictions file, checked against what :func:`save_predictions` writes (so that
    unpacking it cannot index out of range or allocate more than the file describes)."""
    def bad(what: str) -> UserInputError:
        return UserInputError(f"{path}: not a predictions file of nvsmask3d ({what}); {fix}")

    if not isinstance(p, dict):
        raise bad(f"holds a {type(p).__name__}")
    missing = [k for k in _FIELDS if k not in p]
    if missing:
        raise bad(f"no {missing[0]!r}")
    n = p["num_points"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise bad(f"num_points {n!r}")
    for key in ("indices", "offsets", "label_ids", "scores"):
        if not isinstance(p[key], torch.Tensor) or p[key].dim() != 1:
            raise bad(f"{key} is not a 1-D tensor")
    offsets, indices = p["offsets"], p["indices"]
    if offsets.is_floating_point() or indices.is_floating_point() or len(offsets) < 1:
        raise bad("offsets or indices are not integers")
    if int(offsets[0]) != 0 or bool((offsets[1:] < offsets[:-1]).any()) or int(offsets[-1]) != len(indices):
        raise bad("offsets do not delimit the indices")
    if len(indices) and (int(indices.min()) < 0 or int(indices.max()) >= n):
        raise bad(f"point indices outside 0..{n - 1}")
    masks = len(offsets) - 1
    if len(p["label_ids"]) != masks or len(p["scores"]) != masks:
        raise bad(f"{len(p['label_ids'])} labels and {len(p['scores'])} scores for {masks} masks")
    if masks * n > MAX_MASK_ENTRIES:
        raise bad(f"{masks} masks over {n} points, more than {MAX_MASK_ENTRIES} mask entries")
    for key in ("name", "dataset"):
        if not isinstance(p[key], str):
            raise bad(f"{key} is not a string")
    for key in ("gt_path", "ignore_path"):
        if p[key] is not None and not isinstance(p[key], str):
            raise bad(f"{key} is not a path")
    return p


def _truth_file(copy: Path, recorded: Optional[str], root: Path, path: Path, fix: str) -> Optional[Path]:
    """The file to read for a predictions file's ground truth (or ignore list): none when it recorded none; its
    scene's copy in ``truth/``; else (results of earlier versions) the file it recorded, when that is inside the
    benchmark folder. Every one resolved inside ``root``, or refused in one line."""
    if not recorded:
        return None
    if os.path.lexists(copy):
        return resolve_inside(copy, root, "benchmark folder")
    try:
        return resolve_inside(Path(recorded), root, "benchmark folder")
    except UserInputError:
        raise UserInputError(
            f"{path}: names {printable_path(recorded)}, which is not inside the benchmark folder {root} (--collect "
            f"reads that folder alone), and {copy} is absent; {fix}"
        ) from None


def load_predictions(path: Path, root: Optional[Path] = None) -> SceneResult:
    """The :class:`~nvsmask3d.eval.labelling.SceneResult` of a saved predictions.pt (with its ground truth).

    Args:
        path: ``DIR/scenes/<scene>/<config-id>/predictions.pt``.
        root: the benchmark folder ``DIR`` nothing is read outside of; None: the folder four levels up.

    A missing, truncated, foreign or hostile file (pickled objects, a link or a ground truth outside ``root``) is
    one UserInputError line naming it and saying to evaluate that configuration anew.
    """
    path = Path(path)
    root = Path(root) if root is not None else path.absolute().parents[min(3, len(path.absolute().parents) - 1)]
    fix = f"remove {path.parent} and run the benchmark again, which evaluates that configuration anew"
    if not os.path.lexists(path):
        raise UserInputError(f"{path}: missing, though its results.json is there; {fix}")
    source = resolve_inside(path, root, "benchmark folder")
    try:  # as data only: a predictions.pt from elsewhere that holds pickled objects is refused, never unpickled
        p = _checked_payload(load_torch_file(source, "predictions file", fix), path, fix)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as err:  # torn, truncated, not torch's
        raise UserInputError(f"{path}: unreadable, truncated or damaged ({exception_line(err, 120)}); {fix}") from None
    n, offsets = p["num_points"], p["offsets"].long()
    # The scene's copies (scenes/<scene>/truth/) when there are, else the files earlier versions recorded.
    truth = path.parent.parent / TRUTH_DIR
    gt_file = _truth_file(truth / GT_COPY, p["gt_path"], root, path, fix)
    ignore_file = _truth_file(truth / IGNORE_COPY, p["ignore_path"], root, path, fix)
    gt = torch.from_numpy(read_ids(gt_file, n)) if gt_file is not None else None  # before the masks: n is checked
    counts = offsets[1:] - offsets[:-1]
    masks = torch.zeros(len(counts), n, dtype=torch.bool)
    masks[torch.repeat_interleave(torch.arange(len(counts)), counts), p["indices"].long()] = True
    return SceneResult(name=p["name"], dataset=p["dataset"], masks=masks, label_ids=p["label_ids"],
                       scores=p["scores"], num_proposals=int(len(counts)), dropped_no_view=0, gt_ids=gt,
                       ignore_path=str(ignore_file) if ignore_file is not None else None)
