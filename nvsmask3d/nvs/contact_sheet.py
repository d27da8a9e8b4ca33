"""Prompt contact sheets: one PNG per proposal showing exactly the images CLIP was shown (docs/method.md#prompts).

Like the paper's qualitative figure: a title (proposal id, optional predicted label / score lines, prompt counts),
then one section per kind of prompt and sort of view (reference, interpolated) that exists for the proposal. The
sections are the prompt-kind records' (:data:`~nvsmask3d.nvs.prompts.PROMPT_KINDS`: ``reference_section`` and
``interpolated_section``, their titles and order), so a new kind has its sections without a change here; by default:

    reference crops | reference blur prompts | interpolated renders (crop) | interpolated renders (blur) |
    segmented-Gaussian renders

Each section is a header line and rows of at most ``max_cols`` tiles; every tile is the prompt image resized to
``tile × tile`` with a caption "cam <camera> <ref|interp> L<level>" under it.

Layout (pixels; :func:`contact_sheet_size` computes it):
    width  = max(MIN_WIDTH, 2·PAD + cols·tile + (cols − 1)·GAP), cols = min(max_cols, largest section) (≥ 1)
    height = 2·PAD + lines·LINE_H + Σ_sections (GAP + HEADER_H + rows·(tile + CAPTION_H) + (rows − 1)·GAP)
             (+ LINE_H for the "no prompts" line when there is no section)
    lines  = 2 + len(labels) (the title, the labels, the counts line)

Files are written atomically (encoded in memory, written to a temporary file in the same folder, then renamed).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch

from nvsmask3d.console import progress_bar
from nvsmask3d.data.io import atomic_write_bytes
from nvsmask3d.nvs.prompts import PROMPT_KINDS, PromptBatch

TILE = 160
CAPTION_H = 16
GAP = 4
PAD = 8
LINE_H = 22
HEADER_H = 20
MAX_COLS = 10
MIN_WIDTH = 480

_BG = (245, 245, 245)  # BGR
_FG = (20, 20, 20)
_HEADER = (120, 60, 20)
_FONT = cv2.FONT_HERSHEY_SIMPLEX

def all_sections() -> List[Tuple[bool, int, str]]:
    """(is_interpolated, kind code, title) of every section a sheet may have, in display order: two per prompt
    kind of :data:`~nvsmask3d.nvs.prompts.PROMPT_KINDS`, read when asked (so a kind registered later is there)."""
    found = [(s.order, interp, spec.code, s.title) for spec in PROMPT_KINDS.values()
             for interp, s in ((False, spec.reference_section), (True, spec.interpolated_section))]
    return [(interp, code, title) for _, interp, code, title in sorted(found, key=lambda f: f[:3])]


def sheet_sections(batch: PromptBatch) -> List[Tuple[str, List[int]]]:
    """(title, prompt indices) of the non-empty sections of a batch, in display order. A prompt of a kind code that
    no record has is a ValueError, never a tile left off the sheet."""
    interp = batch.is_interpolated.cpu()
    kind = batch.kind.cpu()
    out = []
    placed = torch.zeros_like(kind, dtype=torch.bool)
    for is_interp, k, name in all_sections():
        hit = (interp == is_interp) & (kind == k)
        placed |= hit
        idx = torch.nonzero(hit).flatten().tolist()
        if idx:
            out.append((name, idx))
    if not bool(placed.all()):
        codes = sorted(set(kind[~placed].tolist()))
        raise ValueError(f"prompt kind code(s) {codes} have no record in PROMPT_KINDS (known: "
                         f"{[s.code for s in PROMPT_KINDS.values()]})")
    return out


def contact_sheet_size(
    section_counts: Sequence[int], num_labels: int = 0, *, tile: int = TILE, max_cols: int = MAX_COLS
) -> Tuple[int, int]:
    """(height, width) of a contact sheet with these non-empty section sizes and label lines."""
    counts = [int(c) for c in section_counts if c > 0]
    cols = max(1, min(max_cols, max(counts, default=1)))
    width = max(MIN_WIDTH, 2 * PAD + cols * tile + (cols - 1) * GAP)
    height = 2 * PAD + (2 + num_labels) * LINE_H
    for c in counts:
        rows = math.ceil(c / max_cols)
        height += GAP + HEADER_H + rows * (tile + CAPTION_H) + (rows - 1) * GAP
    if not counts:
        height += LINE_H
    return height, width


def _ascii(text: str) -> str:
    return "".join(ch if 32 <= ord(ch) < 127 else "?" for ch in str(text))


def _text(canvas: np.ndarray, text: str, x: int, baseline: int, scale: float, color=_FG, thickness: int = 1) -> None:
    cv2.putText(canvas, _ascii(text), (int(x), int(baseline)), _FONT, scale, color, thickness, cv2.LINE_AA)


def _tile(image: torch.Tensor, tile: int) -> np.ndarray:
    """[3, S, S] float 0..1 -> [tile, tile, 3] uint8 BGR."""
    a = image.detach().to("cpu", torch.float32).clamp(0, 1).permute(1, 2, 0).numpy()
    a = np.ascontiguousarray((a * 255.0 + 0.5).astype(np.uint8)[..., ::-1])
    if a.shape[0] != tile or a.shape[1] != tile:
        interp = cv2.INTER_AREA if a.shape[0] > tile else cv2.INTER_LINEAR
        a = cv2.resize(a, (tile, tile), interpolation=interp)
    return a


def render_contact_sheet(
    batch: PromptBatch,
    instance: int,
    title: str = "",
    labels: Optional[Sequence[str]] = None,
    *,
    tile: int = TILE,
    max_cols: int = MAX_COLS,
) -> np.ndarray:
    """The contact sheet of one proposal as an [H, W, 3] uint8 BGR array (see the module docstring)."""
    assert tile >= 16 and max_cols >= 1, (tile, max_cols)
    b = batch.for_instance(int(instance))
    labels = [str(s) for s in (labels or [])]
    sections = sheet_sections(b)
    H, W = contact_sheet_size([len(i) for _, i in sections], len(labels), tile=tile, max_cols=max_cols)
    canvas = np.empty((H, W, 3), dtype=np.uint8)
    canvas[:] = _BG

    y = PAD
    head = f"proposal {int(instance)}" + (f" - {title}" if title else "")
    _text(canvas, head, PAD, y + LINE_H - 6, 0.6, thickness=2)
    y += LINE_H
    for line in labels:
        _text(canvas, line, PAD, y + LINE_H - 6, 0.55)
        y += LINE_H
    n_ref = int((~b.is_interpolated).sum())
    n_int = int(b.is_interpolated.sum())
    d_ref = int((~b.dropped_is_interpolated).sum())
    d_int = int(b.dropped_is_interpolated.sum())
    _text(
        canvas,
        f"{n_ref} reference + {n_int} interpolated prompts; dropped views (mask too small): "
        f"{d_ref} reference, {d_int} interpolated",
        PAD,
        y + LINE_H - 7,
        0.42,
    )
    y += LINE_H
    if not sections:
        _text(canvas, "no prompts for this proposal", PAD, y + LINE_H - 6, 0.5, color=(30, 30, 180))

    cam = b.camera.cpu().tolist()
    lev = b.level.cpu().tolist()
    interp = b.is_interpolated.cpu().tolist()
    for name, idx in sections:
        y += GAP
        _text(canvas, f"{name} ({len(idx)})", PAD, y + HEADER_H - 5, 0.5, color=_HEADER)
        y += HEADER_H
        rows = math.ceil(len(idx) / max_cols)
        for j, i in enumerate(idx):
            r, c = divmod(j, max_cols)
            x0 = PAD + c * (tile + GAP)
            y0 = y + r * (tile + CAPTION_H + GAP)
            canvas[y0 : y0 + tile, x0 : x0 + tile] = _tile(b.images[i], tile)
            cap = f"cam {cam[i]} {'interp' if interp[i] else 'ref'} L{lev[i]}"
            _text(canvas, cap, x0 + 2, y0 + tile + CAPTION_H - 4, 0.38)
        y += rows * (tile + CAPTION_H) + (rows - 1) * GAP
    return canvas


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)


def save_contact_sheet(
    path: Union[str, Path],
    batch: PromptBatch,
    instance: int,
    title: str = "",
    labels: Optional[Sequence[str]] = None,
    *,
    tile: int = TILE,
    max_cols: int = MAX_COLS,
) -> Path:
    """Write the contact sheet of one proposal as a PNG, atomically.

    Args:
        path: the PNG to write (parent folders are created; an existing file is replaced only once the new one is
            complete).
        batch: prompts of one or more proposals; only those of ``instance`` are shown.
        instance: the proposal id.
        title: shown after "proposal <id>" (e.g. the scene name).
        labels: extra text lines under the title, e.g. ["predicted: chair (0.83)", "ground truth: chair"].
        tile, max_cols: tile side and tiles per row.

    Returns:
        The path written.
    """
    path = Path(path)
    canvas = render_contact_sheet(batch, instance, title, labels, tile=tile, max_cols=max_cols)
    ok, buf = cv2.imencode(".png", canvas)
    if not ok:
        raise RuntimeError(f"could not encode the contact sheet of proposal {instance} as PNG")
    _write_atomic(path, buf.tobytes())
    return path


def save_contact_sheets(
    directory: Union[str, Path],
    batch: PromptBatch,
    instances: Optional[Sequence[int]] = None,
    titles: Optional[Mapping[int, str]] = None,
    labels: Optional[Mapping[int, Sequence[str]]] = None,
    *,
    tile: int = TILE,
    max_cols: int = MAX_COLS,
) -> Dict[int, Path]:
    """One sheet per proposal, ``<directory>/proposal_<id:04d>.png`` (default: every proposal in the batch,
    including those whose views were all dropped)."""
    directory = Path(directory)
    if instances is None:
        ids = torch.cat([batch.instance, batch.dropped_instance]).unique().cpu().tolist()
    else:
        ids = [int(i) for i in instances]
    out = {}
    with progress_bar("contact sheets", unit="sheets", disable=len(ids) < 2) as bar:
        task = bar.add_task("sheets", total=len(ids))
        for i in ids:
            out[i] = save_contact_sheet(
                directory / f"proposal_{i:04d}.png",
                batch,
                i,
                (titles or {}).get(i, ""),
                (labels or {}).get(i),
                tile=tile,
                max_cols=max_cols,
            )
            bar.advance(task)
    return out
