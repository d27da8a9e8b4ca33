"""Running the benchmark's scene workers through submitit: local processes, or a SLURM job array.

- ``local``: one worker process per visible GPU (``CUDA_VISIBLE_DEVICES`` set per worker), one CPU worker without a
  GPU, or ``--workers N``; the workers claim scenes from a shared list, so a slow scene does not hold up the others.
- ``slurm``: a job array with one job per scene (``sbatch --array``, at most ``--slurm.array-parallelism`` at once);
  submitit's own files go to ``DIR/slurm/<array>_<index>/`` and are linked from ``DIR/logs/<scene>/``.

The launch is recorded in ``DIR/jobs.json`` (scene -> job id and log files, relative to DIR), so ``--collect``
and a later ``--no-wait`` run can tell a running job from one that died. Local workers end with the command
(:mod:`~nvsmask3d.benchmark.processes`); :meth:`LocalLauncher.stop` is its Ctrl-C. The rest of the benchmark asks
the :class:`Launcher` of a job (its ``launcher``) what it needs to know of it. The launchers are registered by name,
with their options, in :mod:`~nvsmask3d.benchmark.launcher_registry` (which imports this module when one is used).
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
from typing import Any, ClassVar, Dict, List, Literal, Optional, Protocol, Sequence, runtime_checkable

import psutil
import torch

from nvsmask3d.benchmark.files import JOBS_FILE, in_folder, log_dir, read_json, relative_to_folder, write_json
from nvsmask3d.benchmark.jobs import SceneWorker
from nvsmask3d.benchmark.spec import BenchmarkSpec
from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data.ownership import start_time
from nvsmask3d.settings.local import LocalOptions
from nvsmask3d.settings.slurm import SlurmOptions


def _extra_parameters(extra: Sequence[str]) -> Dict[str, Any]:
    params: Dict[str, Any] = {}
    for item in extra:
        key, eq, value = item.partition("=")
        key = key.strip().lstrip("-").replace("-", "_")
        if not key:
            raise UserInputError(f"--slurm.extra {item!r}: expected KEY=VALUE (e.g. account=mylab)")
        params[key] = value if eq else True
    return params


@runtime_checkable
class Launcher(Protocol):
    """A way of running the scene workers (:class:`LocalLauncher`, :class:`SlurmLauncher`): what the benchmark asks
    of it and of the jobs it launched. Built from one instance of its options dataclass (its registry entry's
    ``options``), every constructor argument defaulted (a later command rebuilds it to ask about a recorded job)."""

    name: ClassVar[str]
    """Its --launcher name, as DIR/jobs.json records it."""
    scheduled: ClassVar[bool]
    """Whether its jobs are a scheduler's: they run on when the command ends, and the scheduler can be asked their
    state (also from a later command); else they are processes of the command, which stops them."""

    def launch(self, spec: BenchmarkSpec, scenes: Sequence[str], into: List[LaunchedJob], *,
               wait: bool = True) -> List[LaunchedJob]:
        """Start the workers of ``scenes``; each started job is appended to ``into`` at once (so a Ctrl-C between
        two starts still knows the first), which is returned. ``wait``: the command waits for the jobs (jobs that
        are the command's processes are then tied to it)."""
        ...

    def stop(self, launched: Sequence[LaunchedJob]) -> None:
        """The Ctrl-C of its launched jobs; returns once the ones it stops are gone."""
        ...

    def state(self, job: Any) -> str:
        """The scheduler's word for a job (RUNNING, PENDING, COMPLETED, CANCELLED, FAILED, ... or UNKNOWN)."""
        ...

    def job_id(self, job: Any) -> str:
        """The job's id (local: its process id; SLURM: ARRAY_INDEX)."""
        ...

    def log_path(self, job: Any, stream: Literal["stdout", "stderr"]) -> Path:
        """The job's own stdout or stderr file (submitit's)."""
        ...

    def reattach(self, folder: Path, job_id: str) -> Optional[Any]:
        """The job of a DIR/jobs.json entry (its submitit folder and id), to ask its state from a later command;
        None where there is none to ask."""
        ...


@dataclass
class LaunchedJob:
    """A submitted job and the scenes it runs."""

    job: Any
    """The submitit Job."""
    scenes: List[str]
    """Scenes of the job (local workers: the scenes they may claim)."""
    launcher: Launcher = field(default_factory=lambda: LocalLauncher())
    """The launcher that started it (it answers for the job)."""


class _SubmititJobs:
    """What the launchers' submitit jobs answer alike."""

    def job_id(self, job: Any) -> str:
        return str(job.job_id)

    def log_path(self, job: Any, stream: Literal["stdout", "stderr"]) -> Path:
        return Path(getattr(job.paths, stream))

    def state(self, job: Any) -> str:
        try:
            state = str(job.state)
        except Exception:  # sacct unreachable
            state = "UNKNOWN"
        return state.split(" ")[0]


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


@dataclass
class LocalLauncher(_SubmititJobs):
    """Worker processes on this machine that claim scenes from a shared list; launched with ``wait`` they end when
    the command ends (else they run on)."""

    options: LocalOptions = field(default_factory=LocalOptions)
    """How many workers."""
    name: ClassVar[str] = "local"
    scheduled: ClassVar[bool] = False

    def launch(self, spec: BenchmarkSpec, scenes: Sequence[str], into: List[LaunchedJob], *,
               wait: bool = True) -> List[LaunchedJob]:
        import submitit

        gpus = local_workers(self.options.workers, spec.train.device)[: max(1, len(scenes))]
        claims = spec.output / "runs" / f"{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}" / "claims"
        me = os.getpid()
        worker = SceneWorker(spec, parent_pid=me if wait else None, parent_started=start_time(me) if wait else None)
        for gpu in gpus:
            executor = submitit.LocalExecutor(folder=spec.output / "submitit" / "%j")
            # The worker sees its one GPU (or none) through CUDA_VISIBLE_DEVICES, exported before it starts. SIGINT
            # is ignored from the shell down: a Ctrl-C in the terminal reaches the whole process group, and
            # submitit's controller would print a KeyboardInterrupt traceback; the command stops the workers itself
            # (stop), and a worker tied to the command takes SIGINT again (SceneWorker).
            executor.update_parameters(timeout_min=60 * 24 * 30, name="nvsmask3d-benchmark",
                                       setup=["trap '' INT", f"export CUDA_VISIBLE_DEVICES={shlex.quote(gpu or '')}"])
            job = executor.submit(worker, list(scenes), str(claims))
            into.append(LaunchedJob(job, list(scenes), self))
        label = ", ".join(f"GPU {g}" if g is not None else "CPU" for g in gpus)
        CONSOLE.print(f"{len(gpus)} local worker(s) ({label}) for {len(scenes)} scene(s)")
        _record(spec, self, into, per_scene=False)
        return into

    def stop(self, launched: Sequence[LaunchedJob], grace_s: float = 10.0) -> None:
        """SIGINT to every process of each job (the worker writes "interrupted" to its scene's status and ends; the
        shell and submitit's controller ignore it), SIGKILL to whatever is left after ``grace_s`` seconds."""
        procs: List[psutil.Process] = []
        for lj in launched:
            try:
                top = psutil.Process(int(self.job_id(lj.job)))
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

    def reattach(self, folder: Path, job_id: str) -> None:
        return None  # another command's worker: its heartbeats tell whether it runs (processes)


@dataclass
class SlurmLauncher(_SubmititJobs):
    """A SLURM job array with one job per scene."""

    options: SlurmOptions = field(default_factory=SlurmOptions)
    """Resources of every job."""
    name: ClassVar[str] = "slurm"
    scheduled: ClassVar[bool] = True

    def launch(self, spec: BenchmarkSpec, scenes: Sequence[str], into: List[LaunchedJob], *,
               wait: bool = True) -> List[LaunchedJob]:
        import submitit

        if shutil.which("sbatch") is None:
            raise UserInputError("--launcher slurm: sbatch not found on this machine (is SLURM installed and on PATH?)")
        executor = submitit.AutoExecutor(folder=spec.output / "slurm" / "%j", cluster="slurm")
        executor.update_parameters(**_executor_parameters(self.options))
        jobs = executor.map_array(SceneWorker(spec, raise_on_failure=True), [[s] for s in scenes])
        into += [LaunchedJob(job, [scene], self) for job, scene in zip(jobs, scenes)]
        CONSOLE.print(f"SLURM array {jobs[0].job_id.split('_')[0]}: {len(jobs)} job(s), one per scene")
        _record(spec, self, into, per_scene=True)
        return into

    def stop(self, launched: Sequence[LaunchedJob]) -> None:
        return None  # the jobs run on (scancel stops them); a later --collect gathers what they did

    def state(self, job: Any) -> str:
        """sacct through submitit, else squeue (clusters without accounting)."""
        state = super().state(job)
        if state == "UNKNOWN":
            sq = _squeue_state(self.job_id(job))
            state = "ENDED" if sq is None else sq.split(" ")[0]
        return state

    def reattach(self, folder: Path, job_id: str) -> Any:
        import submitit

        return submitit.SlurmJob(folder=folder, job_id=job_id)


def _executor_parameters(options: SlurmOptions) -> Dict[str, Any]:
    """submitit's AutoExecutor parameters of the SLURM options."""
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
    return params


def _record(spec: BenchmarkSpec, launcher: Launcher, launched: Sequence[LaunchedJob], per_scene: bool) -> None:
    """Write DIR/jobs.json and, with ``per_scene`` jobs, link each job's logs from DIR/logs/<scene>/."""
    record = read_json(spec.output / JOBS_FILE) or {"scenes": {}}
    record.update(launcher=launcher.name, submitted=time.time())
    for lj in launched:
        job_id = launcher.job_id(lj.job)
        for scene in lj.scenes:
            entry = {"job_id": job_id, "launcher": launcher.name,
                     **{kind: relative_to_folder(spec.output, launcher.log_path(lj.job, kind))
                        for kind in ("stdout", "stderr")}}
            record["scenes"][scene] = entry
            if per_scene:
                d = log_dir(spec.output, scene)
                d.mkdir(parents=True, exist_ok=True)
                for kind in ("stdout", "stderr"):
                    link = d / f"slurm-{job_id}.{'out' if kind == 'stdout' else 'err'}"
                    if not link.is_symlink():  # relative: the link still works in a copied or moved folder
                        os.symlink(os.path.relpath(in_folder(spec.output, entry[kind]), d), link)
    write_json(spec.output / JOBS_FILE, record)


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


def scheduler_state(launched: LaunchedJob) -> str:
    """The scheduler's word for a launched job (RUNNING, PENDING, COMPLETED, CANCELLED, FAILED, ... or UNKNOWN)."""
    return launched.launcher.state(launched.job)


def job_finished(launched: LaunchedJob) -> bool:
    """Whether a launched job has ended (its result is written, or its scheduler says it ended)."""
    try:
        if launched.job.done():
            return True
    except Exception:  # a scheduler query failed: ask again below
        pass
    return launched.launcher.scheduled and scheduler_state(launched) in ENDED_STATES
