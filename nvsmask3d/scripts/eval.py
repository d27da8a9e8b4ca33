"""``nvsmask3d eval``: label the proposals of trained scenes and score them (AP, AP50, AP25)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, List, Optional

import tyro
from rich.markup import escape

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.io import atomic_write_bytes, full_disk_reported, write_each
from nvsmask3d.data.ownership import FEATURES, PROMPTS, check_output_place, check_owned_folder, run_data_path
from nvsmask3d.data.scene_metadata import ExportFormat
from nvsmask3d.data.vocabulary import labelling_classes
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.scripts.checks import (
    check_eval_inputs,
    check_features_scene_name,
    check_loaded_scene,
    check_output_dir,
    check_scenes,
)
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.protocols import filled

# torch, CLIP, the scene and the labelling are imported in main(): `nvsmask3d --help` must not import torch.
if TYPE_CHECKING:
    from nvsmask3d.eval.labelling import SceneResult


@dataclass
class Eval:
    """Open-vocabulary labels for every proposal of one or more trained nvsmask3d scenes, and their AP."""

    load_config: List[Path]
    """config.yml of each trained scene (several: pooled and per-scene AP)."""
    settings: tyro.conf.OmitArgPrefixes[EvalConfig] = field(default_factory=EvalConfig)
    """Evaluation settings (the paper's ablations)."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP model and weights (``--clip.checkpoint FILE`` for local weights on offline machines)."""
    output: Path = Path("results.json")
    """Where results.json is written: under "results", "scene_mean" (the mean of the per-scene APs, as the paper
    reports Replica and ScanNet++) and "pooled" (all scenes in one precision-recall curve, ScanNet's benchmark, as
    OpenMask3D reports ScanNet200), AP / AP50 / AP25 at the top level repeating the one "headline" names (the
    dataset's, or --headline), "per_scene" and "per_class" (pooled) beside them; then the configuration (every
    protocol option) and the timings per stage (docs/evaluation.md)."""
    export_predictions: Optional[Path] = None
    """Also write the labelled proposals in the ScanNet benchmark format (ScanNet++: its RLE submission format),
    with the confidence of --confidence (the paper: 1.0; without AP: the softmax) and in proposal order, so the
    files score as here."""
    export_features: Optional[Path] = None
    """Also write, per scene, DIR/<scene>_features.npy ([P, D] float32: the fused CLIP feature of every proposal,
    in proposal order) and DIR/<scene>_features.json (the proposal ids, which rows have a feature, points and views
    per proposal, the CLIP and the settings that made them), for nvsmask3d query --features."""
    save_prompts: Optional[Path] = None
    """Also write one contact sheet per proposal of exactly the prompts this evaluation gives CLIP, into
    DIR/<scene>/proposal_<id>.png. The feature cache holds features, not images, so with --save-prompts the
    prompts are recomputed (the cache is not read, and is rewritten)."""

    def main(self) -> None:
        import torch

        from nvsmask3d.eval.ap import print_ap_table
        from nvsmask3d.eval.label_cache import store_labels
        from nvsmask3d.eval.labelling import evaluate_scene, score_results
        from nvsmask3d.eval.labels_table import by_score, label_rows, labels_csv_path, print_labels_table
        from nvsmask3d.eval.report import results_report, settings_line
        from nvsmask3d.features.clip import build_encoder, check_clip_config, check_clip_texts
        from nvsmask3d.scene import load_trained_scene

        configs = check_eval_inputs(self)  # every option range (check_eval_settings), configs, outputs
        self._check_output_places(configs)
        t_start = time.perf_counter()
        check_clip_config(self.clip)  # missing weights or offline: one line at once, before any scene work
        export = self.export_predictions is not None
        # Every scene is checked (names, export names, ground truth, one dataset) before the first is labelled;
        # the scenes are then loaded one at a time, so only one is in memory.
        checked = check_scenes(configs, self.load_config, export)
        if self.export_features is not None:
            for scene in checked:
                check_features_scene_name(scene.name, scene.where)
        defaults = checked[0].defaults  # one dataset: check_scenes refused a mix
        # --vocabulary (or the dataset's list); scored only where the ground truth can score every name
        class_list, no_ap = labelling_classes(self.settings.vocabulary, get_class_list(defaults.class_list),
                                              all(c.has_ground_truth for c in checked))
        # the texts CLIP will read: a template too long with the longest class name is one line before any labelling
        check_clip_texts(self.clip, class_list.eval_names, filled(self.settings).template)
        encoder = build_encoder(self.clip)
        results = []
        for config_path, scene in zip(self.load_config, checked):
            CONSOLE.rule(escape(str(config_path)))
            trained = load_trained_scene(config_path, self.settings.depth_source)
            check_loaded_scene(trained, scene, checked, export)
            if self.export_features is not None:
                check_features_scene_name(trained.name, scene.where)
            with torch.no_grad(), full_disk_reported(option="--save-prompts"):  # the only writes in there
                results.append(evaluate_scene(trained, encoder, self.settings, class_list, self.save_prompts))
            store_labels(trained, self.settings, self.clip, results[-1], class_list)  # for export and the viewer
            del trained
        scores = score_results(results, class_list) if no_ap is None else None
        report = results_report(results, scores, self.settings, self.clip, self.load_config, encoder.random_weights,
                                str(self.save_prompts) if self.save_prompts else None, class_list)
        if "warning" in report:
            CONSOLE.print(f"[bold yellow]{report['warning']}")
        line = settings_line(results)
        if line:
            CONSOLE.print(escape(line), highlight=False)
        rows = by_score([row for r in results for row in label_rows(r, class_list.id_to_name)])
        csv_path = labels_csv_path(self.output)
        if scores is not None:
            print_ap_table(scores, CONSOLE)
        else:
            print_labels_table(rows, CONSOLE, csv_path)
            CONSOLE.print(f"[yellow]No AP computed: {escape(str(no_ap))}; the labels and scores go to {escape(str(self.output))}"
                          f" and {escape(str(csv_path))}", soft_wrap=True)
        # The exports and results.json are written independently: a full disk at one still writes the others.
        writes = [("--output", lambda: self._write_labels(report, csv_path, rows)),
                  ("--output", lambda: self._write_report(report, t_start))]
        if self.export_features is not None:
            writes.insert(0, ("--export-features", lambda: self._export_features(results, encoder)))
        if self.export_predictions is not None:
            writes.insert(0, ("--export-predictions", lambda: self._export(results, defaults.export_format)))
        write_each(writes)

    def _check_output_places(self, configs: List) -> None:
        """No output among the runs' data or runs, and no folder written into that nvsmask3d did not write
        (data/ownership.py)."""
        from nvsmask3d.eval.export import check_predictions_folder
        from nvsmask3d.eval.labels_table import labels_csv_path

        data = [run_data_path(c) for c in configs]
        check_output_place(self.output, "--output", data, is_file=True)
        check_output_place(labels_csv_path(self.output), "--output", data, is_file=True)
        if self.export_features is not None:
            check_output_place(self.export_features, "--export-features", data)
            check_owned_folder(self.export_features, FEATURES, "nvsmask3d eval --export-features", "--export-features")
            check_output_dir(self.export_features, "--export-features")
        if self.export_predictions is not None:
            check_output_place(self.export_predictions, "--export-predictions", data)
            check_predictions_folder(self.export_predictions)
        if self.save_prompts is not None:
            check_output_place(self.save_prompts, "--save-prompts", data)
            check_owned_folder(self.save_prompts, PROMPTS, "nvsmask3d eval --save-prompts", "--save-prompts")

    def _export(self, results: List[SceneResult], export_format: ExportFormat) -> None:
        from nvsmask3d.eval.export import export_predictions

        for r in results:
            export_predictions(export_format, self.export_predictions, r.name, r.masks, r.label_ids, r.scores)
        CONSOLE.print(f"Predictions written to {escape(str(self.export_predictions))}")

    def _export_features(self, results: List[SceneResult], encoder) -> None:
        from nvsmask3d.eval.labelling import export_scene_features

        for r in results:
            export_scene_features(self.export_features, r, self.clip, encoder)
        CONSOLE.print(f"Proposal features written to {escape(str(self.export_features))}")

    def _write_labels(self, report: dict, path: Path, rows: list) -> None:
        from nvsmask3d.eval.labels_table import write_labels_csv

        write_labels_csv(path, rows)
        report["labels_csv"] = str(path)
        CONSOLE.print(f"Labels written to {escape(str(path))}")

    def _write_report(self, report: dict, t_start: float) -> None:
        report["total_time_s"] = time.perf_counter() - t_start
        atomic_write_bytes(self.output, json.dumps(report, indent=2, default=str).encode())
        CONSOLE.print(f"Results written to {escape(str(self.output))}")
