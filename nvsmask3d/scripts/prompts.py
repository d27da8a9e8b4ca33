"""``nvsmask3d prompts``: the views and hard visual prompts of every proposal of a trained scene, as pictures."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import tyro
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.io import full_disk_reported
from nvsmask3d.data.ownership import PROMPTS, check_output_place, check_owned_folder, mark_folder, run_data_path
from nvsmask3d.scripts.checks import check_eval_settings, check_output_dir
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.ranges import check_options

# torch, the scene and the views are imported in main(): `nvsmask3d --help` must not import torch.


@dataclass
class Prompts:
    """Choose the views of every proposal, synthesise the interpolated ones and save what CLIP would be shown."""

    load_config: Path
    """A trained nvsmask3d run's config.yml."""
    save_prompts: Path = Path("prompts")
    """Folder for one PNG contact sheet per proposal (reference crops, interpolated renders, segmented Gaussians)."""
    settings: tyro.conf.OmitArgPrefixes[EvalConfig] = field(default_factory=EvalConfig)
    """The view and prompt options, as ``nvsmask3d eval`` takes them (--prompt, --n-interp, --top-k,
    --depth-threshold, --proposals, --drop-occluded-views, --min-mask-pixels, --no-batched; the labelling options,
    such as --fusion or --sam, do not change what is shown and are ignored here)."""
    proposals_path: Optional[Path] = None
    """Proposals file (default: the dataset's conventional place)."""
    max_proposals: Optional[int] = None
    """Only the first n proposals (quick looks)."""

    def main(self) -> None:
        import torch

        from nvsmask3d.nvs.contact_sheet import save_contact_sheets
        from nvsmask3d.nvs.views import build_view_prompts, select_views, views_config
        from nvsmask3d.scene import load_scene_proposals, load_trained_scene, read_run_config, run_settings

        check_options(self)  # --max-proposals and the settings' numbers: within their ranges
        check_eval_settings(self.settings)
        if self.proposals_path is not None and not self.proposals_path.is_file():
            raise UserInputError(f"--proposals-path {self.proposals_path}: not found; pass a proposals file")
        run = read_run_config(self.load_config)
        check_output_place(self.save_prompts, "--save-prompts", [run_data_path(run)])
        check_output_dir(self.save_prompts, "--save-prompts")
        check_owned_folder(self.save_prompts, PROMPTS, "nvsmask3d prompts", "--save-prompts")
        trained = load_trained_scene(self.load_config)
        proposals = load_scene_proposals(trained, self.settings.proposals, self.proposals_path,
                                         filters=run_settings(trained, self.settings).proposal_filter)
        if self.max_proposals is not None:
            proposals = proposals.subset(torch.arange(min(self.max_proposals, proposals.num_proposals)))
        config = views_config(run_settings(trained, self.settings))
        t0 = time.perf_counter()
        masks = proposals.masks.to(trained.scene.points.device)
        views = select_views(trained.scene, proposals.index, config)
        no_view = int((~views.has_views).sum())
        if no_view:
            CONSOLE.print(f"[yellow]{no_view} of {proposals.num_proposals} proposals have no view that sees them; skipped")
        batch = build_view_prompts(trained.scene, masks, views, trained.render, trained.load_image, config)
        elapsed = time.perf_counter() - t0
        titles = {m: f"{trained.name} proposal {int(proposals.source_index[m])}" for m in range(proposals.num_proposals)}
        with full_disk_reported(option="--save-prompts"):
            mark_folder(self.save_prompts, PROMPTS, "nvsmask3d prompts")
            paths = save_contact_sheets(self.save_prompts, batch.to("cpu"), titles=titles)
        CONSOLE.print(
            f"{len(batch)} prompts from {int(views.top_k.valid.sum())} reference and "
            f"{views.interpolated.poses.shape[0]} interpolated views ({batch.num_dropped} dropped for a too small "
            f"mask) in {elapsed:.1f} s; {len(paths)} contact sheets in {escape(str(self.save_prompts))}"
        )
