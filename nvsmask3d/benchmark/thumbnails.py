"""What CLIP saw, for the report: the contact sheets of a few proposals per scene (docs/method.md#prompts).

The first configuration evaluated on a scene keeps the prompt images of its first ``limit`` proposals that have
prompts (those are the ones that get a label) while its prompts are built, and once the scene is labelled writes one
small contact sheet per proposal, with the predicted class, into ``DIR/scenes/<scene>/<config-id>/prompts/``. Later
configurations (and reruns) leave a scene that has sheets alone, so the feature cache they share is read as
before: only the first evaluation of a scene, which computes its features anyway, builds them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

from nvsmask3d.data.classes import ClassList
from nvsmask3d.data.proposals import Proposals
from nvsmask3d.nvs.contact_sheet import save_contact_sheet
from nvsmask3d.nvs.prompts import PromptBatch

PROMPTS_DIR = "prompts"
"""The sheets' folder inside a configuration's result folder."""
THUMB_TILE = 64
"""Tile side (pixels) of the sheets the report embeds: small, the report stays a few hundred KB."""
THUMB_COLS = 8
"""Tiles per row of those sheets."""


def sheets_of(config_folder: Path) -> List[Path]:
    """The contact sheets kept in a configuration's result folder, by proposal id."""
    return sorted((Path(config_folder) / PROMPTS_DIR).glob("proposal_*.png"))


def scene_has_sheets(scene_folder: Path, config_ids: List[str]) -> bool:
    """Whether any configuration of the scene already kept its sheets."""
    return any(sheets_of(Path(scene_folder) / cid) for cid in config_ids)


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

    def write(self, folder: Path, label_ids, scores, class_list: ClassList) -> List[Path]:
        """One sheet per kept proposal into ``folder`` (``proposal_<source id>.png``), with its predicted class."""
        names = class_list.id_to_name
        row_of = {m: r for r, m in enumerate(self.labelled_order)}
        out = []
        for m, (source, batch) in self.kept.items():
            r: Optional[int] = row_of.get(m)
            lines = []
            if r is not None and r < len(label_ids):
                lines.append(f"predicted: {names.get(int(label_ids[r]), str(int(label_ids[r])))} "
                             f"({float(scores[r]):.2f})")
            out.append(save_contact_sheet(Path(folder) / f"proposal_{source:04d}.png", batch, m,
                                          f"{self.scene} proposal {source}", lines, tile=THUMB_TILE,
                                          max_cols=THUMB_COLS))
        return out


def keeper_for(limit: int, scene: str, scene_folder: Path, config_ids: List[str]
               ) -> Optional[Callable[[Proposals, PromptBatch], None]]:
    """A :class:`PromptKeeper` when the scene has no sheets yet and ``limit`` > 0, else None."""
    if limit <= 0 or scene_has_sheets(scene_folder, config_ids):
        return None
    return PromptKeeper(scene, limit)
