"""Worker lifetimes: a local worker ends with the command that started it, and a worker that is gone is told apart
from one still running.

How a local worker is tied to its command (``nvsmask3d benchmark`` → ``sh`` → submitit's controller → worker):

- The worker watches the command's pid (:func:`watch_command`) and kills itself (SIGKILL) the moment that process
  is gone. A poll of the pid, not a signal, because nothing reaches an orphan when the command is killed with
  SIGKILL, and a SIGINT-based stop does nothing under ``&`` / ``nohup`` (SIGINT ignored). A zombie counts as gone
  (a killed command its parent has not reaped yet), and the pid is compared with its start time, so a recycled pid
  is not taken for the command. A hard kill, not a stop between steps: a step or a CLIP batch can hold the main
  thread for long, and every file the worker writes is atomic, so the only loss is the work since the last
  checkpoint; the status is left as it was and is recognised as stale (:func:`stale_reason`), the same way as a
  worker killed by the OOM killer or a node that went down.
- The worker also asks the kernel for SIGKILL when its own parent (submitit's controller) dies
  (:func:`die_with_parent`, Linux): the controller is meant to outlive the command, so this covers the controller
  being killed on its own, which the pid poll does not.

Every worker, local or on SLURM, refreshes ``DIR/scenes/<scene>/heartbeat.json`` (its host, pid, start time, job id,
the time) every :data:`HEARTBEAT_S` seconds while it runs the scene. A scene still "training" or "evaluating" is
stale when, on this host, that pid is gone, or when its heartbeat is older than :data:`STALE_AFTER_S` (SLURM
nodes, where the command cannot see the process).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Dict, Optional

from nvsmask3d.benchmark.files import read_json, read_status, write_json
from nvsmask3d.data.ownership import process_alive, start_time

HEARTBEAT_S = 10.0
"""Seconds between two heartbeats of a running worker."""
STALE_AFTER_S = 300.0
"""A heartbeat older than this (seconds) marks a worker on another host as gone (slow shared filesystems included)."""
RUNNING_STAGES = ("training", "evaluating")
"""Stages during which a worker process owns the scene."""
_PR_SET_PDEATHSIG = 1


def heartbeat_path(output: Path, scene: str) -> Path:
    """``DIR/scenes/<scene>/heartbeat.json``."""
    return Path(output) / "scenes" / scene / "heartbeat.json"


def worker_identity(job_id: Optional[str]) -> Dict[str, Any]:
    """What identifies this worker process: host, pid, its start time and the scheduler's job id."""
    pid = os.getpid()
    return {"host": os.uname().nodename, "pid": pid, "pid_started": start_time(pid), "job_id": job_id}


def die_with_parent() -> bool:
    """Ask the kernel to SIGKILL this process when its parent ends (Linux prctl PR_SET_PDEATHSIG); False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def watch_command(pid: int, started: Optional[float], poll_s: float = 1.0) -> threading.Thread:
    """Kill this process (SIGKILL) as soon as the command ``pid`` (started at ``started``) is gone; see the module
    docstring for why a poll and a hard kill."""

    def watch() -> None:
        while process_alive(pid, started):
            time.sleep(poll_s)
        os.kill(os.getpid(), signal.SIGKILL)

    thread = threading.Thread(target=watch, name="die-with-command", daemon=True)
    thread.start()
    return thread


class Heartbeat:
    """Refreshes the heartbeat file of the scene the worker runs (:meth:`beat_for`), from a daemon thread."""

    def __init__(self, output: Path, job_id: Optional[str], period_s: float = HEARTBEAT_S) -> None:
        self.output, self.period_s = Path(output), period_s
        self.identity = worker_identity(job_id)
        self.scene: Optional[str] = None
        self._lock = threading.Lock()
        threading.Thread(target=self._run, name="heartbeat", daemon=True).start()

    def beat_for(self, scene: Optional[str]) -> None:
        """Beat for ``scene`` from now on (None: for no scene); writes one heartbeat at once."""
        with self._lock:
            self.scene = scene
            self._beat()

    def _beat(self) -> None:
        if self.scene is not None:
            write_json(heartbeat_path(self.output, self.scene), {**self.identity, "time": time.time()})

    def _run(self) -> None:
        while True:
            time.sleep(self.period_s)
            with self._lock:
                try:
                    self._beat()
                except OSError:  # a full or unreachable disk: the next beat tries again
                    pass


def _when(t: Optional[float]) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t)) if t else "an unknown time"


def stale_reason(output: Path, scene: str, status: Optional[Dict[str, Any]] = None,
                 now: Optional[float] = None) -> Optional[str]:
    """Why a scene's "training"/"evaluating" status is stale (its worker is gone), e.g. ``worker gone since
    2026-01-05 16:44:25 (pid 9738 on vm, was training)``; None when the worker may still run, or the status is not
    a running stage, or nothing tells (a status written before heartbeats)."""
    status = read_status(output, scene) if status is None else status
    stage = status.get("stage")
    if stage not in RUNNING_STAGES:
        return None
    beat = read_json(heartbeat_path(output, scene))
    if not beat or beat.get("pid") is None:
        return None
    where = f"pid {beat['pid']} on {beat.get('host')}" + (f", job {beat['job_id']}" if beat.get("job_id") else "")
    if beat.get("host") == os.uname().nodename:
        if process_alive(int(beat["pid"]), beat.get("pid_started")):
            return None
        return f"worker gone since {_when(beat.get('time'))} ({where}, was {stage})"
    now = time.time() if now is None else now
    if now - float(beat.get("time") or 0.0) > STALE_AFTER_S:
        return f"no heartbeat since {_when(beat.get('time'))} ({where}, was {stage})"
    return None


def current_status(output: Path, scene: str) -> Dict[str, Any]:
    """The scene's status as readers should show it: a running stage whose worker is gone becomes stage "stale",
    the reason as its error (the file itself is left as the worker wrote it)."""
    status = read_status(output, scene)
    reason = stale_reason(output, scene, status)
    if reason is not None:
        status = {**status, "stage": "stale", "error": reason}
    return status


def running_worker(output: Path, scene: str) -> Optional[str]:
    """``pid N on HOST`` of a worker that runs the scene now (a running stage, a heartbeat, not stale), else None."""
    status = read_status(output, scene)
    beat = read_json(heartbeat_path(output, scene))
    if status.get("stage") not in RUNNING_STAGES or not beat or beat.get("pid") is None:
        return None
    if stale_reason(output, scene, status) is not None:
        return None
    return f"pid {beat['pid']} on {beat.get('host')}"
