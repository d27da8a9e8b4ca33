"""``nvsmask3d demo``: make the demo scene when absent, train nvsmask3d on it and report held-out PSNR."""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Tuple

from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.io import atomic_write_bytes, full_disk_reported
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig

# torch, training, CLIP and the labelling are imported where used: `nvsmask3d --help` must not import torch.


@dataclass
class Demo:
    """Train nvsmask3d on the embedded demo scene and report PSNR on held-out frames."""

    data: Path = Path("data/demo")
    """Dataset root of the demo scene (OpenYOLO3D Replica layout); generated there when absent."""
    scene: str = "demo"
    """Scene name inside the root."""
    output_dir: Path = Path("outputs")
    """Where nerfstudio writes the run (config.yml, checkpoint)."""
    steps: Optional[int] = None
    """Training steps; default 3000 with a GPU, 500 on CPU."""
    rasterizer: Literal["auto", "gsplat", "torch"] = "auto"
    """Render backend (auto: gsplat when CUDA is available)."""
    width: Optional[int] = None
    """Frame width when the scene is generated; default 640 with a GPU, 160 on CPU (height is 3/4 of it)."""
    eval_interval: int = 8
    """Every n-th demo frame is held out of training and used for the PSNR."""
    seed: int = 0
    """Seed of the generated scene."""
    evaluate: bool = True
    """Label the demo's proposals with CLIP and print the AP table."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP of the labels (its pretrained weights must be cached, or ``--clip.checkpoint FILE``)."""
    offline_clip_model: str = "ViT-B-32"
    """When the CLIP weights cannot be loaded: this architecture with random weights, so the whole chain still
    runs (its AP measures the plumbing, not CLIP)."""

    def main(self) -> None:
        import torch

        from nvsmask3d.train_run import build_trainer_config, train

        cuda = torch.cuda.is_available() and self.rasterizer != "torch"
        scene_dir = self.data / self.scene
        t0 = time.perf_counter()
        if not scene_dir.exists():
            width = self.width or (640 if cuda else 160)
            CONSOLE.rule(f"Generating the demo scene ({width}x{width * 3 // 4}) in {escape(str(self.data))}")
            generate_demo_scene(
                DemoSceneConfig(output=self.data, scene=self.scene, width=width, height=width * 3 // 4, seed=self.seed)
            )
        else:
            CONSOLE.print(f"Using the existing demo scene {escape(str(scene_dir))}")
        t_scene = time.perf_counter() - t0
        steps = self.steps or (3000 if cuda else 500)
        CONSOLE.rule(f"Training nvsmask3d for {steps} steps on {'GPU (gsplat)' if cuda else 'CPU (torch rasterizer)'}")
        config = build_trainer_config(
            self.data,
            self.scene,
            self.output_dir,
            steps,
            rasterizer=self.rasterizer,
            device_type="cuda" if cuda else "cpu",
            eval_interval=self.eval_interval,
        )
        t1 = time.perf_counter()
        trainer = train(config)
        t_train = time.perf_counter() - t1
        pipeline = trainer.pipeline
        pipeline.eval()
        metrics = pipeline.get_average_eval_image_metrics()
        n_eval = len(pipeline.datamanager.eval_dataset)
        CONSOLE.rule("Demo results")
        CONSOLE.print(f"scene: {t_scene:.1f} s, training: {t_train:.1f} s ({steps} steps)")
        CONSOLE.print(f"PSNR on {n_eval} held-out frames: [bold]{metrics['psnr']:.2f} dB[/bold], SSIM {metrics['ssim']:.3f}")
        config_path = config.get_base_dir() / "config.yml"
        exports = results = None
        if self.evaluate:
            del trainer, pipeline
            clip, results = self._evaluate(config_path)
            exports = self._export(config_path, clip)
        self._print_outputs(results, exports)
        CONSOLE.print("Next:")
        config, data = escape(str(config_path)), escape(str(scene_dir))
        CONSOLE.print(f"  ns-viewer --load-config {config}")
        CONSOLE.print(f"  nvsmask3d eval --load-config {config}")
        CONSOLE.print(f"  nvsmask3d prompts --load-config {config} --save-prompts prompts/")
        CONSOLE.print(f"  nvsmask3d query --load-config {config} --text 'something to sit on' --output query.ply")
        CONSOLE.print(f"  ns-train nvsmask3d --data {data}     # the same scene through nerfstudio's CLI")

    def _export(self, config_path: Path, clip: ClipConfig) -> Path:
        """``nvsmask3d export`` of the demo run into ``<run>/exports`` (the labels the evaluation just cached)."""
        from nvsmask3d.scripts.export_labels import Export

        CONSOLE.rule("Coloured exports of the demo scene")
        out = config_path.parent / "exports"
        Export(load_config=[config_path], output=out, clip=clip).main()
        return out / self.scene

    @staticmethod
    def _print_outputs(results: Optional[Path], exports: Optional[Path]) -> None:
        """The demo's last word: where its results are (one place, so every output is listed together)."""
        if results is not None:
            CONSOLE.print(f"Report (AP, AP per class, labels per instance, settings, timings): {escape(str(results))}",
                          soft_wrap=True, highlight=False)
        if exports is not None:
            CONSOLE.print(f"Coloured PLYs (instances, classes), legend and splat: {escape(str(exports))} "
                          "(docs/export.md says how to open them)", soft_wrap=True, highlight=False)

    def _evaluate(self, config_path: Path) -> Tuple[ClipConfig, Path]:
        """Label and score the demo run; returns the CLIP it used (the offline fallback's when the weights are
        missing), whose cached labels the export then reads, and where results.json went."""
        import torch

        from nvsmask3d.eval.ap import print_ap_table
        from nvsmask3d.eval.label_cache import store_labels
        from nvsmask3d.eval.labelling import evaluate_scene, score_results
        from nvsmask3d.eval.report import results_report
        from nvsmask3d.features.clip import build_encoder
        from nvsmask3d.scene import load_trained_scene

        CONSOLE.rule("Open-vocabulary labels and AP on the demo scene")
        clip = self.clip
        try:
            encoder = build_encoder(clip)
        except UserInputError as err:
            CONSOLE.print(f"[yellow]{escape(str(err))}[/yellow]", soft_wrap=True, highlight=False)
            CONSOLE.print(
                f"[bold yellow]Using {escape(self.offline_clip_model)} with RANDOM weights instead: the AP below measures the "
                "plumbing (views, prompts, fusion, matching), not CLIP."
            )
            # Seeded random weights (ClipConfig.seed): the same model every run, so the demo's AP is reproducible.
            clip = dataclasses.replace(self.clip, model=self.offline_clip_model, pretrained=None, checkpoint=None)
            encoder = build_encoder(clip)
        trained = load_trained_scene(config_path)
        classes = get_class_list(trained.metadata.defaults.class_list)  # the demo is a Replica-layout scene
        with torch.no_grad():
            config = EvalConfig()  # the paper's protocol
            result = evaluate_scene(trained, encoder, config, classes)
        store_labels(trained, config, clip, result, classes)  # for the export that follows
        scores = score_results([result], classes)
        title = "Demo scene AP (%)" + (" - random-weight CLIP: plumbing only" if encoder.random_weights else "")
        print_ap_table(scores, CONSOLE, title=title, show_scenes=False)
        out = config_path.parent / "results.json"
        # the layout nvsmask3d eval writes (eval/report.py), so one reader serves both
        report = results_report([result], scores, config, clip, [str(config_path)], encoder.random_weights,
                                class_list=classes)
        with full_disk_reported(option="--output-dir"):
            atomic_write_bytes(out, json.dumps(report, indent=2, default=str).encode())
        CONSOLE.print(f"{result.label_ids.numel()} of {result.num_proposals} proposals labelled")
        return clip, out
