"""``nvsmask3d ap``: score saved predictions with the ScanNet benchmark protocol."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional, Tuple

from rich.markup import escape

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.io import atomic_write_bytes, full_disk_reported
from nvsmask3d.scripts.checks import check_output_file


@dataclass
class AP:
    """Score predictions in the ScanNet benchmark (or ScanNet++ submission) format against ground truth.

    The AP covers exactly the scenes of the prediction folder, each of which needs its ground truth. A ground-truth
    scene without a prediction file is an error naming it (the AP would otherwise count it as all missed, or cover
    fewer scenes than the folder holds): pass --scenes to score only some scenes of a ground-truth folder, or write
    an empty <scene>.txt for a scene that has no predictions. Every file read, linked ones included, must lie
    inside the folder it was found in (a folder named here may itself be a link). The ``ap`` subcommand's --help
    shows the field docstrings (its description is set in cli.py), so --scenes repeats the rule."""

    pred_path: Path
    """Folder of ``<scene>.txt`` prediction files (ScanNet per-point masks or ScanNet++ RLE JSON), or one file."""
    gt_path: Path
    """Folder of ``<scene>.txt`` ground-truth files (label_id * 1000 + instance per point), or one file."""
    scenes: Optional[Tuple[str, ...]] = None
    """Score these scenes alone (each needs a ground-truth and a prediction file). Default: the scenes of
    --pred-path, which must be those of --gt-path: a ground-truth scene without a prediction file is an error
    naming it, never silently counted as all missed (write an empty <scene>.txt to score a scene with no
    predictions)."""
    classes: Literal["replica", "scannetpp", "scannet", "scannet20", "scannet200"] = "replica"
    """Class list: Replica (48), ScanNet++ (84 instance classes of the top-100), ScanNet (scannet or scannet20: 18),
    ScanNet200 (198, with AP over its head / common / tail classes)."""
    ignore_path: Optional[Path] = None
    """ScanNet++ only: vertices the evaluation ignores (a mask file, a folder of them, or the ScanNet++ root)."""
    output: Optional[Path] = None
    """Write the results as JSON here, as fractions: "scene_mean" (the mean of the per-scene APs, as the paper
    reports) and "pooled" (the numbers pooled over scenes, the benchmark server's), AP / AP50 / AP25 at the top
    level repeating the one "headline" names; "per_scene" and "per_class" (pooled) beside them
    (docs/evaluation.md)."""
    headline: Optional[Literal["scene-mean", "pooled"]] = None
    """Which AP leads the table and the top level: 'scene-mean' or 'pooled' (default: that of the dataset whose
    class list --classes names: pooled for ScanNet and ScanNet200, the scene mean for Replica and ScanNet++)."""

    def main(self) -> None:
        from nvsmask3d.eval.ap import jsonable, print_ap_table
        from nvsmask3d.eval.score_files import coverage_warnings, score_paths

        if self.output is not None:
            check_output_file(self.output, "--output")
        from nvsmask3d.datasets.registry import class_list_headline

        headline = self.headline or class_list_headline(self.classes)
        results, coverage = score_paths(
            self.pred_path, self.gt_path, self.classes, ignore_paths=self.ignore_path, scenes=self.scenes,
            headline=headline,
        )
        print_ap_table(results, CONSOLE)
        for line in coverage_warnings(coverage, self.classes):
            CONSOLE.print(f"[bold yellow]warning: {escape(line)}[/bold yellow]", soft_wrap=True, highlight=False)
        if self.output is not None:
            with full_disk_reported(option="--output"):
                atomic_write_bytes(self.output, json.dumps({**jsonable(results), "coverage": coverage},
                                                           indent=2).encode())
            CONSOLE.print(f"Results written to {escape(str(self.output))}")
