"""``nvsmask3d run``: one scene from its data folder to labelled instances in one command: train (``ns-train
nvsmask3d``), label (``nvsmask3d eval``) and export (``nvsmask3d export``), each stage the command's own code, with
one progress display across the stages and, at the end, the files written."""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, Iterator, List, Literal, Optional, Tuple

import tyro
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.scripts.checks import check_eval_settings
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.protocols import train_steps

# torch, nerfstudio, CLIP and the labelling are imported in main(): `nvsmask3d --help` must not import torch.
if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

    from nvsmask3d.datasets.profile import DatasetProfile

CAPTURE = "capture"
"""The dataset a folder holding ``transforms.json`` is taken for when ``--dataparser`` is not given."""


@dataclass
class RunScene:
    """Train nvsmask3d on one scene, label its proposals with CLIP and export them (``ns-train nvsmask3d``,
    ``nvsmask3d eval`` and ``nvsmask3d export`` in one command). Everything goes into the run folder
    OUTPUT_DIR/<scene>/nvsmask3d/<timestamp>/."""

    data: Path
    """The scene's folder: a capture as ns-process-data writes it (transforms.json), or one scene of a dataset in
    its layout (<dataset root>/<scene>, e.g. data/replica/room0)."""
    dataparser: Optional[str] = None
    """The scene's dataset (replica, scannet, scannet200, scannetpp, capture, or a dataset plugin's); default:
    capture when DATA holds transforms.json."""
    output_dir: Path = Path("outputs")
    """Where the run folder is made, as ns-train's --output-dir."""
    steps: Optional[int] = None
    """Training steps (default: the protocol's; the paper's 10k)."""
    rasterizer: Literal["auto", "gsplat", "torch"] = "auto"
    """Render backend (auto: gsplat when CUDA is available)."""
    train_arg: tyro.conf.UseAppendAction[List[str]] = field(default_factory=list)
    """A further ns-train option as KEY=VALUE (repeatable), e.g.
    pipeline.datamanager.dataparser.downscale-factor=2 or pipeline.datamanager.dataparser.proposals-path=mask3d.pt."""
    settings: tyro.conf.OmitArgPrefixes[EvalConfig] = field(default_factory=EvalConfig)
    """Labelling settings (as nvsmask3d eval; --vocabulary for your own class names)."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP model and weights (``--clip.checkpoint FILE`` for local weights on offline machines)."""

    def main(self) -> Path:
        """Train, label and export; returns the run folder."""
        import torch

        from nvsmask3d.features.clip import check_clip_config
        from nvsmask3d.scene import read_run_config
        from nvsmask3d.train_run import train

        check_eval_settings(self.settings)  # ranges, vocabulary, SAM weights: before anything is trained
        check_clip_config(self.clip)  # missing weights or offline: one line now, not after training
        steps, source = train_steps(self.settings.protocol, self.steps)
        config = self._trainer_config(steps, "cuda" if torch.cuda.is_available() else "cpu")
        scene = config.experiment_name
        CONSOLE.print(f"{escape(scene)}: training {steps} steps ({source}), then labelling and export", highlight=False)
        t0 = time.perf_counter()
        with _stages(steps) as (progress, tasks):
            def on_step(step: int) -> None:
                progress.update(tasks[0], completed=step + 1)

            train(config, on_step=on_step)
            progress.update(tasks[0], completed=steps)
            run = config.get_base_dir()
            config_path = run / "config.yml"
            read_run_config(config_path)  # what the later stages read, as they read it
            progress.start_task(tasks[1])
            results = self._label(config_path, run)
            progress.update(tasks[1], completed=1)
            progress.start_task(tasks[2])
            exports = self._export(config_path, run)
            progress.update(tasks[2], completed=1)
        self._print_files(run, results, exports, time.perf_counter() - t0)
        return run

    # ---------------------------------------------------------------------------------------------------------
    def _profile(self) -> Tuple[DatasetProfile, Path, str]:
        """(the dataset profile, the scene folder, the scene name) of ``--data`` (and ``--dataparser``)."""
        from nvsmask3d.datasets.registry import get_profile

        data = Path(self.data)
        if not data.is_dir():
            raise UserInputError(f"--data {data}: no such folder; pass the scene's folder")
        name = self.dataparser
        if name is None:
            if not (data / "transforms.json").is_file():
                raise UserInputError(f"--data {data}: holds no transforms.json (a capture); pass --dataparser with "
                                     "the scene's dataset (e.g. --dataparser replica for data/replica/room0)")
            name = CAPTURE
        profile = get_profile(name)
        # The scene folder itself is the dataparser's --data (every nvsmask3d dataparser takes a scene folder
        # there), so the run reads, and the output checks protect, that folder, not its parent.
        folder = data.resolve()
        profile.resolve_scene_dir(folder, folder.name)  # a folder that is no scene of the dataset: one line
        return profile, folder, folder.name

    def _trainer_config(self, steps: int, device_type: str) -> Any:
        """``ns-train nvsmask3d``'s config for the scene: the method's defaults (its resolution schedule included)
        with ``--steps``, the dataset's dataparser, no viewer, one checkpoint at the end, every frame trained on
        (the labels see all views)."""
        from nvsmask3d.benchmark.training import apply_train_args
        from nvsmask3d.train_run import build_trainer_config

        profile, folder, scene = self._profile()
        config = build_trainer_config(
            folder, scene, self.output_dir, steps, rasterizer=self.rasterizer, device_type=device_type,
            experiment_name=scene, dataparser=profile.dataparser_config(folder, scene, Path(self.output_dir) / scene),
            full_resolution=False,
        )
        config.logging.local_writer.enable = False  # the progress display shows the steps
        if self.train_arg:
            config = apply_train_args(config, self.train_arg)
        return config

    def _label(self, config_path: Path, run: Path) -> Path:
        """``nvsmask3d eval`` of the run: results.json and the labels CSV in the run folder, the predictions and the
        per-proposal features (for ``nvsmask3d query --features``) beside them."""
        from nvsmask3d.scripts.eval import Eval

        CONSOLE.rule("Labelling")
        output = run / "results.json"
        Eval(load_config=[config_path], settings=self.settings, clip=self.clip, output=output,
             export_predictions=run / "predictions", export_features=run / "features").main()
        return output

    def _export(self, config_path: Path, run: Path) -> Path:
        """``nvsmask3d export`` of the run into ``<run>/exports`` (the labels the labelling cached)."""
        from nvsmask3d.scripts.export_labels import Export

        CONSOLE.rule("Export")
        return Export(load_config=[config_path], output=run / "exports", settings=self.settings, clip=self.clip).main()[0]

    @staticmethod
    def _print_files(run: Path, results: Path, exports: Path, seconds: float) -> None:
        """The command's last word: every file it wrote, by stage, one path a line (whole, never folded)."""
        CONSOLE.rule(f"Done in {seconds:.0f} s: files written")
        for stage, paths in written_files(run, results, exports).items():
            CONSOLE.print(f"[bold]{stage}[/bold]", highlight=False)
            for path in paths:
                CONSOLE.print(f"  {escape(str(path))}", soft_wrap=True, highlight=False)
        config = escape(str(run / "config.yml"))
        CONSOLE.print("Next:", highlight=False)
        CONSOLE.print(f"  ns-viewer --load-config {config}", soft_wrap=True, highlight=False)
        CONSOLE.print(f"  nvsmask3d query --load-config {config} --text 'something to sit on'", soft_wrap=True,
                      highlight=False)


def written_files(run: Path, results: Path, exports: Path) -> Dict[str, List[Path]]:
    """The files ``nvsmask3d run`` wrote into ``run``, by stage (training, labels, export); folders of many files
    (the predictions) by their folder, marker files left out."""
    labels = [p for name in (results.name, f"{results.stem}_*", "predictions", "features")
              for p in sorted(results.parent.glob(name))]
    return {
        "training": [run / "config.yml", *sorted((run / "nerfstudio_models").glob("*.ckpt"))],
        "labels": list(dict.fromkeys(labels)),
        "export": sorted(p for p in Path(exports).iterdir() if p.is_file() and not p.name.startswith(".")),
    }


@contextmanager
def _stages(steps: int) -> Iterator[Tuple[Progress, List[TaskID]]]:
    """One progress display of the three stages (training in steps, then labelling and export), kept on screen
    when done; on a console that is no terminal (a log), nothing is drawn."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), console=CONSOLE, disable=not CONSOLE.is_terminal)
    with progress:
        tasks = [progress.add_task("1/3 training", total=steps),
                 progress.add_task("2/3 labelling", total=1, start=False),
                 progress.add_task("3/3 export", total=1, start=False)]
        yield progress, tasks

