"""Running the benchmark's scene workers through submitit: local processes, or a SLURM job array.

- ``local``: one worker process per visible GPU (``CUDA_VISIBLE_DEVICES`` set per worker), one CPU worker without a
  GPU, or ``--workers N``; the workers claim scenes from a shared list, so a slow scene does not hold up the others.
- ``slurm``: a job array with one job per scene (``sbatch --array``, at most ``--slurm.array-parallelism`` at once);
  submitit's own files go to ``DIR/slurm/<array>_<index>/`` and are linked from ``DIR/logs/<scene>/``.

The launch is recorded in ``DIR/jobs.json`` (scene -> job id and log files, relative to DIR), so ``--collect``
and a later ``--no-wait`` run can tell a running job from one that died. Local workers end with the command
(:mod:`~nvsmask3d.benchmark.processes`); :func:`stop_local` is its Ctrl-C.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import signal
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import psutil
import torch

from nvsmask3d.benchmark.files import in_folder, log_dir, read_json, relative_to_folder, write_json
from nvsmask3d.benchmark.jobs import SceneWorker
from nvsmask3d.benchmark.processes import start_time
from nvsmask3d.benchmark.spec import BenchmarkSpec
from nvsmask3d.console import CONSOLE, UserInputError

JOBS_FILE = "jobs.json"


@dataclass
class SlurmOptions:
    """Resources of every job of the SLURM array (--launcher slurm)."""

    partition: Optional[str] = None
    """SLURM partition (sbatch --partition); None: the cluster's default."""
    gpus_per_job: int = 1
    """GPUs per SLURM job (one scene per job)."""
    cpus_per_job: int = 8
    """CPU cores per SLURM job."""
    mem_gb: Optional[float] = 64
    """Memory per SLURM job in GB (None: the cluster's default)."""
    time_min: int = 240
    """Time limit per SLURM job in minutes; submitit requeues a job that reaches it (its work resumes)."""
    array_parallelism: int = 64
    """At most this many SLURM jobs of the array run at once."""
    extra: List[str] = field(default_factory=list)
    """A further sbatch option, KEY=VALUE (repeatable; e.g. account=mylab, qos=high, constraint=a100); a bare KEY
    is a flag."""


def _extra_parameters(extra: Sequence[str]) -> Dict[str, Any]:
    params: Dict[str, Any] = {}
    for item in extra:
        key, eq, value = item.partition("=")
        key = key.strip().lstrip("-").replace("-", "_")
        if not key:
            raise UserInputError(f"--slurm.extra {item!r}: expected KEY=VALUE (e.g. account=mylab)")
        params[key] = value if eq else True
    return params


@dataclass
class LaunchedJob:
    """A submitted job and the scenes it runs."""

    job: Any
    """The submitit Job."""
    scenes: List[str]
    """Scenes of the job (local workers: the scenes they may claim)."""


def local_workers(requested: Optional[int], device: Optional[str]) -> List[Optional[str]]:
    """The GPU of each local worker, as its CUDA_VISIBLE_DEVICES entry (None: a CPU worker).

    GPUs are the ones this process sees: the entries of its own CUDA_VISIBLE_DEVICES when set (indices or UUIDs),
    else 0..n-1. ``requested`` workers share them round-robin.
    """
    gpus = torch.cuda.device_count() if device != "cpu" else 0
    if device == "cuda" and gpus == 0:
        raise UserInputError("--device cuda, but no GPU is visible here")
    if requested is not None and requested < 1:
        raise UserInputError(f"--workers must be >= 1, got {requested}")
    if gpus == 0:
        return [None] * (requested or 1)
    visible = [v.strip() for v in os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",") if v.strip()]
    names = visible[:gpus] if len(visible) >= gpus else [str(i) for i in range(gpus)]
    return [names[i % gpus] for i in range(requested or gpus)]


def launch_local(spec: BenchmarkSpec, scenes: Sequence[str], workers: Optional[int], wait: bool = True,
                 into: Optional[List[LaunchedJob]] = None) -> List[LaunchedJob]:
    """Start the local worker processes; with ``wait`` they end when this command ends (else they run on). Each
    started job is appended to ``into`` at once (so a Ctrl-C between two starts still knows the first)."""
    import submitit

    gpus = local_workers(workers, spec.train.device)[: max(1, len(scenes))]
    claims = spec.output / "runs" / f"{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}" / "claims"
    launched = [] if into is None else into
    me = os.getpid()
    worker = SceneWorker(spec, parent_pid=me if wait else None, parent_started=start_time(me) if wait else None)
    for gpu in gpus:
        executor = submitit.LocalExecutor(folder=spec.output / "submitit" / "%j")
        # The worker sees its one GPU (or none) through CUDA_VISIBLE_DEVICES, exported before it starts. SIGINT is
        # ignored from the shell down: a Ctrl-C in the terminal reaches the whole process group, and submitit's
        # controller would print a KeyboardInterrupt traceback; the command stops the workers itself
        # (stop_local), and a worker tied to the command takes SIGINT again (SceneWorker).
        executor.update_parameters(timeout_min=60 * 24 * 30, name="nvsmask3d-benchmark",
                                   setup=["trap '' INT", f"export CUDA_VISIBLE_DEVICES={shlex.quote(gpu or '')}"])
        job = executor.submit(worker, list(scenes), str(claims))
        launched.append(LaunchedJob(job, list(scenes)))
    label = ", ".join(f"GPU {g}" if g is not None else "CPU" for g in gpus)
    CONSOLE.print(f"{len(gpus)} local worker(s) ({label}) for {len(scenes)} scene(s)")
    _record(spec, "local", launched, per_scene=False)
    return launched


def launch_slurm(spec: BenchmarkSpec, scenes: Sequence[str], options: SlurmOptions) -> List[LaunchedJob]:
    """Submit one SLURM array job per scene."""
    import submitit

    if shutil.which("sbatch") is None:
        raise UserInputError("--launcher slurm: sbatch not found on this machine (is SLURM installed and on PATH?)")
    executor = submitit.AutoExecutor(folder=spec.output / "slurm" / "%j", cluster="slurm")
    params: Dict[str, Any] = {
        "name": "nvsmask3d-benchmark",
        "timeout_min": options.time_min,
        "cpus_per_task": options.cpus_per_job,
        "tasks_per_node": 1,
        "nodes": 1,
        "slurm_array_parallelism": options.array_parallelism,
    }
    if options.gpus_per_job:
        params["gpus_per_node"] = options.gpus_per_job
    if options.mem_gb is not None:
        params["mem_gb"] = options.mem_gb
    if options.partition:
        params["slurm_partition"] = options.partition
    extra = _extra_parameters(options.extra)
    if extra:
        params["slurm_additional_parameters"] = extra
    executor.update_parameters(**params)
    jobs = executor.map_array(SceneWorker(spec, raise_on_failure=True), [[s] for s in scenes])
    launched = [LaunchedJob(job, [scene]) for job, scene in zip(jobs, scenes)]
    CONSOLE.print(f"SLURM array {jobs[0].job_id.split('_')[0]}: {len(jobs)} job(s), one per scene")
    _record(spec, "slurm", launched, per_scene=True)
    return launched


def _record(spec: BenchmarkSpec, launcher: str, launched: Sequence[LaunchedJob], per_scene: bool) -> None:
    """Write DIR/jobs.json and, on SLURM, link each job's submitit logs from DIR/logs/<scene>/."""
    record = read_json(spec.output / JOBS_FILE) or {"scenes": {}}
    record.update(launcher=launcher, submitted=time.time())
    for lj in launched:
        for scene in lj.scenes:
            entry = {"job_id": str(lj.job.job_id), "launcher": launcher,
                     "stdout": relative_to_folder(spec.output, lj.job.paths.stdout),
                     "stderr": relative_to_folder(spec.output, lj.job.paths.stderr)}
            record["scenes"][scene] = entry
            if per_scene:
                d = log_dir(spec.output, scene)
                d.mkdir(parents=True, exist_ok=True)
                for kind in ("stdout", "stderr"):
                    link = d / f"slurm-{lj.job.job_id}.{'out' if kind == 'stdout' else 'err'}"
                    if not link.is_symlink():  # relative: the link still works in a copied or moved folder
                        os.symlink(os.path.relpath(in_folder(spec.output, entry[kind]), d), link)
    write_json(spec.output / JOBS_FILE, record)


def job_of(output: Path, scene: str, recorded_output: Optional[Path] = None):
    """The submitit job recorded for a scene (None when there is none), to ask its state; its files are read in
    ``output`` (see :func:`~nvsmask3d.benchmark.files.in_folder` for ``recorded_output``)."""
    record = read_json(Path(output) / JOBS_FILE) or {}
    entry = record.get("scenes", {}).get(scene)
    if entry is None:
        return None
    import submitit

    if entry["launcher"] == "slurm":
        folder = in_folder(output, entry["stdout"], recorded_output).parent
        return submitit.SlurmJob(folder=folder, job_id=entry["job_id"])
    return None


def stop_local(launched: Sequence[LaunchedJob], grace_s: float = 10.0) -> None:
    """Stop the local workers (Ctrl-C): SIGINT to every process of each job (the worker writes "interrupted" to its
    scene's status and ends; the shell and submitit's controller ignore it), SIGKILL to whatever is left after
    ``grace_s`` seconds. Returns once all of them are gone."""
    procs: List[psutil.Process] = []
    for lj in launched:
        try:
            top = psutil.Process(int(lj.job.job_id))
            procs += [top, *top.children(recursive=True)]
        except (psutil.Error, ValueError):  # already ended
            continue
    for proc in procs:
        with contextlib.suppress(psutil.Error):  # ended meanwhile
            proc.send_signal(signal.SIGINT)
    _, alive = psutil.wait_procs(procs, timeout=grace_s)
    for proc in alive:
        with contextlib.suppress(psutil.Error):
            proc.kill()
    psutil.wait_procs(alive, timeout=grace_s)


ENDED_STATES = ("COMPLETED", "CANCELLED", "FAILED", "TIMEOUT", "OUT_OF_MEMORY", "NODE_FAIL", "BOOT_FAIL",
                "DEADLINE", "PREEMPTED", "REVOKED", "SPECIAL_EXIT", "FINISHED", "INTERRUPTED", "ENDED")
"""Scheduler states of a job that has ended (SLURM's, and submitit's local ones)."""


def _squeue_state(job_id: str) -> Optional[str]:
    """The job's state from squeue (which keeps ended jobs for MinJobAge seconds); None when squeue does not know
    the job (long gone), 'UNKNOWN' when squeue cannot be asked."""
    try:
        out = subprocess.run(["squeue", "-h", "-t", "all", "-j", job_id, "-o", "%T"], capture_output=True, text=True,
                             timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return "UNKNOWN"
    if out.returncode != 0:
        return None if "Invalid job id" in out.stderr else "UNKNOWN"
    states = [ln.strip() for ln in out.stdout.splitlines() if ln.strip()]
    return states[0] if states else None


def scheduler_state(job) -> str:
    """The scheduler's word for a job (RUNNING, PENDING, COMPLETED, CANCELLED, FAILED, ... or UNKNOWN): sacct through
    submitit, else squeue (clusters without accounting)."""
    try:
        state = str(job.state)
    except Exception:  # sacct unreachable
        state = "UNKNOWN"
    if state.split(" ")[0] == "UNKNOWN" and type(job).__name__ == "SlurmJob":
        sq = _squeue_state(str(job.job_id))
        state = "ENDED" if sq is None else sq
    return state.split(" ")[0]


def job_finished(job) -> bool:
    """Whether a job has ended (its result is written, or the scheduler says it ended)."""
    try:
        if job.done():
            return True
    except Exception:  # a scheduler query failed: ask again below
        pass
    return type(job).__name__ == "SlurmJob" and scheduler_state(job) in ENDED_STATES
