"""The benchmark's per-scene job: train once (or reuse the finished run), then evaluate every configuration.

:class:`SceneWorker` is what submitit runs, locally or as a SLURM array job; :func:`run_scene` is one scene end to
end, with its output in ``DIR/logs/<scene>/worker.log`` and its stage in ``DIR/scenes/<scene>/status.json``. A
scene's own failure (bad data, out of memory) is written to its status and never stops the other scenes. The steps
live in :mod:`~nvsmask3d.benchmark.training` and :mod:`~nvsmask3d.benchmark.evaluation`, what counts as done in
:mod:`~nvsmask3d.benchmark.spec`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Dict, Iterator, Optional, Sequence

import torch
from rich.markup import escape

from nvsmask3d.benchmark.evaluation import evaluate_scene_configs
from nvsmask3d.benchmark.files import read_status, relative_to_folder, worker_log, write_status
from nvsmask3d.benchmark.processes import Heartbeat, die_with_parent, watch_command, worker_identity
from nvsmask3d.benchmark.spec import BenchmarkSpec
from nvsmask3d.benchmark.training import train_scene
from nvsmask3d.console import CONSOLE, UserInputError

try:
    from submitit.helpers import Checkpointable as _Checkpointable
except ImportError:  # submitit is a dependency; this keeps `import nvsmask3d.benchmark.jobs` working without it
    _Checkpointable = object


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
    """The worker's device type: ``requested``, or cuda when this worker sees a GPU, else cpu."""
    if requested == "cuda" and not torch.cuda.is_available():
        raise UserInputError("--device cuda, but this worker sees no GPU (CUDA_VISIBLE_DEVICES="
                             f"{os.environ.get('CUDA_VISIBLE_DEVICES', '')!r})")
    return requested or ("cuda" if torch.cuda.is_available() else "cpu")


def run_scene(spec: BenchmarkSpec, scene: str, job_id: Optional[str] = None,
              heartbeat: Optional[Heartbeat] = None) -> Dict[str, Any]:
    """Train and evaluate one scene; never raises for the scene's own failures (they go to its status). Ctrl-C
    (KeyboardInterrupt, or the trainer's exit status 130) is written to the status and raised again."""
    log = worker_log(spec.output, scene)
    started = time.time()
    if heartbeat is not None:  # first: a status naming this worker is never read with the last worker's heartbeat
        heartbeat.beat_for(scene)
    write_status(spec.output, scene, stage="training", config=None, progress=None, error=None,
                 log=relative_to_folder(spec.output, log), started=started, train_s=None, eval_s=None,
                 **worker_identity(job_id))
    try:
        with redirect_output(log):
            return _train_and_evaluate(spec, scene, job_id)
    finally:
        if heartbeat is not None:
            heartbeat.beat_for(None)


def _train_and_evaluate(spec: BenchmarkSpec, scene: str, job_id: Optional[str]) -> Dict[str, Any]:
    CONSOLE.rule(f"{escape(scene)} (job {job_id or 'local'}, {time.strftime('%Y-%m-%d %H:%M:%S')})")
    try:
        device_type = resolve_device(spec.train.device)
        t0 = time.time()
        run = train_scene(spec, scene, device_type)
        train_s = time.time() - t0
        write_status(spec.output, scene, stage="evaluating", train_s=train_s)
        t1 = time.time()
        n = evaluate_scene_configs(spec, scene, run, device_type)
        CONSOLE.print(f"{escape(scene)}: done ({n} configuration(s) evaluated)")
        return write_status(spec.output, scene, stage="done", config=None, progress=None, note=None,
                            eval_s=time.time() - t1, finished=time.time())
    except (Exception, KeyboardInterrupt, SystemExit) as exc:
        interrupted = isinstance(exc, KeyboardInterrupt) or (isinstance(exc, SystemExit) and exc.code == 130)
        if interrupted:
            line = f"interrupted at {time.strftime('%Y-%m-%d %H:%M:%S')} (Ctrl-C); a rerun resumes the scene"
        else:
            traceback.print_exc()
            line = f"{type(exc).__name__}: {' '.join(str(exc).split())}".strip()
        CONSOLE.print(f"[bold red]{escape(f'{scene} failed: {line}')}", soft_wrap=True, highlight=False)
        status = write_status(spec.output, scene, stage="failed", error=line, finished=time.time())
        if interrupted:
            raise KeyboardInterrupt from None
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


class SceneWorker(_Checkpointable):
    """The submitit job: run scenes one after another (local workers claim them from a shared list).

    submitit calls :meth:`checkpoint` when SLURM preempts the job or its time runs out: it resubmits the same work,
    which resumes where the files allow (training from the latest checkpoint, finished configurations skipped,
    prompt features from the cache).
    """

    def __init__(self, spec: BenchmarkSpec, raise_on_failure: bool = False, parent_pid: Optional[int] = None,
                 parent_started: Optional[float] = None) -> None:
        self.spec = spec
        self.raise_on_failure = raise_on_failure
        self.parent_pid = parent_pid
        """Local workers: the launching command's pid; the worker ends when that process is gone
        (:mod:`~nvsmask3d.benchmark.processes`)."""
        self.parent_started = parent_started
        """Start time of the launching command (so a recycled pid is not taken for it)."""

    def __call__(self, scenes: Sequence[str], claims: Optional[str] = None) -> Dict[str, str]:
        job_id = _job_id()
        if self.parent_pid is not None:
            die_with_parent()
            watch_command(self.parent_pid, self.parent_started)
            # The launcher starts workers with SIGINT ignored (so submitit's controller prints no traceback on
            # Ctrl-C); a worker tied to its command takes Ctrl-C again, to write "interrupted" and stop.
            signal.signal(signal.SIGINT, _interrupt_once)
        heartbeat = Heartbeat(self.spec.output, job_id)
        stages: Dict[str, str] = {}
        for scene in scenes:
            if claims is not None and not claim(Path(claims), scene):
                continue
            stages[scene] = run_scene(self.spec, scene, job_id, heartbeat)["stage"]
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


def _interrupt_once(signum: int, frame: Any) -> None:
    """SIGINT handler: one KeyboardInterrupt, later ones ignored. A Ctrl-C in the terminal reaches the worker and
    the command, which then stops the worker with SIGINT again: a second KeyboardInterrupt would cut the writing
    of the "interrupted" status short."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _job_id() -> Optional[str]:
    try:
        import submitit

        return submitit.JobEnvironment().job_id
    except Exception:  # not inside a submitit job
        return None
