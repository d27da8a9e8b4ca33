"""Folders' checksums, and other processes that hold a run lock or a staging folder (live, or killed)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Dict

import nvsmask3d

REPO = Path(nvsmask3d.__file__).resolve().parents[1]


def checksums(folder: Path) -> Dict[str, str]:
    """Every entry under ``folder`` (hidden ones included), relative: a file's sha256, a folder's ``<dir>``, a link's
    target."""
    out = {}
    for path in sorted(Path(folder).rglob("*")):
        rel = str(path.relative_to(folder))
        if path.is_symlink():
            out[rel] = f"-> {os.readlink(path)}"
        elif path.is_dir():
            out[rel] = "<dir>"
        else:
            out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def env() -> dict:
    """This checkout's package first on the path, unbuffered output, no hub."""
    return {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "PYTHONUNBUFFERED": "1", "HF_HUB_OFFLINE": "1", "COLUMNS": "200"}


def holding(code: str) -> subprocess.Popen:
    """A Python child that runs ``code`` (which takes a lock or enters a staging folder), says ``ready`` and then
    holds on until its stdin closes; returned once it has said so."""
    script = textwrap.dedent(code) + "\nprint('ready', flush=True)\nimport sys\nsys.stdin.read()\n"
    proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env())
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        raise AssertionError(f"the child did not get ready: {line}{proc.stderr.read()}")
    return proc


def kill(proc: subprocess.Popen) -> None:
    """SIGKILL ``proc`` (nothing of it runs at exit) and reap it."""
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)


def lock_taken_by_child(run_dir: Path) -> subprocess.Popen:
    """A child process that holds the run lock of ``run_dir``, as a running ``ns-train nvsmask3d`` does."""
    return holding(f"""
        from pathlib import Path
        from nvsmask3d.data.ownership import take_run_lock
        take_run_lock(Path({str(run_dir)!r}), "ns-train nvsmask3d")
    """)


def staging_of_child(out_dir: Path, prefix: str, partial: str, command: str = "nvsmask3d export") -> subprocess.Popen:
    """A child process building an export in a staging folder ``prefix*`` of ``out_dir``, as ``command`` does, that
    has written the file ``partial`` (a relative path) so far."""
    return holding(f"""
        from pathlib import Path
        from nvsmask3d.data.ownership import owned_staging
        building = owned_staging(Path({str(out_dir)!r}), {prefix!r}, {command!r})  # kept: its exit removes it
        staging = building.__enter__()
        (staging / {partial!r}).parent.mkdir(parents=True, exist_ok=True)
        (staging / {partial!r}).write_bytes(b"ply\\nformat binary_little_endian 1.0\\n")
    """)
