"""The benchmark folder's small files: atomic JSON, every scene's status, the log paths, a log's last error line.

Everything a scene produces lives under the benchmark folder ``DIR`` (see :mod:`nvsmask3d.benchmark.spec` for the
layout). Status and result files are written atomically (``data.io.atomic_open``), so a reader never sees half a
file and a job killed mid-write leaves the previous version.
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path
from typing import Any, Dict, Optional

from nvsmask3d.data.io import atomic_open

STAGES = ("queued", "training", "evaluating", "done", "failed")
JOBS_FILE = "jobs.json"
"""DIR/jobs.json: scene -> the launcher (its name), job id and log files of its job (the launchers write it)."""
"""The stages a scene's status goes through."""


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


def relative_to_folder(output: Path, path: Path) -> str:
    """``path`` as recorded in the folder's files: relative to the benchmark folder when inside it (so a copied or
    moved folder still finds it), else absolute."""
    try:
        return Path(path).relative_to(output).as_posix()
    except ValueError:
        return str(path)


def in_folder(output: Path, recorded: str, recorded_output: Optional[Path] = None) -> Path:
    """A path recorded by :func:`relative_to_folder`, in the folder ``output``: relative ones under it; absolute
    ones (folders written by earlier versions) moved under it when they were under ``recorded_output`` (where the
    folder was then), else as they are."""
    p = Path(recorded)
    if not p.is_absolute():
        return Path(output) / p
    if recorded_output is not None:
        try:
            return Path(output) / p.relative_to(recorded_output)
        except ValueError:
            pass
    return p


def log_dir(output: Path, scene: str) -> Path:
    """``DIR/logs/<scene>/``: the worker's log and, on SLURM, links to the job's own logs."""
    return Path(output) / "logs" / scene


def worker_log(output: Path, scene: str) -> Path:
    """``DIR/logs/<scene>/worker.log``: everything the worker printed for the scene."""
    return log_dir(output, scene) / "worker.log"


def status_path(output: Path, scene: str) -> Path:
    """``DIR/scenes/<scene>/status.json``."""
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


_VERDICT = re.compile(r"\*\*\* (JOB|STEP) .*\*\*\*|oom[-_ ]kill|OUT_OF_MEMORY|Out of memory", re.IGNORECASE)
_ERROR = re.compile(r"^([A-Za-z_][\w.]*(Error|Exception|Interrupt)\b|.*\b(error|ERROR|Killed|TIMEOUT)\b)")


def last_error_line(path: Path, max_bytes: int = 65536) -> Optional[str]:
    """The most telling error line of a log's end: the scheduler's verdict (slurmstepd's ``*** JOB ... CANCELLED``,
    an out-of-memory kill), else the last Python exception or error line, else the last non-empty line; None when
    the log is empty or absent."""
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
    for pattern in (_VERDICT, _ERROR):
        for line in reversed(lines):
            if pattern.search(line):
                return line
    return lines[-1]
