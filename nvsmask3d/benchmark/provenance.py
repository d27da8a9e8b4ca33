"""Where a benchmark's numbers come from, for summary.json and report.html: the nvsmask3d version and git commit, the
command line that launched it, the CLIP weights, the machines that evaluated it, and the seconds of every stage.

The launch record (:func:`launch_record`: command, version, commit) is taken when ``nvsmask3d benchmark`` starts and
kept in benchmark.json (``BenchmarkSpec.provenance``); each result's machine is written by its worker into its
results.json (``machine``); :func:`provenance` joins them with the version and commit of the process writing the
report. Nothing here fails: a value that cannot be found is None.
"""

from __future__ import annotations

import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import nvsmask3d
from nvsmask3d.benchmark.files import read_json, status_path
from nvsmask3d.benchmark.spec import BenchmarkSpec, results_path

STAGES = ("load", "views", "prompts", "clip", "fusion", "labels")
"""The stages of an evaluation whose seconds results.json records (``timings_s``), in the order they run."""
GIT_TIMEOUT_S = 10.0
"""Bound of the ``git`` call that reads the commit."""


def package_checkout(package_dir: Optional[Path] = None) -> Optional[Path]:
    """The git checkout nvsmask3d runs from (the folder above the package, when it holds ``.git``: a folder, or a
    file in a worktree), else None (an installed package, even inside some other repository)."""
    root = Path(package_dir if package_dir is not None else Path(nvsmask3d.__file__).resolve().parent).parent
    return root if (root / ".git").exists() else None


def git_commit(package_dir: Optional[Path] = None) -> Optional[str]:
    """The commit the package's checkout is at (``+dirty`` appended when tracked files have changes), or None: no
    checkout, no git, or git failing."""
    root = package_checkout(package_dir)
    if root is None:
        return None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=GIT_TIMEOUT_S, check=True).stdout.strip()
        changes = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                 capture_output=True, text=True, timeout=GIT_TIMEOUT_S, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    if len(head) != 40:
        return None
    return head + ("+dirty" if changes else "")


FOLDER = "DIR"
"""How the recorded command names the benchmark folder (it may be copied or moved: the record names no path of it)."""


def _is_folder(text: str, folder: Path) -> bool:
    try:
        return Path(text).expanduser().resolve() == folder
    except (OSError, RuntimeError, ValueError):
        return False


def command_line(argv: Optional[Sequence[str]] = None, folder: Optional[Path] = None) -> str:
    """The command line (``sys.argv``) as a shell would take it, the program by its name: ``nvsmask3d …`` also
    when it ran as a module of the package (``python -m nvsmask3d.scripts.cli …``); an argument that is the
    benchmark ``folder`` (``--output X``, ``--output=X``) written as :data:`FOLDER`."""
    argv = list(sys.argv if argv is None else argv)
    if not argv:
        return ""
    if folder is not None:
        folder = Path(folder).expanduser().resolve()
        args = []
        for a in argv[1:]:
            key, eq, value = a.partition("=")
            if eq and key.startswith("--") and _is_folder(value, folder):
                args.append(f"{key}={FOLDER}")
            else:
                args.append(FOLDER if _is_folder(a, folder) else a)
        argv = [argv[0], *args]
    program = Path(argv[0])
    package = Path(nvsmask3d.__file__).resolve().parent
    try:
        inside = program.suffix == ".py" and program.resolve().is_relative_to(package)
    except (OSError, ValueError):
        inside = False
    return shlex.join(["nvsmask3d" if inside else program.name, *argv[1:]])


def launch_record(folder: Optional[Path] = None, argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """What launched the benchmark of ``folder``: ``{"command", "version", "commit"}`` (kept in benchmark.json;
    :func:`command_line`, the folder as :data:`FOLDER`)."""
    return {"command": command_line(argv, folder), "version": nvsmask3d.__version__, "commit": git_commit()}


def machine_name(device_type: str) -> str:
    """The device a worker evaluates on: the GPU's name on CUDA, else the CPU's (``CPU: <model>``)."""
    if device_type == "cuda":
        try:
            import torch

            return str(torch.cuda.get_device_name(torch.cuda.current_device()))
        except (ImportError, RuntimeError, AssertionError):
            return "CUDA (name unknown)"
    return f"CPU: {cpu_name()}"


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), else what ``platform`` says, else ``unknown``."""
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.lower().startswith("model name") and ":" in line:
                return " ".join(line.split(":", 1)[1].split())
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def clip_weights(spec: BenchmarkSpec) -> Dict[str, Any]:
    """The CLIP weights every configuration ran with: model, pretrained tag, checkpoint (path and size in bytes)."""
    checkpoint = spec.clip.checkpoint
    size = None
    if checkpoint is not None:
        try:
            size = Path(checkpoint).stat().st_size
        except OSError:
            size = None
    return {"model": spec.clip.model, "pretrained": spec.clip.pretrained,
            "checkpoint": str(checkpoint) if checkpoint else None, "checkpoint_bytes": size}


def _results(spec: BenchmarkSpec, config_id: str, scenes: Sequence[str]) -> Dict[str, Dict[str, Any]]:
    return {s: r for s in scenes if (r := read_json(results_path(spec, s, config_id))) is not None}


def machines(spec: BenchmarkSpec, done: Dict[str, List[str]]) -> List[str]:
    """The distinct machines the finished results were evaluated on (``done``: config id -> its scenes), in the
    order first seen; results of versions that recorded none are left out."""
    seen: List[str] = []
    for cid, scenes in done.items():
        for r in _results(spec, cid, scenes).values():
            name = r.get("machine")
            if isinstance(name, str) and name not in seen:
                seen.append(name)
    return seen


def config_timings(spec: BenchmarkSpec, config_id: str, scenes: Sequence[str]) -> Dict[str, Any]:
    """A configuration's seconds as its results.json recorded them: ``per_scene`` {scene: {stage: s, "total": s}}
    and ``mean`` {stage: mean over the scenes that recorded it}; stages are :data:`STAGES` (``total``: the
    evaluation's ``total_time_s``)."""
    per_scene: Dict[str, Dict[str, float]] = {}
    for scene, r in _results(spec, config_id, scenes).items():
        stages = ((r.get("scenes") or {}).get(scene) or {}).get("timings_s") or {}
        row = {k: float(stages[k]) for k in STAGES if isinstance(stages.get(k), (int, float))}
        if isinstance(r.get("total_time_s"), (int, float)):
            row["total"] = float(r["total_time_s"])
        if row:
            per_scene[scene] = row
    mean = {}
    for key in (*STAGES, "total"):
        values = [row[key] for row in per_scene.values() if key in row]
        if values:
            mean[key] = sum(values) / len(values)
    return {"per_scene": per_scene, "mean": mean}


def training_times(spec: BenchmarkSpec) -> Dict[str, float]:
    """Seconds each scene's training took, as its status.json recorded it (``train_s``), for the scenes that have."""
    out = {}
    for scene in spec.scenes:
        status = read_json(status_path(spec.output, scene)) or {}
        if isinstance(status.get("train_s"), (int, float)):
            out[scene] = float(status["train_s"])
    return out


def provenance(spec: BenchmarkSpec, done: Dict[str, List[str]]) -> Dict[str, Any]:
    """summary.json's ``provenance``: ``launch`` (command, version, commit of the ``nvsmask3d benchmark`` that
    launched the folder's runs, as benchmark.json recorded it; None for a folder of a version that recorded none),
    ``report`` (version and commit of the process writing the report), ``clip`` (:func:`clip_weights`) and
    ``machines`` (:func:`machines`)."""
    launch = spec.provenance or {}
    return {"launch": {k: launch.get(k) for k in ("command", "version", "commit")},
            "report": {"version": nvsmask3d.__version__, "commit": git_commit()},
            "clip": clip_weights(spec), "machines": machines(spec, done)}
