"""The benchmark's per-scene work: train once (or reuse the finished run), then evaluate every configuration.

Everything a scene produces lives under the benchmark folder ``DIR``::

    DIR/benchmark.json                              the specification (scenes, configurations, options)
    DIR/scenes/<scene>/status.json                  stage, times, error line and log of the scene
    DIR/scenes/<scene>/train/<scene>/nvsmask3d/<train-hash>/   the nerfstudio run (config.yml, checkpoints,
                                                    the prompt-feature cache nvsmask3d_cache/, train_done.json)
    DIR/scenes/<scene>/<config-id>/results.json     what ``nvsmask3d eval`` writes, plus config_id / config_hash
    DIR/scenes/<scene>/<config-id>/predictions.pt   the labelled proposals (for the pooled tables)
    DIR/logs/<scene>/worker.log                     the worker's output for the scene

Resumable by construction: every file is written atomically, a configuration counts as done only when its
results.json carries the configuration hash of the current settings (evaluation settings, CLIP weights, the trained
checkpoint), a run counts as trained only when train_done.json exists, and an interrupted training resumes from
its latest checkpoint. Prompt features are shared between configurations through the feature cache beside the
run (``docs/method.md#evaluation-protocol``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Literal, Optional, Sequence

from nvsmask3d.benchmark.grid import GridConfig, TableRow, settings_hash
from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.io import atomic_open
from nvsmask3d.eval.labelling import EvalConfig

SPEC_FILE = "benchmark.json"
STAGES = ("queued", "training", "evaluating", "done", "failed")
"""The stages a scene's status goes through."""
FORMAT_VERSION = 1


@dataclass
class TrainOptions:
    """How every scene is trained (nerfstudio's Trainer with the nvsmask3d method)."""

    steps: int = 10000
    """Training steps per scene (the paper: 10k)."""
    device: Optional[Literal["cuda", "cpu"]] = None
    """Where training and evaluation run; None: cuda when the worker sees a GPU, else cpu."""
    rasterizer: Literal["auto", "gsplat", "torch"] = "auto"
    """Render backend (auto: gsplat on CUDA, the torch reference on CPU)."""
    save_every: int = 2000
    """Checkpoint every this many steps, so a preempted or requeued job resumes its training."""
    train_args: List[str] = field(default_factory=list)
    """Further nerfstudio trainer options, KEY=VALUE as on ns-train's command line without the dashes
    (e.g. pipeline.datamanager.camera-res-scale-factor=0.5); a bare KEY is a flag."""


@dataclass
class ClipOptions:
    """The CLIP model every configuration uses (the options of ``nvsmask3d eval``)."""

    model: str = "ViT-L-14-336"
    """open_clip model name."""
    pretrained: Optional[str] = "openai"
    """open_clip pretrained tag (None with no checkpoint: random weights)."""
    checkpoint: Optional[Path] = None
    """A local weights file for the model instead of the pretrained tag (offline machines)."""
    model_config: Optional[Path] = None
    """An open_clip architecture JSON to register under its file stem before loading (a custom model)."""


@dataclass
class BenchmarkSpec:
    """What a benchmark run does: pickled into every job and saved as ``DIR/benchmark.json``."""

    output: Path
    """The benchmark folder DIR."""
    dataset: Literal["replica", "scannetpp"]
    """Which dataset (selects the dataparser and the class list)."""
    data: Path
    """Dataset root."""
    scenes: List[str]
    """Scene names, in table order."""
    configs: List[GridConfig]
    """The evaluation configurations."""
    settings: EvalConfig
    """Evaluation settings every configuration starts from."""
    clip: ClipOptions
    """CLIP model of every configuration."""
    train: TrainOptions
    """Training of every scene."""
    export_predictions: bool = False
    """Also write each configuration's labels in the ScanNet benchmark format (ScanNet++: its RLE format)."""

    def to_json(self) -> Dict[str, Any]:
        d = asdict(self)
        d["version"] = FORMAT_VERSION
        return json.loads(json.dumps(d, default=str))

    @classmethod
    def from_json(cls, d: Dict[str, Any]) -> "BenchmarkSpec":
        configs = [GridConfig(c["id"], c["overrides"], [TableRow(r["table"], tuple(tuple(x) for x in r["cells"]))
                                                        for r in c["rows"]]) for c in d["configs"]]
        settings = EvalConfig(**{k: (Path(v) if k == "sam_checkpoint" and v else v) for k, v in d["settings"].items()})
        clip = ClipOptions(**{k: (Path(v) if k in ("checkpoint", "model_config") and v else v)
                              for k, v in d["clip"].items()})
        return cls(Path(d["output"]), d["dataset"], Path(d["data"]), list(d["scenes"]), configs, settings, clip,
                   TrainOptions(**d["train"]), bool(d.get("export_predictions", False)))

    def save(self) -> None:
        self.output.mkdir(parents=True, exist_ok=True)
        write_json(self.output / SPEC_FILE, self.to_json())

    @classmethod
    def load(cls, folder: Path) -> "BenchmarkSpec":
        path = Path(folder) / SPEC_FILE
        if not path.is_file():
            raise UserInputError(
                f"{folder}: no {SPEC_FILE} here (not a benchmark folder written by nvsmask3d benchmark)"
            )
        return cls.from_json(json.loads(path.read_text()))


# ------------------------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------------------------


def write_json(path: Path, data: Any) -> None:
    """JSON written atomically (readers never see half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as f:
        f.write(json.dumps(data, indent=2, default=str).encode())


def read_json(path: Path) -> Optional[Dict[str, Any]]:
    """The JSON at ``path``, or None when it is absent or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def scene_dir(spec: BenchmarkSpec, scene: str) -> Path:
    return spec.output / "scenes" / scene


def log_dir(output: Path, scene: str) -> Path:
    """``DIR/logs/<scene>/``: the worker's log and, on SLURM, links to the job's own logs."""
    return Path(output) / "logs" / scene


def worker_log(output: Path, scene: str) -> Path:
    return log_dir(output, scene) / "worker.log"


def status_path(output: Path, scene: str) -> Path:
    return Path(output) / "scenes" / scene / "status.json"


def read_status(output: Path, scene: str) -> Dict[str, Any]:
    """The scene's status (``{"stage": "queued"}`` when it has none yet)."""
    return read_json(status_path(output, scene)) or {"stage": "queued"}


def write_status(output: Path, scene: str, **fields_: Any) -> Dict[str, Any]:
    """Update the scene's status file with ``fields_`` (and the time of the update)."""
    status = read_status(output, scene)
    status.update(fields_, updated=time.time())
    write_json(status_path(output, scene), status)
    return status


def results_path(spec: BenchmarkSpec, scene: str, config_id: str) -> Path:
    return scene_dir(spec, scene) / config_id / "results.json"


def last_error_line(path: Path, max_bytes: int = 65536) -> Optional[str]:
    """The most telling error line of a log's end: the scheduler's verdict (slurmstepd's ``*** JOB ... CANCELLED``,
    an out-of-memory kill), else the last Python exception or error line, else the last non-empty line; None when
    the log is empty or absent."""
    import re

    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - max_bytes))
            lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return None
    if not lines:
        return None
    verdict = re.compile(r"\*\*\* (JOB|STEP) .*\*\*\*|oom[-_ ]kill|OUT_OF_MEMORY|Out of memory", re.IGNORECASE)
    error = re.compile(r"^([A-Za-z_][\w.]*(Error|Exception|Interrupt)\b|.*\b(error|ERROR|Killed|TIMEOUT)\b)")
    for pattern in (verdict, error):
        for line in reversed(lines):
            if pattern.search(line):
                return line
    return lines[-1]


# ------------------------------------------------------------------------------------------------------------------
# Hashes: what decides a run and a result
# ------------------------------------------------------------------------------------------------------------------


def _stamp(path: Optional[Path]) -> Optional[List[Any]]:
    if path is None:
        return None
    p = Path(path)
    return [str(p.resolve()), p.stat().st_mtime_ns, p.stat().st_size] if p.exists() else [str(p), None, None]


def scene_folder(spec: BenchmarkSpec, scene: str) -> Path:
    """The scene's data folder in the dataset root."""
    if spec.dataset == "scannetpp":
        from nvsmask3d.data.scannetpp import resolve_scene_dir

        return resolve_scene_dir(spec.data, scene)[0]
    from nvsmask3d.data.replica import resolve_scene_dir

    return resolve_scene_dir(spec.data, scene)


def data_fingerprint(folder: Path) -> str:
    """Digest of the names, sizes and modification times of every file of a scene folder (repaired or replaced
    data makes a new run)."""
    h = hashlib.sha256()
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            p = Path(root) / name
            st = p.stat()
            h.update(f"{p.relative_to(folder)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def train_hash(spec: BenchmarkSpec, scene: str) -> str:
    """Digest of everything that decides a scene's training (the run folder's name): the scene's files, steps,
    device, rasterizer and trainer options."""
    t = spec.train
    payload = {"dataset": spec.dataset, "data": str(Path(spec.data).resolve()), "scene": scene, "steps": t.steps,
               "device": t.device, "rasterizer": t.rasterizer, "train_args": list(t.train_args),
               "files": data_fingerprint(scene_folder(spec, scene))}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:12]


def run_dir(spec: BenchmarkSpec, scene: str) -> Path:
    """The nerfstudio run folder of a scene (output_dir / experiment / method / timestamp)."""
    return scene_dir(spec, scene) / "train" / scene / "nvsmask3d" / train_hash(spec, scene)


def finished_run(spec: BenchmarkSpec, scene: str) -> Optional[Dict[str, Any]]:
    """The train_done.json of the scene's finished run, or None when it has not finished."""
    done = read_json(run_dir(spec, scene) / "train_done.json")
    if done is None or done.get("train_hash") != train_hash(spec, scene):
        return None
    if not (run_dir(spec, scene) / "config.yml").is_file() or not Path(done.get("checkpoint", "")).is_file():
        return None
    return done


def config_hash(spec: BenchmarkSpec, scene: str, config: GridConfig, checkpoint: Optional[Sequence]) -> str:
    """Digest of what decides one (scene, configuration) result: the full evaluation settings, the CLIP model and
    weights, and the trained checkpoint."""
    c = spec.clip
    clip = {"model": c.model, "pretrained": c.pretrained, "checkpoint": _stamp(c.checkpoint),
            "model_config": _stamp(c.model_config)}
    return settings_hash(config.settings(spec.settings), {"clip": clip, "checkpoint": checkpoint, "scene": scene,
                                                          "dataset": spec.dataset, "version": FORMAT_VERSION})


def pending_configs(spec: BenchmarkSpec, scene: str) -> List[GridConfig]:
    """The configurations of a scene without an up-to-date result (all of them while the scene is untrained)."""
    done = finished_run(spec, scene)
    if done is None:
        return list(spec.configs)
    out = []
    for c in spec.configs:
        r = read_json(results_path(spec, scene, c.id))
        if r is None or r.get("config_hash") != config_hash(spec, scene, c, done["checkpoint_stamp"]):
            out.append(c)
    return out


# ------------------------------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------------------------------


def trainer_config(spec: BenchmarkSpec, scene: str, device_type: str):
    """The scene's nerfstudio TrainerConfig: the nvsmask3d method, the dataset's dataparser, the options."""
    from nvsmask3d.scripts.train_utils import build_trainer_config

    t = spec.train
    config = build_trainer_config(
        spec.data, scene, scene_dir(spec, scene) / "train", t.steps, rasterizer=t.rasterizer,
        device_type=device_type, eval_interval=0, experiment_name=scene, timestamp=train_hash(spec, scene),
    )
    if spec.dataset == "replica":
        config.pipeline.datamanager.dataparser.points_dir = scene_dir(spec, scene) / "cache"
    if spec.dataset == "scannetpp":
        from nvsmask3d.data.scannetpp import ScanNetppDataParserConfig

        config.pipeline.datamanager.dataparser = ScanNetppDataParserConfig(
            data=Path(spec.data), sequence=scene, depth_cache_dir=scene_dir(spec, scene) / "cache"
        )
    config.steps_per_save = max(1, min(t.save_every, t.steps))
    config.save_only_latest_checkpoint = True
    if t.train_args:
        config = apply_train_args(config, t.train_args)
    return config


def train_args_to_cli(train_args: Sequence[str]) -> List[str]:
    """``KEY=VALUE`` / ``KEY`` → nerfstudio's ``--KEY VALUE`` / ``--KEY``."""
    argv: List[str] = []
    for arg in train_args:
        key, eq, value = arg.partition("=")
        key = key.strip().lstrip("-")
        if not key:
            raise UserInputError(f"--train-arg {arg!r}: expected KEY=VALUE (e.g. pipeline.model.sh-degree=2)")
        argv.append(f"--{key}")
        if eq:
            argv.extend(value.split(" ") if value else [""])
    return argv


def apply_train_args(config, train_args: Sequence[str]):
    """``config`` with nerfstudio trainer options applied, parsed by tyro as ``ns-train`` parses them."""
    import tyro

    argv = train_args_to_cli(train_args)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            return tyro.cli(type(config), default=config, args=argv)
    except SystemExit:
        raise UserInputError(f"--train-arg {' '.join(train_args)}: not valid nerfstudio trainer options "
                             f"(see ns-train nvsmask3d --help)") from None


def _latest_checkpoint(ckpt_dir: Path) -> Optional[Path]:
    ckpts = sorted(ckpt_dir.glob("step-*.ckpt")) if ckpt_dir.is_dir() else []
    return ckpts[-1] if ckpts else None


def _usable_checkpoint(ckpt_dir: Path) -> Optional[Path]:
    """The latest checkpoint that loads; a torn one (a job killed while saving) is removed."""
    import torch

    while True:
        ckpt = _latest_checkpoint(ckpt_dir)
        if ckpt is None:
            return None
        try:
            torch.load(ckpt, map_location="cpu", weights_only=False)
            return ckpt
        except Exception as exc:  # torn or corrupt file
            CONSOLE.print(f"[yellow]{ckpt}: unreadable ({type(exc).__name__}); removed, training resumes earlier")
            ckpt.unlink()


def train_scene(spec: BenchmarkSpec, scene: str, device_type: str) -> Dict[str, Any]:
    """Train the scene (resuming from the run's latest checkpoint) unless it has finished; its train_done.json."""
    from nvsmask3d.scripts.train_utils import train

    done = finished_run(spec, scene)
    if done is not None:
        CONSOLE.print(f"{scene}: reusing the finished run {run_dir(spec, scene)}")
        return done
    config = trainer_config(spec, scene, device_type)
    base = config.get_base_dir()
    ckpt_dir = base / config.relative_model_dir
    ckpt = _usable_checkpoint(ckpt_dir)
    t0 = time.perf_counter()
    if ckpt is not None:
        step = int(ckpt.stem.split("-")[1])
        remaining = spec.train.steps - 1 - step
        CONSOLE.print(f"{scene}: resuming training from {ckpt.name} ({remaining} of {spec.train.steps} steps left)")
        config.load_dir = ckpt_dir
        config.max_num_iterations = remaining
    if ckpt is None or config.max_num_iterations > 0:
        train(config)
    ckpt = _latest_checkpoint(ckpt_dir)
    if ckpt is None:
        raise RuntimeError(f"{scene}: training ended without a checkpoint in {ckpt_dir}")
    done = {"train_hash": train_hash(spec, scene), "config": str(base / "config.yml"), "checkpoint": str(ckpt),
            "checkpoint_stamp": _stamp(ckpt), "steps": spec.train.steps, "train_s": time.perf_counter() - t0}
    write_json(base / "train_done.json", done)
    return done


# ------------------------------------------------------------------------------------------------------------------
# Evaluation
# ------------------------------------------------------------------------------------------------------------------


def build_encoder(clip: ClipOptions, device_type: str):
    """The CLIP encoder of the benchmark's options (a custom architecture registered first)."""
    from nvsmask3d.features.clip import ClipConfig, ClipEncoder

    if clip.model_config is not None:
        import open_clip

        path = Path(clip.model_config)
        if not path.is_file():
            raise UserInputError(f"--clip-model-config {path}: not found")
        open_clip.add_model_config(path)
    return ClipEncoder(ClipConfig(model=clip.model, pretrained=clip.pretrained, checkpoint=clip.checkpoint,
                                  device=device_type))


def save_predictions(path: Path, result, gt_path: Optional[str], num_points: int) -> None:
    """A scene's labelled proposals (sparse point indices per mask), atomically."""
    import torch

    masks = result.masks.bool()
    counts = masks.sum(dim=1)
    indices = masks.nonzero()[:, 1].to(torch.int32)
    payload = {"name": result.name, "dataset": result.dataset, "num_points": int(num_points),
               "indices": indices, "offsets": torch.cat([counts.new_zeros(1), counts.cumsum(0)]),
               "label_ids": result.label_ids.cpu(), "scores": result.scores.cpu(),
               "gt_path": gt_path, "ignore_path": result.ignore_path}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as f:
        torch.save(payload, f)


def load_predictions(path: Path):
    """A :class:`~nvsmask3d.eval.labelling.SceneResult` of a saved predictions.pt (with its ground truth)."""
    import torch

    from nvsmask3d.data.benchmark_io import read_ids
    from nvsmask3d.eval.labelling import SceneResult

    p = torch.load(path, map_location="cpu", weights_only=False)
    n, offsets = p["num_points"], p["offsets"]
    masks = torch.zeros(len(offsets) - 1, n, dtype=torch.bool)
    for i in range(len(offsets) - 1):
        masks[i, p["indices"][offsets[i]:offsets[i + 1]].long()] = True
    gt = torch.from_numpy(read_ids(p["gt_path"], n)) if p["gt_path"] else None
    return SceneResult(name=p["name"], dataset=p["dataset"], masks=masks, label_ids=p["label_ids"],
                       scores=p["scores"], num_proposals=int(len(offsets) - 1), dropped_no_view=0, gt_ids=gt,
                       ignore_path=p["ignore_path"])


def evaluate_config(spec: BenchmarkSpec, scene: str, trained, encoder, config: GridConfig, chash: str,
                    run: Dict[str, Any]) -> Dict[str, Any]:
    """One configuration on one trained scene: results.json (as ``nvsmask3d eval`` writes it) and predictions.pt."""
    import torch

    from nvsmask3d.eval.ap import jsonable
    from nvsmask3d.eval.classes import get_class_list
    from nvsmask3d.eval.labelling import evaluate_scene, score_results

    t0 = time.perf_counter()
    settings = config.settings(spec.settings)
    class_list = get_class_list(trained.dataset)
    with torch.no_grad():
        result = evaluate_scene(trained, encoder, settings, class_list)
    scores = score_results([result], class_list)
    out = scene_dir(spec, scene) / config.id
    gt_path = trained.metadata.get("gt_path")
    save_predictions(out / "predictions.pt", result, str(gt_path) if gt_path else None,
                     int(trained.scene.points.shape[0]))
    if spec.export_predictions:
        from nvsmask3d.eval.export import export_scannet_predictions, export_scannetpp_predictions

        export = export_scannetpp_predictions if class_list.name == "scannetpp" else export_scannet_predictions
        export(out / "predictions", result.name, result.masks, result.label_ids, result.scores)
    report = {
        "results": jsonable(scores) if scores is not None else None,
        "scenes": {result.name: {"proposals": result.num_proposals, "labelled": int(result.label_ids.numel()),
                                 "dropped_no_view": result.dropped_no_view, "cached_features": result.cached_features,
                                 "timings_s": result.timings}},
        "config": {**asdict(settings), "clip_model": spec.clip.model, "clip_pretrained": spec.clip.pretrained,
                   "clip_checkpoint": str(spec.clip.checkpoint) if spec.clip.checkpoint else None,
                   "scenes": [run["config"]]},
        "total_time_s": time.perf_counter() - t0,
        "config_id": config.id,
        "config_hash": chash,
        "checkpoint": run["checkpoint"],
    }
    if getattr(encoder, "random_weights", False):
        report["warning"] = "CLIP has random weights: the numbers measure the plumbing, not CLIP"
    write_json(out / "results.json", report)  # last: its config_hash marks the result done
    return report


def evaluate_scene_configs(spec: BenchmarkSpec, scene: str, run: Dict[str, Any], device_type: str) -> int:
    """Evaluate the scene's pending configurations (scene loaded once per depth source, one CLIP encoder)."""
    from nvsmask3d.scene import load_trained_scene

    pending = pending_configs(spec, scene)
    if not pending:
        return 0
    encoder = build_encoder(spec.clip, device_type)
    by_depth: Dict[Optional[str], List[GridConfig]] = {}
    for c in pending:
        by_depth.setdefault(c.settings(spec.settings).depth_source, []).append(c)
    n_done = len(spec.configs) - len(pending)
    for depth_source, configs in by_depth.items():
        trained = load_trained_scene(Path(run["config"]), depth_source)
        for c in configs:
            write_status(spec.output, scene, stage="evaluating", config=c.id,
                         progress=f"{n_done + 1}/{len(spec.configs)}")
            CONSOLE.rule(f"{scene}: {c.id}")
            evaluate_config(spec, scene, trained, encoder, c, config_hash(spec, scene, c, run["checkpoint_stamp"]),
                            run)
            n_done += 1
        del trained
    return len(pending)


# ------------------------------------------------------------------------------------------------------------------
# One scene, end to end
# ------------------------------------------------------------------------------------------------------------------


@contextlib.contextmanager
def redirect_output(path: Path) -> Iterator[None]:
    """Send this process's stdout and stderr (file descriptors 1 and 2, so native output too) to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for f in (fd, *saved):
            os.close(f)


def resolve_device(requested: Optional[str]) -> str:
    import torch

    if requested == "cuda" and not torch.cuda.is_available():
        raise UserInputError("--device cuda, but this worker sees no GPU (CUDA_VISIBLE_DEVICES="
                             f"{os.environ.get('CUDA_VISIBLE_DEVICES', '')!r})")
    return requested or ("cuda" if torch.cuda.is_available() else "cpu")


def run_scene(spec: BenchmarkSpec, scene: str, job_id: Optional[str] = None) -> Dict[str, Any]:
    """Train and evaluate one scene; never raises for the scene's own failures (they go to its status)."""
    log = worker_log(spec.output, scene)
    started = time.time()
    write_status(spec.output, scene, stage="training", config=None, progress=None, error=None, log=str(log),
                 job_id=job_id, host=os.uname().nodename, started=started, train_s=None, eval_s=None)
    with redirect_output(log):
        CONSOLE.rule(f"{scene} (job {job_id or 'local'}, {time.strftime('%Y-%m-%d %H:%M:%S')})")
        try:
            device_type = resolve_device(spec.train.device)
            t0 = time.time()
            run = train_scene(spec, scene, device_type)
            train_s = time.time() - t0
            write_status(spec.output, scene, stage="evaluating", train_s=train_s)
            t1 = time.time()
            n = evaluate_scene_configs(spec, scene, run, device_type)
            CONSOLE.print(f"{scene}: done ({n} configuration(s) evaluated)")
            return write_status(spec.output, scene, stage="done", config=None, progress=None, note=None,
                                eval_s=time.time() - t1, finished=time.time())
        except (Exception, KeyboardInterrupt) as exc:
            traceback.print_exc()
            line = f"{type(exc).__name__}: {' '.join(str(exc).split())}".strip()
            CONSOLE.print(f"[bold red]{scene} failed: {line}")
            status = write_status(spec.output, scene, stage="failed", error=line, finished=time.time())
            if isinstance(exc, KeyboardInterrupt):
                raise
            return status


def claim(claims: Path, scene: str) -> bool:
    """Atomically claim a scene for this worker (one worker per scene and launch)."""
    claims.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(claims / scene, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    os.write(fd, f"{os.getpid()} {os.uname().nodename}\n".encode())
    os.close(fd)
    return True


try:
    from submitit.helpers import Checkpointable as _Checkpointable
except ImportError:  # submitit is a dependency; this keeps `import nvsmask3d.benchmark.jobs` working without it
    _Checkpointable = object


class SceneWorker(_Checkpointable):
    """The submitit job: run scenes one after another (local workers claim them from a shared list).

    submitit calls :meth:`checkpoint` when SLURM preempts the job or its time runs out: it resubmits the same work,
    which resumes where the files allow (training from the latest checkpoint, finished configurations skipped,
    prompt features from the cache).
    """

    def __init__(self, spec: BenchmarkSpec, raise_on_failure: bool = False, parent_pid: Optional[int] = None) -> None:
        self.spec = spec
        self.raise_on_failure = raise_on_failure
        self.parent_pid = parent_pid
        """Local workers: the launching command's pid; the worker stops (as on Ctrl-C) when that process is gone."""

    def __call__(self, scenes: Sequence[str], claims: Optional[str] = None) -> Dict[str, str]:
        job_id = _job_id()
        if self.parent_pid is not None:
            _stop_with(self.parent_pid)
        stages: Dict[str, str] = {}
        for scene in scenes:
            if claims is not None and not claim(Path(claims), scene):
                continue
            stages[scene] = run_scene(self.spec, scene, job_id)["stage"]
        failed = [s for s, st in stages.items() if st == "failed"]
        if failed and self.raise_on_failure:
            errors = "; ".join(f"{s}: {read_status(self.spec.output, s).get('error')}" for s in failed)
            raise RuntimeError(f"scene(s) failed: {errors}")
        return stages

    def checkpoint(self, *args: Any, **kwargs: Any):
        from submitit.helpers import DelayedSubmission

        for scene in (args[0] if args else kwargs.get("scenes", [])):
            if read_status(self.spec.output, scene).get("stage") in ("training", "evaluating"):
                write_status(self.spec.output, scene, stage="queued", note="requeued")
        return DelayedSubmission(self, *args, **kwargs)


def _stop_with(pid: int, poll_s: float = 2.0) -> None:
    """Interrupt this process (KeyboardInterrupt in the main thread) once process ``pid`` has ended."""
    import _thread
    import threading

    def watch() -> None:
        while True:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                _thread.interrupt_main()
                return
            except PermissionError:  # exists, owned by someone else
                pass
            time.sleep(poll_s)

    threading.Thread(target=watch, name="stop-with-parent", daemon=True).start()


def _job_id() -> Optional[str]:
    try:
        import submitit

        return submitit.JobEnvironment().job_id
    except Exception:  # not inside a submitit job
        return None
