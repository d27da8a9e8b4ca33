"""What CLIP saw, for the report: the contact sheets of a few proposals per scene (docs/method.md#prompts).

One configuration per benchmark keeps them (:func:`sheet_config`): the first, in the spec's order, with
interpolated views (N_interp > 0: the method's point, the novel views), else the first. While its prompts are built
it keeps the prompt images of its first ``limit`` proposals that have prompts (those are the ones that get a label),
and once the scene is labelled writes one small contact sheet per proposal, with the predicted class and, where the
scene has ground truth, the class of the ground-truth instance the proposal overlaps most (its IoU), into
``DIR/scenes/<scene>/<config-id>/prompts/``. A rerun leaves a folder that has sheets alone. Keeping the prompts
means that configuration computes them instead of reading the feature cache; every other configuration reads it
as before.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from nvsmask3d.benchmark.grid import GridConfig
from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.proposals import Proposals
from nvsmask3d.nvs.contact_sheet import save_contact_sheet
from nvsmask3d.nvs.prompts import PromptBatch
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.protocols import filled

PROMPTS_DIR = "prompts"
"""The sheets' folder inside a configuration's result folder."""
THUMB_TILE = 64
"""Tile side (pixels) of the sheets the report embeds: small, the report stays a few hundred KB."""
THUMB_COLS = 8
"""Tiles per row of those sheets."""


def sheets_of(config_folder: Path) -> List[Path]:
    """The contact sheets kept in a configuration's result folder, by proposal id."""
    return sorted((Path(config_folder) / PROMPTS_DIR).glob("proposal_*.png"))


def sheet_config(configs: Sequence[GridConfig], base: EvalConfig) -> Optional[GridConfig]:
    """The configuration that keeps the contact sheets: the first with interpolated views (its N_interp, the
    protocol's filled in, above 0), else the first; None without configurations."""
    for c in configs:
        if filled(c.settings(base)).n_interp > 0:
            return c
    return configs[0] if configs else None


def sheet_order(configs: Sequence[GridConfig], base: EvalConfig) -> List[GridConfig]:
    """The configurations in the order the report looks for a scene's sheets: :func:`sheet_config` first (a
    folder of an earlier version may hold another configuration's), then the spec's order."""
    first = sheet_config(configs, base)
    return ([first] if first is not None else []) + [c for c in configs if c is not first]


def matched_truth(mask: np.ndarray, gt_ids: np.ndarray) -> Optional[Tuple[int, float]]:
    """(ground-truth id, IoU) of the ground-truth instance (id >= 1000: ``label_id * 1000 + instance``) that
    ``mask`` ([N] bool) overlaps with the highest IoU over the points ``gt_ids`` ([N] ints) labels; None when it
    overlaps none. Ties: the lower id."""
    mask = np.asarray(mask, dtype=bool)
    gt_ids = np.asarray(gt_ids).astype(np.int64)
    inside, inter = np.unique(gt_ids[mask & (gt_ids >= 1000)], return_counts=True)
    if len(inside) == 0:
        return None
    ids, sizes = np.unique(gt_ids, return_counts=True)
    union = mask.sum() + sizes[np.searchsorted(ids, inside)] - inter
    iou = inter / union
    best = int(np.argmax(iou))  # np.unique sorts: the first maximum is the lowest id
    return int(inside[best]), float(iou[best])


def caption_lines(label_id: int, score: float, class_list: ClassList, mask: Optional[np.ndarray] = None,
                  gt_ids: Optional[np.ndarray] = None) -> List[str]:
    """The label lines of a proposal's sheet: ``predicted: <class> (<score>)`` and, with ground truth,
    ``truth: <class> (IoU <iou>)`` of :func:`matched_truth` (``truth: none`` when the proposal overlaps no
    ground-truth instance)."""
    names = class_list.id_to_name
    lines = [f"predicted: {names.get(int(label_id), str(int(label_id)))} ({float(score):.2f})"]
    if mask is not None and gt_ids is not None:
        match = matched_truth(mask, gt_ids)
        if match is None:
            lines.append("truth: none (no ground-truth instance)")
        else:
            label = match[0] // 1000
            lines.append(f"truth: {names.get(label, str(label))} (IoU {match[1]:.2f})")
    return lines


class PromptKeeper:
    """An ``on_prompts`` hook that keeps the prompts of the first ``limit`` proposals with prompts, then
    :meth:`write` draws their sheets with the labels the evaluation gave them."""

    def __init__(self, scene: str, limit: int) -> None:
        self.scene = scene
        self.limit = limit
        self.kept: Dict[int, Tuple[int, PromptBatch]] = {}
        """proposal index -> (its source id, its prompts on the CPU)."""
        self.labelled_order: List[int] = []
        """Every proposal index with prompts, in order: the rows of the scene's labelled result."""

    def __call__(self, proposals: Proposals, batch: PromptBatch) -> None:
        # A proposal with at least one prompt has a fused feature and a label: the labelled rows follow this order.
        self.labelled_order = [int(i) for i in batch.instance.unique().cpu().tolist()]
        for m in self.labelled_order[: self.limit]:
            self.kept[m] = (int(proposals.source_index[m]), batch.for_instance(m).to("cpu"))

    def write(self, folder: Path, label_ids, scores, class_list: ClassList, masks=None, gt_ids=None) -> List[Path]:
        """One sheet per kept proposal into ``folder`` (``proposal_<source id>.png``), with its predicted class and,
        given the labelled rows' ``masks`` ([M, N] bool) and the scene's ``gt_ids`` ([N]), its ground-truth class
        (:func:`caption_lines`)."""
        row_of = {m: r for r, m in enumerate(self.labelled_order)}
        gt = np.asarray(gt_ids) if gt_ids is not None else None
        out = []
        for m, (source, batch) in self.kept.items():
            r: Optional[int] = row_of.get(m)
            lines = []
            if r is not None and r < len(label_ids):
                mask = np.asarray(masks[r]) if masks is not None and gt is not None else None
                lines = caption_lines(int(label_ids[r]), float(scores[r]), class_list, mask, gt)
            out.append(save_contact_sheet(Path(folder) / f"proposal_{source:04d}.png", batch, m,
                                          f"{self.scene} proposal {source}", lines, tile=THUMB_TILE,
                                          max_cols=THUMB_COLS))
        return out


def keeper_for(limit: int, scene: str, scene_folder: Path, config: GridConfig, configs: Sequence[GridConfig],
               base: EvalConfig) -> Optional[Callable[[Proposals, PromptBatch], None]]:
    """A :class:`PromptKeeper` when ``config`` is the one that keeps the sheets (:func:`sheet_config` of
    ``configs``), it has none in the scene yet and ``limit`` > 0, else None."""
    keeper = sheet_config(configs, base)
    if limit <= 0 or keeper is None or keeper.id != config.id or sheets_of(Path(scene_folder) / config.id):
        return None
    return PromptKeeper(scene, limit)
