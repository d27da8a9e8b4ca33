"""Files of the ScanNet and ScanNet++ instance benchmarks: ground truth, predictions, ignore masks.

Formats:

- ground truth: ``<scene>.txt``, one integer per point (``label_id * 1000 + instance``);
- ScanNet predictions: ``<dir>/<scene>.txt`` with lines ``pred_mask/<scene>_<i>.txt <label_id> <confidence>``, each
  mask file one 0/1 per point;
- ScanNet++ predictions: ``<dir>/<scene>.txt`` with lines ``predicted_masks/<scene>_<iii>.json <label_id> <conf>``,
  each mask a run-length JSON ``{"length": N, "counts": "start len start len ..."}`` (runs of ones, 1-based starts);
- ScanNet++ ignore mask (``scans/mesh_aligned_0.05_mask.txt``): indices of the points the evaluation ignores, one per
  line (read as the toolkit does: ``np.isin(arange(N), indices)``).

Scoring a folder of these files is :func:`nvsmask3d.eval.score_files.evaluate_paths` (this module reads and writes
only; it knows no class list and no AP).

Mask paths are relative to the prediction file's folder and must stay inside it (as the official readers demand),
symbolic links resolved (:func:`nvsmask3d.data.untrusted.resolve_inside`).
The format of each line is told by its mask's extension (``.json``: run-length, anything else: 0/1 text), so a
prediction folder of either format (or a mix) is read alike. Readers check everything and raise one-line
``UserInputError`` messages that name the file.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterator, Literal, Mapping, Optional, Protocol, Sequence, Tuple, Union

import numpy as np
import scipy.sparse as sp

from nvsmask3d.console import UserInputError, print_warning
from nvsmask3d.data.io import atomic_open, atomic_write_bytes
from nvsmask3d.data.untrusted import resolve_inside

PathLike = Union[str, Path]
PredictionFormat = Literal["scannet", "scannetpp"]

SCANNET_MASK_DIR = "pred_mask"
SCANNETPP_MASK_DIR = "predicted_masks"
SCANNETPP_IGNORE_FILE = "mesh_aligned_0.05_mask.txt"


@dataclass(frozen=True)
class PredictionFile:
    """The content of one ``<scene>.txt`` prediction file: masks, label ids and confidences in file order."""

    masks: sp.csr_matrix
    """[M, N] bool, one row per prediction."""
    labels: np.ndarray
    """[M] int64 label ids."""
    scores: np.ndarray
    """[M] float64 confidences (finite)."""

    def __len__(self) -> int:
        return int(self.masks.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.masks.shape[1])

    @staticmethod
    def empty(num_points: int) -> "PredictionFile":
        return PredictionFile(sp.csr_matrix((0, int(num_points)), dtype=bool), np.zeros(0, np.int64), np.zeros(0))


class PredictionsRecord(Protocol):
    """Anything with ``masks`` [M, N] (dense or scipy-sparse), ``labels`` [M] and ``scores`` [M]
    (:class:`PredictionFile`, ``nvsmask3d.eval.ap.ScenePredictions``)."""

    masks: Any
    labels: Any
    scores: Any


PredictionsLike = Union[PredictionsRecord, Sequence[Tuple[np.ndarray, int, float]]]
"""A predictions record, or a list of ``(mask [N], label_id, confidence)``."""


def _as_prediction_file(predictions: PredictionsLike, num_points: Optional[int]) -> PredictionFile:
    if hasattr(predictions, "masks"):
        masks = predictions.masks
        masks = sp.csr_matrix(masks).astype(bool) if sp.issparse(masks) else sp.csr_matrix(np.asarray(masks) != 0)
        labels, scores = np.asarray(predictions.labels), np.asarray(predictions.scores, np.float64)
    else:
        items = list(predictions)
        if not items:
            return PredictionFile.empty(0 if num_points is None else num_points)
        rows = [np.asarray(mask).reshape(-1) != 0 for mask, _, _ in items]
        n = rows[0].shape[0] if num_points is None else int(num_points)
        if any(r.shape[0] != n for r in rows):
            raise ValueError(f"every prediction mask must have {n} points")
        masks = sp.csr_matrix(np.stack(rows))
        labels = np.asarray([label for _, label, _ in items])
        scores = np.asarray([score for _, _, score in items], np.float64)
    masks.eliminate_zeros()
    labels = labels.reshape(-1)
    if labels.size and not np.all(np.equal(np.mod(labels, 1), 0)):
        raise ValueError("prediction label ids must be integers")
    scores = scores.reshape(-1)
    if not (masks.shape[0] == labels.shape[0] == scores.shape[0]):
        raise ValueError(f"{masks.shape[0]} prediction masks but {labels.shape[0]} labels and {scores.shape[0]} scores")
    if not np.all(np.isfinite(scores)):
        raise ValueError("prediction confidences must be finite")
    return PredictionFile(masks, labels.astype(np.int64), scores)


# --------------------------------------------------------------------------------------------------------------------
# Integer-per-line files
# --------------------------------------------------------------------------------------------------------------------


_INT64 = np.iinfo(np.int64)


def _read_int_lines(path: Path, what: str) -> np.ndarray:
    if not path.is_file():
        raise UserInputError(f"{path}: {what} file not found")
    raw = path.read_bytes()
    buf = np.frombuffer(raw, dtype=np.uint8)
    # Fast path: exactly one digit per line, "d\n" repeated (what write_mask_txt writes).
    if buf.size and buf.size % 2 == 0 and np.all(buf[1::2] == 10) and np.all((buf[0::2] >= 48) & (buf[0::2] <= 57)):
        return buf[0::2].astype(np.int64) - 48
    lines = raw.splitlines()
    if lines and not lines[-1].strip():
        lines = lines[:-1]
    try:
        return np.array([line.strip() for line in lines], dtype=np.int64) if lines else np.zeros(0, np.int64)
    except (ValueError, OverflowError):
        for n, line in enumerate(lines, start=1):
            try:
                value = int(line.strip())
            except ValueError:
                raise UserInputError(
                    f"{path}:{n}: expected one integer per line, got {line.decode(errors='replace')!r}"
                ) from None
            if not _INT64.min <= value <= _INT64.max:
                raise UserInputError(f"{path}:{n}: {value} does not fit a 64-bit integer") from None
        raise UserInputError(f"{path}: expected one integer per line") from None


def read_ids(path: PathLike, num_points: Optional[int] = None) -> np.ndarray:
    """Ids [N] int64 of a ``<scene>.txt`` (one integer per line: label_id * 1000 + instance), any int64 value;
    ground truth to be scored is read with :func:`read_ground_truth`, which checks the values."""
    path = Path(path)
    ids = _read_int_lines(path, "ground-truth")
    if ids.size == 0:
        raise UserInputError(f"{path}: ground-truth file is empty")
    if num_points is not None and ids.shape[0] != num_points:
        raise UserInputError(f"{path}: {ids.shape[0]} lines, expected {num_points} (one per point)")
    return ids


def read_ground_truth(path: PathLike, num_points: Optional[int] = None) -> np.ndarray:
    """Ground-truth ids [N] int64 to be scored: :func:`read_ids`, every id >= 0 as the benchmarks write them
    (0: unlabelled).

    A negative id is refused: the AP's floor division would make it label -1 (void), so its points would silently
    drop out of the evaluation. A label id outside the class list is accepted: by the benchmark's rules its points
    are void (``nvsmask3d ap`` warns when most of the ground truth is outside ``--classes``)."""
    ids = read_ids(path, num_points)
    negative = np.flatnonzero(ids < 0)
    if negative.size:
        rest = negative.size - 1
        more = f" (and {rest} more line{'s' if rest > 1 else ''})" if rest else ""
        raise UserInputError(
            f"{path}:{negative[0] + 1}: ground-truth id {ids[negative[0]]} is negative; ids are label_id * 1000 + "
            f"instance, >= 0 (0: unlabelled){more}"
        )
    return ids


def write_ids(path: PathLike, ids: np.ndarray) -> Path:
    """Write one integer per line (ground-truth ids)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ids = np.asarray(ids).reshape(-1).astype(np.int64)
    with atomic_open(path) as handle:
        handle.write("".join(f"{v}\n" for v in ids.tolist()).encode("ascii"))
    return path


def read_mask_txt(path: PathLike, num_points: Optional[int] = None) -> np.ndarray:
    """A ScanNet mask file (one 0/1 per point) → bool [N]."""
    path = Path(path)
    values = _read_int_lines(path, "prediction mask")
    if num_points is not None and values.shape[0] != num_points:
        raise UserInputError(f"{path}: {values.shape[0]} lines, expected {num_points} (one per ground-truth point)")
    bad = np.flatnonzero((values != 0) & (values != 1))
    if bad.size:
        raise UserInputError(f"{path}:{bad[0] + 1}: mask values must be 0 or 1, got {values[bad[0]]}")
    return values.astype(bool)


def write_mask_txt(path: PathLike, mask: np.ndarray) -> Path:
    """Write a bool/0-1 mask [N] as one 0/1 per line."""
    path = Path(path)
    atomic_write_bytes(path, _mask_txt_bytes(mask))
    return path


def _mask_txt_bytes(mask: np.ndarray) -> bytes:
    """A bool/0-1 mask [N] as ``"0\\n"`` / ``"1\\n"`` lines."""
    mask = np.asarray(mask).reshape(-1) != 0
    out = np.full(2 * mask.shape[0], 10, dtype=np.uint8)
    out[0::2] = 48 + mask.astype(np.uint8)
    return out.tobytes()


def read_ignore(path: PathLike, num_points: int) -> np.ndarray:
    """A ScanNet++ ignore file (indices of ignored points, one per line) → bool [N] (True: excluded)."""
    path = Path(path)
    indices = _read_int_lines(path, "ignore-mask")
    bad = np.flatnonzero((indices < 0) | (indices >= num_points))
    if bad.size:
        raise UserInputError(
            f"{path}:{bad[0] + 1}: point index {indices[bad[0]]} out of range for {num_points} ground-truth points"
        )
    ignore = np.zeros(num_points, bool)
    ignore[indices] = True
    return ignore


# --------------------------------------------------------------------------------------------------------------------
# Run-length masks (ScanNet++)
# --------------------------------------------------------------------------------------------------------------------


def rle_encode(mask: np.ndarray) -> Dict[str, Union[int, str]]:
    """bool [N] → ``{"length": N, "counts": "start len ..."}``, runs of ones with 1-based starts."""
    mask = np.asarray(mask).reshape(-1) != 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    starts, ends = edges[0::2], edges[1::2]
    runs = np.stack([starts + 1, ends - starts], axis=1).reshape(-1)
    return {"length": int(mask.shape[0]), "counts": " ".join(map(str, runs.tolist()))}


def _rle_indices(rle: Mapping, where: str) -> tuple[int, np.ndarray]:
    """(length, sorted 0-based indices of the ones) of a run-length mask; validates it."""
    if not isinstance(rle, Mapping) or "length" not in rle or "counts" not in rle:
        raise UserInputError(f'{where}: expected a JSON object {{"length": N, "counts": "start len ..."}}')
    try:
        length = int(rle["length"])
        counts = rle["counts"]
        runs = np.array(counts.split() if isinstance(counts, str) else list(counts), dtype=np.int64)
    except (TypeError, ValueError):
        raise UserInputError(f"{where}: 'length' must be an integer and 'counts' integers") from None
    if length < 0 or runs.size % 2:
        raise UserInputError(f"{where}: 'counts' must hold (start, length) pairs and 'length' be >= 0")
    starts, lens = runs[0::2] - 1, runs[1::2]
    ends = starts + lens
    if np.any(starts < 0) or np.any(lens < 1) or np.any(ends > length) or np.any(starts[1:] < ends[:-1]):
        raise UserInputError(
            f"{where}: runs must have 1-based starts, lengths >= 1, be sorted, disjoint and fit 'length'"
        )
    total = int(lens.sum())
    # indices: for each run, starts[k] + 0..lens[k]-1, without a Python loop
    offsets = np.arange(total) - np.repeat(np.cumsum(lens) - lens, lens)
    return length, np.repeat(starts, lens) + offsets


def rle_decode(rle: Mapping) -> np.ndarray:
    """``{"length": N, "counts": "start len ..."}`` → bool [N]."""
    length, idx = _rle_indices(rle, "run-length mask")
    mask = np.zeros(length, bool)
    mask[idx] = True
    return mask


# --------------------------------------------------------------------------------------------------------------------
# Prediction files
# --------------------------------------------------------------------------------------------------------------------


def _check_scene_name(scene: str) -> None:
    if not scene or any(ch.isspace() for ch in scene) or "/" in scene or os.sep in scene:
        raise ValueError(f"scene name {scene!r} must be non-empty, without spaces or path separators")


def prediction_files(
    scene: str,
    predictions: PredictionsLike,
    fmt: PredictionFormat = "scannet",
    num_points: Optional[int] = None,
) -> Iterator[Tuple[str, bytes]]:
    """The files of one scene's predictions, one at a time: (path relative to the prediction folder, content), the
    masks in prediction order, then ``<scene>.txt``. Confidences are written with ``repr`` (exact round trip)."""
    _check_scene_name(scene)
    preds = _as_prediction_file(predictions, num_points)
    if fmt == "scannet":
        mask_dir, ext = SCANNET_MASK_DIR, "txt"
    elif fmt == "scannetpp":
        mask_dir, ext = SCANNETPP_MASK_DIR, "json"
    else:
        raise ValueError(f"unknown prediction format {fmt!r}: 'scannet' or 'scannetpp'")
    lines = []
    masks = preds.masks.tocsr()
    for i in range(len(preds)):
        mask = np.zeros(preds.num_points, bool)
        mask[masks.indices[masks.indptr[i] : masks.indptr[i + 1]]] = True
        if fmt == "scannetpp":
            rel, data = f"{mask_dir}/{scene}_{i:03d}.{ext}", json.dumps(rle_encode(mask)).encode()
        else:
            rel, data = f"{mask_dir}/{scene}_{i}.{ext}", _mask_txt_bytes(mask)
        yield rel, data
        lines.append(f"{rel} {int(preds.labels[i])} {float(preds.scores[i])!r}\n")
    yield f"{scene}.txt", "".join(lines).encode()


def write_predictions(
    out_dir: PathLike,
    scene: str,
    predictions: PredictionsLike,
    fmt: PredictionFormat = "scannet",
    num_points: Optional[int] = None,
) -> Path:
    """Write one scene's predictions in the ScanNet (0/1 text masks) or ScanNet++ (run-length JSON) format
    (:func:`prediction_files`), each file atomically, ``<scene>.txt`` last. Returns ``<out_dir>/<scene>.txt``.

    A failure leaves the files written before it; :func:`nvsmask3d.eval.export.export_scannet_predictions` stages
    a whole scene and swaps it in, so an earlier export stays whole."""
    out_dir = Path(out_dir)
    for rel, data in prediction_files(scene, predictions, fmt, num_points):
        (out_dir / rel).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(out_dir / rel, data)
    return out_dir / f"{scene}.txt"


def read_predictions(
    pred_file: PathLike, num_points: Optional[int] = None, root: Optional[PathLike] = None
) -> PredictionFile:
    """Read a ``<scene>.txt`` prediction file of either format (told per line by the mask's extension).

    ``num_points``: the ground truth's point count (every mask must have it; if None, all masks must agree);
    ``root``: the folder masks must stay inside (default: the prediction file's folder)."""
    pred_file = Path(pred_file)
    if not pred_file.is_file():
        raise UserInputError(f"{pred_file}: prediction file not found")
    base = pred_file.parent
    root = Path(root) if root is not None else base
    root_abs = os.path.abspath(root)
    entries: Dict[str, tuple] = {}
    for n, line in enumerate(pred_file.read_text(errors="replace").splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        where = f"{pred_file}:{n}"
        if len(parts) != 3:
            raise UserInputError(f"{where}: expected '<relative mask path> <label id> <confidence>', got {line!r}")
        rel, label_s, conf_s = parts
        if os.path.isabs(rel):
            raise UserInputError(f"{where}: mask path {rel!r} must be relative to the prediction file's folder")
        mask_path = os.path.abspath(os.path.join(base, rel))
        if os.path.commonpath([mask_path, root_abs]) != root_abs:
            raise UserInputError(f"{where}: mask path {rel!r} points outside the prediction folder")
        try:
            label_f, conf = float(label_s), float(conf_s)
        except ValueError:
            raise UserInputError(
                f"{where}: label id and confidence must be numbers, got {label_s!r} {conf_s!r}"
            ) from None
        if not math.isfinite(label_f) or label_f != int(label_f):
            raise UserInputError(f"{where}: label id must be an integer, got {label_s!r}")
        if not math.isfinite(conf) or conf < 0:
            raise UserInputError(f"{where}: confidence must be a finite number >= 0, got {conf_s!r}")
        if mask_path in entries:
            # The official readers key predictions by mask file: a repeated file keeps its first place, last values.
            print_warning(f"warning: {where}: mask {rel} listed twice; the last line wins")
            entries[mask_path] = (entries[mask_path][0], int(label_f), conf)
        else:
            entries[mask_path] = (rel, int(label_f), conf)

    indptr, indices, labels, scores = [0], [], [], []
    for rel, label, conf in entries.values():
        # Resolved before anything is read, so a link to a file elsewhere is refused and never quoted.
        path = resolve_inside(Path(os.path.normpath(base / rel)), root, "predictions folder")
        if not path.is_file():
            raise UserInputError(f"{pred_file}: mask file {rel} not found")
        if Path(rel).suffix.lower() == ".json":  # the line's name tells the format, not a link's target
            try:
                rle = json.loads(path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise UserInputError(
                    f"{path}: not a JSON run-length mask ({exc.msg if hasattr(exc, 'msg') else exc})"
                ) from None
            length, idx = _rle_indices(rle, str(path))
        else:
            mask = read_mask_txt(path)
            length, idx = mask.shape[0], np.flatnonzero(mask)
        if num_points is None:
            num_points = length
        if length != num_points:
            raise UserInputError(f"{path}: mask has {length} points, the ground truth {num_points}")
        indices.append(idx)
        indptr.append(indptr[-1] + idx.shape[0])
        labels.append(label)
        scores.append(conf)
    if num_points is None:
        num_points = 0
    if not labels:
        return PredictionFile.empty(num_points)
    idx = np.concatenate(indices).astype(np.int64)
    masks = sp.csr_matrix((np.ones(idx.shape[0], bool), idx, np.asarray(indptr)), shape=(len(labels), num_points))
    return PredictionFile(masks, np.asarray(labels, np.int64), np.asarray(scores, np.float64))
