"""The benchmark's evaluation step: every pending configuration on a trained scene, as ``nvsmask3d eval`` does it.

The scene is loaded once per depth source and CLIP once per scene (``features.clip.build_encoder`` of the spec's
``ClipConfig``; its device, when unset, is the worker's). Each configuration writes results.json (what
``nvsmask3d eval`` writes, plus its id, configuration hash and checkpoint) last, after predictions.pt, so a result
that looks finished is finished. Prompt features are shared through the run's feature cache wherever its key allows
(``docs/method.md#evaluation-protocol``).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Optional

import torch
from rich.markup import escape

from nvsmask3d.benchmark.files import write_json, write_status
from nvsmask3d.benchmark.grid import GridConfig
from nvsmask3d.benchmark.provenance import machine_name
from nvsmask3d.benchmark.results import keep_truth, save_predictions
from nvsmask3d.benchmark.spec import COMMAND, BenchmarkSpec, config_hash, pending_configs, scene_dir, settings_digest
from nvsmask3d.benchmark.thumbnails import PROMPTS_DIR, keeper_for
from nvsmask3d.console import CONSOLE
from nvsmask3d.data.ownership import PREDICTIONS, mark_folder
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.export import export_predictions
from nvsmask3d.eval.labelling import evaluate_scene, score_results
from nvsmask3d.eval.report import results_report
from nvsmask3d.features.clip import build_encoder
from nvsmask3d.features.encoder import EncoderProtocol
from nvsmask3d.scene import TrainedScene, load_trained_scene


def evaluate_config(spec: BenchmarkSpec, scene: str, trained: TrainedScene, encoder: EncoderProtocol,
                    config: GridConfig, chash: str, run: Dict[str, Any]) -> Dict[str, Any]:
    """One configuration on one trained scene: results.json (as ``nvsmask3d eval`` writes it) and predictions.pt."""
    t0 = time.perf_counter()
    settings = config.settings(spec.settings)
    class_list = get_class_list(trained.metadata.defaults.class_list)
    out = scene_dir(spec, scene) / config.id
    # The report's "what CLIP saw": kept by the scene's first evaluation only (see benchmark.thumbnails).
    keeper = keeper_for(spec.report_prompts, scene, scene_dir(spec, scene), config, spec.configs, spec.settings)
    with torch.no_grad():
        result = evaluate_scene(trained, encoder, settings, class_list, on_prompts=keeper)
    if keeper is not None:
        keeper.write(out / PROMPTS_DIR, result.label_ids, result.scores, class_list, result.masks.cpu().numpy(),
                     result.gt_ids.cpu().numpy() if result.gt_ids is not None else None)
    scores = score_results([result], class_list)
    gt_path = trained.metadata.gt_path
    save_predictions(out / "predictions.pt", result, str(gt_path) if gt_path else None,
                     int(trained.scene.points.shape[0]))
    if spec.export_predictions:
        mark_folder(out / "predictions", PREDICTIONS, COMMAND)  # inside the benchmark's folder: ours, also if unmarked
        export_predictions(trained.metadata.defaults.export_format, out / "predictions", result.name, result.masks,
                           result.label_ids, result.scores)
    report = results_report([result], scores, settings, spec.clip, [run["config"]], encoder.random_weights)
    report.update({
        "total_time_s": time.perf_counter() - t0,
        "config_id": config.id,
        "config_hash": chash,
        "settings_digest": settings_digest(spec, scene, config),
        "train_hash": run["train_hash"],
        "checkpoint": run["checkpoint"],
        "machine": machine_name(trained.scene.points.device.type),  # the device it was evaluated on
    })
    write_json(out / "results.json", report)  # last: its config_hash marks the result done
    return report


def evaluate_scene_configs(spec: BenchmarkSpec, scene: str, run: Dict[str, Any], device_type: str) -> int:
    """Evaluate the scene's pending configurations (scene loaded once per depth source, one CLIP encoder); how many
    were evaluated."""
    pending = pending_configs(spec, scene)
    if not pending:
        return 0
    encoder = build_encoder(replace(spec.clip, device=spec.clip.device or device_type))
    by_depth: Dict[Optional[str], List[GridConfig]] = {}
    for c in pending:
        by_depth.setdefault(c.settings(spec.settings).depth_source, []).append(c)
    n_done = len(spec.configs) - len(pending)
    for depth_source, configs in by_depth.items():
        trained = load_trained_scene(Path(run["config"]), depth_source)
        keep_truth(scene_dir(spec, scene), trained.metadata.gt_path, trained.metadata.ignore_mask_path)
        for c in configs:
            write_status(spec.output, scene, stage="evaluating", config=c.id,
                         progress=f"{n_done + 1}/{len(spec.configs)}")
            CONSOLE.rule(f"{escape(scene)}: {escape(c.id)}")
            evaluate_config(spec, scene, trained, encoder, c, config_hash(spec, scene, c, run["checkpoint_stamp"]),
                            run)
            n_done += 1
        del trained
    return len(pending)
