"""What a benchmark run does (:class:`BenchmarkSpec`), and the hashes that decide what is already done.

Everything a scene produces lives under the benchmark folder ``DIR``::

    DIR/benchmark.json                              the specification (scenes, configurations, options)
    DIR/scenes/<scene>/status.json                  stage, times, error line and log of the scene
    DIR/scenes/<scene>/train/<scene>/nvsmask3d/<train-hash>/   the nerfstudio run (config.yml, checkpoints,
                                                    the prompt-feature cache nvsmask3d_cache/, train_done.json)
    DIR/scenes/<scene>/<config-id>/results.json     what ``nvsmask3d eval`` writes, plus config_id / config_hash
    DIR/scenes/<scene>/<config-id>/predictions.pt   the labelled proposals (for the pooled tables)
    DIR/logs/<scene>/worker.log                     the worker's output for the scene

Resumable by construction: a run counts as trained only when its train_done.json carries the train hash (the
scene's files and the training options), and a configuration counts as done only when its results.json carries the
configuration hash of the current settings (evaluation settings, the CLIP model and weights, the trained
checkpoint). Prompt features are shared between configurations through the feature cache beside the run
(``docs/method.md#evaluation-protocol``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Sequence, Type, TypeVar

from nvsmask3d.benchmark.files import in_folder, read_json, write_json
from nvsmask3d.benchmark.grid import GridConfig, TableRow, settings_hash
from nvsmask3d.console import UserInputError
from nvsmask3d.data.ownership import BENCHMARK, check_output_place, check_owned_folder, mark_folder, owner_kind
from nvsmask3d.datasets.registry import get_profile
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.identity import clip_identity, digest
from nvsmask3d.settings.run import resolve_run_settings

SPEC_FILE = "benchmark.json"
FORMAT_VERSION = 1
COMMAND = "nvsmask3d benchmark"
"""What writes a benchmark folder (its marker, ``.nvsmask3d-owner.json``, names it)."""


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
class BenchmarkSpec:
    """What a benchmark run does: pickled into every job and saved as ``DIR/benchmark.json``."""

    output: Path
    """The benchmark folder DIR."""
    dataset: str
    """The dataset profile's name (selects the dataparser, the class list and the paper's defaults)."""
    data: Path
    """Dataset root."""
    scenes: List[str]
    """Scene names, in table order."""
    configs: List[GridConfig]
    """The evaluation configurations."""
    settings: EvalConfig
    """Evaluation settings every configuration starts from."""
    clip: ClipConfig
    """CLIP model of every configuration (its device None: the worker's device)."""
    train: TrainOptions
    """Training of every scene."""
    export_predictions: bool = False
    """Also write each configuration's labels in the ScanNet benchmark format (ScanNet++: its RLE format)."""
    report_prompts: int = 4
    """Proposals per scene whose prompt images (what CLIP saw) the report shows as small contact sheets; 0: none."""
    provenance: Dict[str, Any] = field(default_factory=dict, compare=False)
    """What launched the benchmark (``nvsmask3d.benchmark.provenance.launch_record``: command line, nvsmask3d
    version, git commit); empty in folders of versions that recorded none."""
    recorded_output: Optional[Path] = field(default=None, compare=False, repr=False)
    """Where an earlier version recorded the folder (an absolute ``output`` in benchmark.json): absolute paths
    under it are read under :attr:`output` (the folder may have been copied or moved). Not saved."""

    def to_json(self) -> Dict[str, Any]:
        """The JSON of benchmark.json: ``output`` is ``"."`` (the folder holding the file), so the folder can be
        copied or moved; the dataset and CLIP files (outside it) stay absolute."""
        d = asdict(self)
        d.pop("recorded_output")
        d["output"] = "."
        d["version"] = FORMAT_VERSION
        return json.loads(json.dumps(d, default=str))

    @classmethod
    def from_json(cls, d: Dict[str, Any], folder: Path) -> "BenchmarkSpec":
        """The spec of benchmark.json's JSON ``d``, found in ``folder`` (its output, whatever ``d`` recorded)."""
        configs = [GridConfig(c["id"], c["overrides"], [TableRow(r["table"], tuple(tuple(x) for x in r["cells"]))
                                                        for r in c["rows"]]) for c in d["configs"]]
        output = Path(folder).resolve()
        recorded = Path(d.get("output") or ".")
        return cls(output, d["dataset"], Path(d["data"]), list(d["scenes"]), configs,
                   dataclass_from_json(EvalConfig, d["settings"]), dataclass_from_json(ClipConfig, d["clip"]),
                   dataclass_from_json(TrainOptions, d["train"]), bool(d.get("export_predictions", False)),
                   report_prompts=int(d.get("report_prompts", 4)),
                   provenance=dict(d["provenance"]) if isinstance(d.get("provenance"), dict) else {},
                   recorded_output=recorded if recorded.is_absolute() and recorded != output else None)

    def save(self) -> None:
        mark_folder(self.output, BENCHMARK, COMMAND)  # ours: see check_benchmark_folder
        write_json(self.output / SPEC_FILE, self.to_json())

    @classmethod
    def load(cls, folder: Path) -> "BenchmarkSpec":
        path = Path(folder) / SPEC_FILE
        if not path.is_file():
            raise UserInputError(
                f"{folder}: no {SPEC_FILE} here (not a benchmark folder written by nvsmask3d benchmark)"
            )
        try:
            return cls.from_json(json.loads(path.read_text()), folder)
        except (ValueError, KeyError, TypeError) as exc:
            raise UserInputError(f"{path}: not a readable benchmark specification ({type(exc).__name__}: {exc})"
                                 ) from None


def _earlier_benchmark_folder(folder: Path) -> bool:
    """A benchmark folder of a version that wrote no marker: it holds a benchmark.json of ours."""
    spec = read_json(Path(folder) / SPEC_FILE)
    return spec is not None and {"scenes", "configs", "dataset"} <= set(spec)


def check_benchmark_folder(output: Path, data: Path) -> None:
    """Refuse (one line) a benchmark ``--output`` that is not a benchmark folder of ours (marked, or one an
    earlier version wrote) and holds anything, or that lies inside the dataset ``data`` or among a run's files
    (:func:`~nvsmask3d.data.ownership.check_output_place`)."""
    ours = owner_kind(output) == BENCHMARK or _earlier_benchmark_folder(output)
    check_output_place(output, "--output", [data], among_runs=not ours)  # a benchmark folder holds its own runs
    if not ours:
        check_owned_folder(output, BENCHMARK, COMMAND, "--output")


T = TypeVar("T")


def _is_path(annotation: Any) -> bool:
    """Whether a field's type is Path or Optional[Path]."""
    return annotation is Path or (typing.get_origin(annotation) is typing.Union and Path in typing.get_args(annotation))


def dataclass_from_json(cls: Type[T], d: Dict[str, Any]) -> T:
    """The dataclass ``cls`` of its ``asdict`` JSON: Path fields become Paths again; fields the JSON lacks keep their
    defaults."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in d:
            value = d[f.name]
            kwargs[f.name] = Path(value) if value is not None and _is_path(hints[f.name]) else value
    return cls(**kwargs)


# ------------------------------------------------------------------------------------------------------------------
# Where things are
# ------------------------------------------------------------------------------------------------------------------


def scene_dir(spec: BenchmarkSpec, scene: str) -> Path:
    """``DIR/scenes/<scene>/``."""
    return spec.output / "scenes" / scene


def results_path(spec: BenchmarkSpec, scene: str, config_id: str) -> Path:
    """``DIR/scenes/<scene>/<config-id>/results.json``."""
    return scene_dir(spec, scene) / config_id / "results.json"


def scene_folder(spec: BenchmarkSpec, scene: str) -> Path:
    """The scene's data folder in the dataset root."""
    return get_profile(spec.dataset).resolve_scene_dir(spec.data, scene)


# ------------------------------------------------------------------------------------------------------------------
# Hashes: what decides a run and a result
# ------------------------------------------------------------------------------------------------------------------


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
    return digest(payload, 12)


def run_dir(spec: BenchmarkSpec, scene: str) -> Path:
    """The nerfstudio run folder of a scene (output_dir / experiment / method / timestamp)."""
    return scene_dir(spec, scene) / "train" / scene / "nvsmask3d" / train_hash(spec, scene)


def run_file(spec: BenchmarkSpec, scene: str, recorded: str) -> Path:
    """A file of train_done.json (recorded relative to the run folder; absolute in earlier versions) where it is
    now."""
    if Path(recorded).is_absolute():
        return in_folder(spec.output, recorded, spec.recorded_output)
    return run_dir(spec, scene) / recorded


def finished_run(spec: BenchmarkSpec, scene: str) -> Optional[Dict[str, Any]]:
    """The train_done.json of the scene's finished run (its config and checkpoint as paths where the folder is
    now), or None when it has not finished."""
    done = read_json(run_dir(spec, scene) / "train_done.json")
    if done is None or done.get("train_hash") != train_hash(spec, scene) or not done.get("checkpoint"):
        return None
    done = {**done, "config": str(run_dir(spec, scene) / "config.yml"),
            "checkpoint": str(run_file(spec, scene, done["checkpoint"]))}
    if not Path(done["config"]).is_file() or not Path(done["checkpoint"]).is_file():
        return None
    return done


def config_hash(spec: BenchmarkSpec, scene: str, config: GridConfig, checkpoint: Optional[Sequence]) -> str:
    """Digest of what decides one (scene, configuration) result: the full evaluation settings, the CLIP model and
    weights (:func:`clip_identity`), and the trained checkpoint."""
    return settings_hash(config.settings(spec.settings), {"clip": clip_identity(spec.clip), "checkpoint": checkpoint,
                                                          "scene": scene, "dataset": spec.dataset,
                                                          "version": FORMAT_VERSION})


def settings_digest(spec: BenchmarkSpec, scene: str, config: GridConfig) -> str:
    """Digest of what the grid decides of a result (the evaluation settings, the scene, the dataset), without the
    files: recorded in results.json so that the tables can tell a current result without the dataset."""
    return settings_hash(config.settings(spec.settings), {"scene": scene, "dataset": spec.dataset,
                                                          "version": FORMAT_VERSION})


def recorded_run(spec: BenchmarkSpec, scene: str) -> Optional[Dict[str, Any]]:
    """The scene's latest finished run as its train_done.json recorded it (the run folder's name is its train
    hash), found in the benchmark folder alone: the dataset is not read."""
    runs = scene_dir(spec, scene) / "train" / scene / "nvsmask3d"
    done = [(p.stat().st_mtime_ns, p) for p in runs.glob("*/train_done.json")] if runs.is_dir() else []
    for _, path in sorted(done, reverse=True):
        record = read_json(path)
        if record is not None and record.get("train_hash") == path.parent.name:
            return record
    return None


def recorded_configs(spec: BenchmarkSpec, scene: str) -> List[GridConfig]:
    """The configurations with a result recorded for the scene's latest finished run under today's settings:
    what the tables and ``--collect`` report, decided from the hashes written when the results were (no walk of
    the dataset, which may be elsewhere). Results of earlier versions, which recorded no settings digest, are
    checked against the dataset as :func:`pending_configs` does, when it is there."""
    run = recorded_run(spec, scene)
    if run is None:
        return []
    done, unrecorded = [], []
    for c in spec.configs:
        r = read_json(results_path(spec, scene, c.id))
        if r is None:
            continue
        if "settings_digest" not in r:
            unrecorded.append(c)
        elif r["settings_digest"] == settings_digest(spec, scene, c) and r.get("train_hash") == run["train_hash"]:
            done.append(c)
    if unrecorded and Path(spec.data).is_dir():
        pending = {c.id for c in pending_configs(spec, scene)}
        done += [c for c in unrecorded if c.id not in pending]
    return [c for c in spec.configs if c in done]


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


def recorded_settings(spec: BenchmarkSpec, config: GridConfig, scenes: Sequence[str]) -> Dict[str, Any]:
    """What a configuration ran with, every value resolved (summary.json's ``settings``): the
    :class:`~nvsmask3d.settings.run.RunSettings` record its finished scenes' results.json carry, a value that
    differs between scenes as a mapping scene → value. With no finished scene yet, the options resolved with the
    dataset profile's defaults (depth from the sensor, as every packaged dataset has it)."""
    records = {}
    for scene in scenes:
        report = read_json(results_path(spec, scene, config.id)) or {}
        record = ((report.get("scenes") or {}).get(scene) or {}).get("settings")
        if isinstance(record, dict):
            records[scene] = record
    if not records:
        return resolve_run_settings(config.settings(spec.settings), get_profile(spec.dataset).defaults,
                                    spec.dataset, True).record()
    out: Dict[str, Any] = {}
    for key in dict.fromkeys(k for r in records.values() for k in r):
        values = {scene: r.get(key) for scene, r in records.items()}
        distinct = {json.dumps(v, sort_keys=True) for v in values.values()}
        out[key] = next(iter(values.values())) if len(distinct) == 1 else values
    return out
