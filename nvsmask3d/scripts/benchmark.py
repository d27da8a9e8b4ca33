"""``nvsmask3d benchmark``: a dataset root to the paper's tables, on this machine or on a SLURM cluster.

Per scene: train nvsmask3d once (or reuse the finished run), then evaluate every configuration of ``--configs``;
then pool the results into ``DIR/tables.md``, ``tables.csv``, ``summary.json``, ``ablation.png`` and the page
``report.html``. A rerun does only what is missing or out of date. See ``nvsmask3d.benchmark`` for the pieces and
``docs/method.md#evaluation-protocol`` for the numbers.
"""

from __future__ import annotations

import signal
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, List, Literal, Optional

import tyro
from rich.markup import escape

from nvsmask3d.benchmark.launcher_registry import launcher_choices, launcher_entry, launcher_help
from nvsmask3d.console import CONSOLE, UserInputError, print_warning
from nvsmask3d.datasets.registry import DEFAULT_DATASET, get_profile
from nvsmask3d.scripts.checks import check_eval_settings
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.local import LocalOptions
from nvsmask3d.settings.protocols import train_steps
from nvsmask3d.settings.ranges import check_options
from nvsmask3d.settings.slurm import SlurmOptions

# The nvsmask3d.benchmark modules (they import torch) are imported in the methods that use them: `nvsmask3d --help`
# must not import torch.
if TYPE_CHECKING:
    from nvsmask3d.benchmark import launchers
    from nvsmask3d.benchmark.spec import BenchmarkSpec

#: ``--launcher``: a name of the launcher registry, whose names and summaries are its choices and help (checked in
#: :meth:`Benchmark.spec`, so a launcher registered after this module loaded is taken too).
LauncherName = Annotated[str, tyro.conf.arg(metavar=launcher_choices(), help=launcher_help())]


@dataclass
class Benchmark:
    """Train and evaluate nvsmask3d on every scene of a dataset over a grid of evaluation settings; write the tables."""

    data: Optional[Path] = None
    """Dataset root, as the dataset's dataparser takes it (docs/datasets.md)."""
    dataset: str = DEFAULT_DATASET
    """The dataset: a registered profile's name (its dataparser, class list and the paper's defaults; the built-in
    ones are in docs/datasets.md, plugins add theirs with nvsmask3d.datasets.registry.register_profile)."""
    scenes: Optional[List[str]] = None
    """Scenes to run; default: the dataset's benchmark scenes (Replica: the paper's 8; ScanNet++: the root's
    splits/nvs_sem_val.txt) when the root has them, otherwise every scene found."""
    output: Path = Path("benchmark")
    """The benchmark folder DIR (scenes/, logs/, tables.md, tables.csv, summary.json, ablation.png, report.html)."""
    configs: List[str] = field(default_factory=list)
    """Evaluation configurations: KEY=V1,V2 grids (e.g. prompt=crop,segmented-gaussian n_interp=0,1,2,3), presets
    table1, table1-3d, table2, table3, and + between grids; none: the evaluation options as given."""
    settings: tyro.conf.OmitArgPrefixes[EvalConfig] = field(default_factory=EvalConfig)
    """Evaluation options every configuration starts from (as nvsmask3d eval takes them)."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP model and weights of every configuration, as nvsmask3d eval takes them (--clip.checkpoint FILE for
    local weights on offline machines and clusters; --clip.model-config JSON for a custom architecture).
    --clip.device unset: each worker's device."""
    export_predictions: bool = False
    """Also write every configuration's labels in the ScanNet benchmark format (ScanNet++: its RLE format)."""
    report_prompts: int = 4
    """Proposals per scene whose prompt images (what CLIP saw) DIR/report.html shows, as small contact sheets of
    the first configuration with interpolated views (N_interp > 0; else the first), with the predicted and the
    ground-truth class; 0: none. That configuration computes its prompts rather than reading the feature cache."""
    steps: Optional[int] = None
    """Training steps per scene (default: the protocol's; paper: 10k; authors: 20k, as their released config)."""
    device: Optional[Literal["cuda", "cpu"]] = None
    """Training and evaluation device; None: cuda when a worker sees a GPU, else cpu."""
    rasterizer: Literal["auto", "gsplat", "torch"] = "auto"
    """Render backend (auto: gsplat on CUDA)."""
    save_every: int = 2000
    """Training checkpoint interval in steps (a preempted job resumes from the latest)."""
    train_arg: tyro.conf.UseAppendAction[List[str]] = field(default_factory=list)
    """A nerfstudio trainer option, KEY=VALUE (repeatable), e.g. pipeline.datamanager.camera-res-scale-factor=0.5."""
    launcher: LauncherName = "local"
    local: tyro.conf.OmitArgPrefixes[LocalOptions] = field(default_factory=LocalOptions)
    """Options of the local launcher (--launcher local)."""
    slurm: tyro.conf.UseAppendAction[SlurmOptions] = field(default_factory=SlurmOptions)
    """Resources of every SLURM job (--launcher slurm), e.g. --slurm.partition gpu --slurm.extra account=mylab."""
    wait: bool = True
    """Wait for the jobs with the live table, then write the tables (--no-wait: return after submitting; later run
    nvsmask3d benchmark --collect DIR)."""
    collect: Optional[Path] = None
    """Only gather the results of the benchmark folder DIR into its tables (what finished so far)."""
    live: bool = True
    """Show the live rich table while waiting (else one status line per change)."""

    # --------------------------------------------------------------------------------------------------------------
    def main(self) -> None:
        if self.collect is not None:
            self._collect(Path(self.collect))
            return
        spec = self.spec()
        self._run(spec)

    def spec(self) -> BenchmarkSpec:
        """The BenchmarkSpec of these options (validated: a one-line error for every user mistake)."""
        from nvsmask3d.benchmark.grid import describe, parse_configs, validate_configs
        from nvsmask3d.benchmark.provenance import launch_record
        from nvsmask3d.benchmark.spec import BenchmarkSpec, TrainOptions, check_benchmark_folder
        from nvsmask3d.benchmark.training import train_args_to_cli

        if self.data is None:
            raise UserInputError("--data ROOT is needed (or --collect DIR to only gather a benchmark's results)")
        if not Path(self.data).is_dir():
            raise UserInputError(f"--data {self.data}: not a folder")
        check_benchmark_folder(self.output, self.data)  # only a folder of ours is written into
        dataset = get_profile(self.dataset).name
        launcher_entry(self.launcher)  # a registered launcher
        check_options(self)  # --steps, --save-every, --workers, --slurm.*, the settings' and CLIP's numbers
        for name in ("checkpoint", "model_config"):
            path = getattr(self.clip, name)
            if path is not None and not Path(path).expanduser().is_file():
                raise UserInputError(f"--clip.{name.replace('_', '-')} {path}: not found")
        check_eval_settings(self.settings)  # the ranges nvsmask3d eval checks, in the one place they are checked
        if self.settings.vocabulary is not None:  # accepted with the shared options, but never silently ignored
            raise UserInputError("--vocabulary: the benchmark scores each dataset's own class list (its tables are "
                                 "the paper's); label scenes with your own words with nvsmask3d eval --vocabulary")
        configs = parse_configs(self.configs)
        validate_configs(configs, self.settings)
        train_args_to_cli(self.train_arg)
        scenes = self.resolve_scenes()
        CONSOLE.print(f"{len(scenes)} scene(s): {escape(', '.join(scenes))}")
        CONSOLE.print(f"{len(configs)} configuration(s):\n{escape(describe(configs))}", highlight=False)
        return BenchmarkSpec(
            output=Path(self.output).resolve(), dataset=dataset, data=Path(self.data).resolve(), scenes=scenes,
            configs=configs, settings=self.settings,
            clip=self._clip_with_absolute_paths(),
            train=TrainOptions(self.train_steps(), self.device, self.rasterizer, self.save_every, list(self.train_arg)),
            export_predictions=self.export_predictions, report_prompts=self.report_prompts,
            provenance=launch_record(Path(self.output)),
        )

    def train_steps(self) -> int:
        """``--steps``, else the protocol's training steps, else the paper's 10k; printed once with its source."""
        steps, source = train_steps(self.settings.protocol, self.steps)
        CONSOLE.print(f"training: {steps} steps per scene ({source})", highlight=False)
        return steps

    def _clip_with_absolute_paths(self) -> ClipConfig:
        """The CLIP config with its files as absolute paths (the workers may start in another folder or node)."""
        paths = {name: Path(p).expanduser().resolve() for name in ("checkpoint", "model_config", "cache_dir")
                 if (p := getattr(self.clip, name)) is not None}
        return replace(self.clip, **paths)

    def resolve_scenes(self) -> List[str]:
        """The scenes to run (see --scenes), each checked to be present in the dataset root."""
        profile = get_profile(self.dataset)
        root = Path(self.data)
        found = profile.list_scenes(root)
        if self.scenes:
            scenes = list(dict.fromkeys(self.scenes))
        else:
            scenes = profile.default_scenes(root, found) or found
        if not scenes:
            raise UserInputError(f"--data {root}: no {self.dataset} scene found")
        absent = [s for s in scenes if s not in found]
        if absent:
            # a split file names hundreds of scenes: the line lists the first few of each
            raise UserInputError(f"--data {root}: no scene {_first(absent)} (found: {_first(found) or 'none'})")
        return scenes

    # --------------------------------------------------------------------------------------------------------------
    def _run(self, spec: BenchmarkSpec) -> None:
        from nvsmask3d.benchmark.files import read_status, write_status
        from nvsmask3d.benchmark.processes import running_worker
        from nvsmask3d.benchmark.spec import pending_configs

        spec.save()
        pending, running = [], {}
        for scene in spec.scenes:
            todo = pending_configs(spec, scene)
            worker = running_worker(spec.output, scene) if todo else None
            if worker is not None:  # another benchmark command's worker has it; a stale one is redone
                running[scene] = worker
            elif todo:
                pending.append(scene)
                write_status(spec.output, scene, stage="queued", config=None, progress=None, error=None,
                             note=f"{len(todo)} configuration(s) to do", job_id=None, started=None,
                             train_s=None, eval_s=None)
            elif read_status(spec.output, scene).get("stage") != "done":
                write_status(spec.output, scene, stage="done", error=None, note="up to date")
        done = [s for s in spec.scenes if s not in pending and s not in running]
        if done:
            CONSOLE.print(f"Up to date, skipped: {escape(', '.join(done))}")
        if running:
            CONSOLE.print("Still running, skipped: " + escape(", ".join(f"{s} ({w})" for s, w in running.items())))
        if pending:
            CONSOLE.print(f"To run: {escape(', '.join(pending))}")
            self._launch_and_watch(spec, pending)
            if not self.wait:
                return
        self._report(spec)

    def _launch_and_watch(self, spec: BenchmarkSpec, pending: List[str]) -> None:
        """Start the workers and, unless --no-wait, show the live table until they end. Ctrl-C at any point (jobs
        submitted or not) is one line and exit status 130; local workers are stopped first."""
        from nvsmask3d.benchmark.live import watch

        launched: List[launchers.LaunchedJob] = []
        launcher = self._launcher()
        try:
            launcher.launch(spec, pending, into=launched, wait=self.wait)
            if not self.wait:
                CONSOLE.print(f"Submitted. Gather the tables later with: nvsmask3d benchmark --collect {escape(str(spec.output))}")
                return
            watch(spec.output, spec.scenes, launched, live=self.live)
        except KeyboardInterrupt:
            self._interrupted(spec, launcher, launched)

    def _launcher(self) -> launchers.Launcher:
        """The launcher of --launcher, from its registry entry, with the options of its group here (--slurm.*, the
        local --workers; a launcher without a group here: its options' defaults)."""
        entry = launcher_entry(self.launcher)
        options = getattr(self, entry.name, None)
        return entry.build(options if isinstance(options, entry.options) else None)

    def _interrupted(self, spec: BenchmarkSpec, launcher: launchers.Launcher, launched: List) -> None:
        """The one line of a Ctrl-C (further Ctrl-Cs while the local workers stop are ignored); exit status 130."""

        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if launcher.scheduled and launched:
            print_warning(f"Interrupted: the SLURM jobs keep running; later run "
                          f"nvsmask3d benchmark --collect {spec.output}")
        else:
            launcher.stop(launched)
            CONSOLE.print("[yellow]Interrupted: local workers stopped; a rerun resumes where they were")
        raise SystemExit(130) from None

    def _report(self, spec: BenchmarkSpec) -> None:
        from nvsmask3d.benchmark.report_files import write_report

        summary = write_report(spec)
        CONSOLE.print((spec.output / "tables.md").read_text(), highlight=False, markup=False)
        for scene, m in summary["missing"].items():
            line = f"{m['stage']}: {m.get('error') or 'no result yet'}" + (f" (log: {m['log']})" if m.get("log") else "")
            CONSOLE.print(f"[bold red]{escape(scene)}[/bold red] {escape(line)}", highlight=False, soft_wrap=True)

    def _collect(self, folder: Path) -> None:
        """Gather the folder's results (whether it was copied or moved: only this folder is read and written; the
        dataset stays where benchmark.json names it)."""
        from nvsmask3d.benchmark.launcher_registry import job_of
        from nvsmask3d.benchmark.launchers import job_finished, scheduler_state
        from nvsmask3d.benchmark.live import reconcile, status_table
        from nvsmask3d.benchmark.spec import BenchmarkSpec

        spec = BenchmarkSpec.load(folder)
        for scene in spec.scenes:
            job = job_of(spec.output, scene, spec.recorded_output)
            if job is not None:
                reconcile(spec.output, scene, job_finished(job), scheduler_state(job),
                          str(job.launcher.log_path(job.job, "stderr")))
        CONSOLE.print(status_table(spec.output, spec.scenes))
        self._report(spec)  # from the benchmark folder alone: the dataset need not be here


def _first(names: List[str], limit: int = 10) -> str:
    """Comma-separated names, the first ``limit`` and a count of the rest (a split file lists hundreds)."""
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more
