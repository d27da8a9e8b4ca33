"""What nvsmask3d owns on disk, and one writer per run folder (docs/layout.md#what-nvsmask3d-owns).

* Every folder nvsmask3d writes as a whole (an export's ``<scene>/``, an ``--export-predictions`` folder, a
  ``--save-prompts`` folder, a benchmark folder, a staging folder) carries :data:`MARKER`, a small JSON naming what
  wrote it: its kind, the command, the version, the host and process. Such a folder is replaced, or written into,
  only when it is new, empty, or carries the marker of the same kind (:func:`check_owned_folder`); anything else
  is the user's and is refused in one line, before any work.
* An output never goes where a user's data or runs live (:func:`check_output_place`): into a dataset folder a run
  reads, into a run's ``nerfstudio_models/``, or into a folder that holds runs (a ``config.yml`` below it).
* A staging folder records the process building in it (:func:`owned_staging`); the next writer into the same
  folder removes those whose process is gone (:func:`remove_stale_staging`).
* A run folder has one writer at a time (:func:`take_run_lock`): :data:`RUN_LOCK` holds the writer's host, pid
  and start time; it is stale when that process is gone on this host, when a SLURM job that was requeued finds its
  own earlier lock, or when a lock of another host has not been refreshed for :data:`LOCK_STALE_AFTER_S`.

Markers and locks are read as untrusted files: a link, an oversized or unreadable file is no marker.
"""

from __future__ import annotations

import atexit
import json
import os
import shutil
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Optional, Sequence

import psutil

import nvsmask3d
from nvsmask3d.console import UserInputError
from nvsmask3d.data.io import atomic_write_bytes, staging_directory

MARKER = ".nvsmask3d-owner.json"
"""The file in a folder nvsmask3d wrote that says so."""
RUN_LOCK = ".nvsmask3d-writer.json"
"""The lock file in a run folder while a writer (``ns-train nvsmask3d``) has it."""

EXPORT = "export"
"""Kind of an ``nvsmask3d export`` scene folder, ``OUTPUT/<scene>/``."""
PREDICTIONS = "predictions"
"""Kind of an ``--export-predictions`` folder (benchmark-format predictions of one or more scenes)."""
FEATURES = "features"
"""Kind of an ``--export-features`` folder (``<scene>_features.npy`` and ``.json`` of one or more scenes)."""
PROMPTS = "prompts"
"""Kind of a ``--save-prompts`` folder (contact sheets, ``DIR/<scene>/proposal_<id>.png``)."""
BENCHMARK = "benchmark"
"""Kind of an ``nvsmask3d benchmark`` folder."""
STAGING = "staging"
"""Kind of a staging folder, in which files are built before they are moved into place."""

_MAX_BYTES = 1 << 16
"""A marker or lock file larger than this is not one of ours."""
RUN_SEARCH_DEPTH = 6
"""How deep below an output folder a run's ``config.yml`` is looked for (ns-train's runs sit 3 levels below its
``--output-dir``, a benchmark's 6 below its folder)."""
LOCK_REFRESH_S = 30.0
"""Seconds between two refreshes of a held run lock (its modification time)."""
LOCK_STALE_AFTER_S = 300.0
"""A run lock of another host not refreshed for this long (seconds) is stale: its writer is gone."""


# ----------------------------------------------------------------------------------------------------------------
# Processes
# ----------------------------------------------------------------------------------------------------------------


def host() -> str:
    """This machine's name, as the markers and locks record it."""
    return os.uname().nodename


def start_time(pid: int) -> Optional[float]:
    """The process's start time (psutil's create_time), None when there is no such process."""
    try:
        return psutil.Process(pid).create_time()
    except psutil.Error:
        return None


def process_alive(pid: int, started: Optional[float] = None) -> bool:
    """Whether process ``pid`` runs (a zombie does not); with ``started``, only if it is the process that started
    then (not a later one that got the same pid)."""
    try:
        proc = psutil.Process(pid)
        if proc.status() == psutil.STATUS_ZOMBIE:
            return False
        return started is None or abs(proc.create_time() - started) < 1.0
    except psutil.Error:
        return False


def this_process() -> Dict[str, Any]:
    """Host, pid and start time of this process, and its SLURM job (None outside SLURM)."""
    pid = os.getpid()
    job = os.environ.get("SLURM_JOB_ID")
    if job and os.environ.get("SLURM_ARRAY_TASK_ID"):
        job = f"{os.environ.get('SLURM_ARRAY_JOB_ID', job)}_{os.environ['SLURM_ARRAY_TASK_ID']}"
    return {"host": host(), "pid": pid, "pid_started": start_time(pid), "job_id": job or None}


def _gone(record: Dict[str, Any], age_s: float) -> bool:
    """Whether the process a marker or lock names is gone: on this host, its pid (with its start time) no longer
    runs; elsewhere, a lock of the same SLURM job (requeued since) or one not refreshed for a long time."""
    me = this_process()
    pid = record.get("pid")
    if not isinstance(pid, int):
        return False
    if record.get("host") == me["host"]:
        started = record.get("pid_started")
        return not process_alive(pid, started if isinstance(started, (int, float)) else None)
    if me["job_id"] is not None and record.get("job_id") == me["job_id"]:
        return True
    return age_s > LOCK_STALE_AFTER_S


# ----------------------------------------------------------------------------------------------------------------
# Markers
# ----------------------------------------------------------------------------------------------------------------


def _read_record(path: Path) -> Optional[Dict[str, Any]]:
    """The JSON object of one of our small files, or None (absent, a link, too large, unreadable, not ours)."""
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > _MAX_BYTES:
            return None
        record = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("written_by") != "nvsmask3d":
        return None
    return record


def read_marker(folder: Path) -> Optional[Dict[str, Any]]:
    """The marker of ``folder`` (kind, command, version, host, pid, time), or None when it has none."""
    record = _read_record(Path(folder) / MARKER)
    return record if record is not None and isinstance(record.get("kind"), str) else None


def owner_kind(folder: Path) -> Optional[str]:
    """The kind of the marker of ``folder``; None for a folder nvsmask3d did not mark."""
    marker = read_marker(folder)
    return None if marker is None else marker["kind"]


def write_marker(folder: Path, kind: str, command: str) -> Path:
    """Mark ``folder`` (it must exist) as written by ``command`` (``nvsmask3d export``), of ``kind``, atomically."""
    record = {"written_by": "nvsmask3d", "kind": kind, "command": command, "version": nvsmask3d.__version__,
              **this_process(), "time": time.time()}
    path = Path(folder) / MARKER
    atomic_write_bytes(path, json.dumps(record, indent=2).encode())
    return path


def mark_folder(folder: Path, kind: str, command: str) -> None:
    """Create ``folder`` when absent and mark it, unless it carries the marker of ``kind`` already."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if owner_kind(folder) != kind:
        write_marker(folder, kind, command)


def check_owned_folder(folder: Path, kind: str, command: str, option: str, given: Optional[Path] = None,
                       allowed: Optional[Iterable[str]] = None) -> None:
    """Refuse, in one line, to write into or replace ``folder`` unless it is absent, empty, or marked ``kind``
    (and then holds only the ``allowed`` names, when given: a file a user added to it is not replaced).

    Args:
        folder: the folder ``command`` would replace or write into.
        kind: the marker kind it must carry (:data:`EXPORT`, :data:`PREDICTIONS`, ...).
        command: what writes it, for the message (``nvsmask3d export``).
        option: the option that names it (``--output``), for the message.
        given: the path the user passed, when ``folder`` is derived from it (``OUTPUT/<scene>``).
    """
    folder = Path(folder)
    named = f"{option} {given if given is not None else folder}"
    fix = f"pass another {option}, or move it away"
    if not folder.exists() and not folder.is_symlink():
        return
    if not folder.is_dir():
        raise UserInputError(f"{named}: {folder} is a file that {command} did not write; {fix}")
    try:
        names = sorted(p.name for p in folder.iterdir())
    except OSError as err:
        raise UserInputError(f"{named}: {folder} cannot be listed ({err.strerror}); {fix}") from None
    if not names:
        return
    marker = read_marker(folder)
    if marker is None:
        raise UserInputError(f"{named}: {folder} was not written by {command} (it has no {MARKER}), so it is not "
                             f"written over; {fix}")
    if marker["kind"] != kind:
        raise UserInputError(f"{named}: {folder} is a {marker['kind']} folder of {marker.get('command')}, not one of "
                             f"{command}, so it is not written over; {fix}")
    if allowed is not None:
        extra = [n for n in names if n not in set(allowed) | {MARKER}]
        if extra:
            more = f" and {len(extra) - 1} more" if len(extra) > 1 else ""
            raise UserInputError(f"{named}: {folder} holds {extra[0]}{more}, which {command} did not write, so it is "
                                 f"not replaced; {fix}")


# ----------------------------------------------------------------------------------------------------------------
# Where outputs may go
# ----------------------------------------------------------------------------------------------------------------


def _real(path: os.PathLike | str) -> Path:
    return Path(os.path.realpath(path))


def run_data_path(config: Any) -> Optional[Path]:
    """The data folder a run config's dataparser reads (the datamanager's ``--data`` wins, as when it loads)."""
    datamanager = getattr(getattr(config, "pipeline", None), "datamanager", None)
    data = getattr(datamanager, "data", None) or getattr(getattr(datamanager, "dataparser", None), "data", None)
    return Path(data) if data is not None else None


def _is_run_folder(folder: Path) -> bool:
    return (folder / "config.yml").is_file()


def run_below(folder: Path, depth: int = RUN_SEARCH_DEPTH) -> Optional[Path]:
    """The shallowest run folder (one holding ``config.yml``) at or below ``folder``, ``depth`` levels at most
    (hidden folders and checkpoint folders are not searched); None when there is none."""
    level = [Path(folder)]
    for _ in range(depth + 1):
        found = next((f for f in level if _is_run_folder(f)), None)
        if found is not None:
            return found
        below = []
        for f in level:
            try:
                entries = sorted(os.scandir(f), key=lambda e: e.name)
            except OSError:
                continue
            below += [Path(e.path) for e in entries if e.is_dir(follow_symlinks=False)
                      and not e.name.startswith(".") and e.name != "nerfstudio_models"]
        if not below:
            return None
        level = below
    return None


def check_output_place(path: Path, option: str, data_paths: Sequence[Optional[Path]] = (),
                       is_file: bool = False, among_runs: bool = True) -> None:
    """Refuse, in one line, an output at ``path`` that would land among a user's data or runs: inside (or being)
    one of the ``data_paths`` (the dataset folders the runs read), inside a run's ``nerfstudio_models/``
    (nerfstudio reads every name there as a checkpoint), a run's own ``config.yml``, or, for a folder (and
    ``among_runs``), one that holds runs (a ``config.yml`` at or below it). A folder below a run folder otherwise
    is fine (the demo exports into ``<run>/exports``)."""
    real = _real(path)
    for data in data_paths:
        if data is None:
            continue
        base = _real(data)
        if real == base or base in real.parents:
            raise UserInputError(f"{option} {path}: inside the dataset folder {data} that the run reads, whose files "
                                 "are not written over; pass a path outside it")
    for folder in (real, *real.parents):
        if folder.name == "nerfstudio_models" and _is_run_folder(folder.parent):
            raise UserInputError(f"{option} {path}: inside the checkpoint folder {folder} of a run (nerfstudio reads "
                                 "every file there as a checkpoint); pass a path outside it")
    if is_file:
        if real.name == "config.yml" and (real.parent / "nerfstudio_models").is_dir():
            raise UserInputError(f"{option} {path}: the config.yml of a run; pass another file name")
        return
    run = run_below(real) if among_runs and real.is_dir() else None
    if run is not None:
        shown = Path(path) / run.relative_to(real) if run != real else Path(path)
        raise UserInputError(f"{option} {path}: holds the run {shown} (its config.yml), which an output must not "
                             "mix with; pass a folder of its own")


# ----------------------------------------------------------------------------------------------------------------
# Staging folders
# ----------------------------------------------------------------------------------------------------------------


@contextmanager
def owned_staging(parent: Path, prefix: str, command: str) -> Iterator[Path]:
    """:func:`~nvsmask3d.data.io.staging_directory`, marked with this process: should the process be killed, the
    next writer into ``parent`` knows the folder is ours and that its writer is gone (:func:`remove_stale_staging`)."""
    with staging_directory(parent, prefix) as folder:
        write_marker(folder, STAGING, command)
        yield folder


def remove_stale_staging(parent: Path, prefix: str) -> List[Path]:
    """Remove the staging folders named ``prefix*`` in ``parent`` that nvsmask3d marked and whose process is gone;
    returns them. A staging folder another process still builds in, or one without our marker, is left alone."""
    removed = []
    try:
        entries = [p for p in Path(parent).iterdir() if p.name.startswith(prefix)]
    except OSError:
        return removed
    for entry in sorted(entries):
        if entry.is_symlink() or not entry.is_dir():
            continue
        marker = read_marker(entry)
        if marker is None or marker["kind"] != STAGING:
            continue
        if _gone(marker, time.time() - float(marker.get("time") or 0.0)):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


# ----------------------------------------------------------------------------------------------------------------
# One writer per run folder
# ----------------------------------------------------------------------------------------------------------------

_held: Dict[Path, str] = {}
"""Run locks this process holds: lock file → its token."""
_held_guard = threading.Lock()


def read_run_lock(folder: Path) -> Optional[Dict[str, Any]]:
    """The run lock of ``folder`` (host, pid, pid_started, started, command, token), or None when it has none."""
    return _read_record(Path(folder) / RUN_LOCK)


def _is_process(record: Dict[str, Any], pid: int) -> bool:
    """Whether ``record`` names process ``pid`` of this host (the one running now, not an earlier one that had
    the same pid)."""
    started = record.get("pid_started")
    return (record.get("host") == host() and record.get("pid") == pid
            and isinstance(started, (int, float)) and process_alive(pid, started))


def _describe(lock: Dict[str, Any]) -> str:
    started = lock.get("started")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started)) if isinstance(started, (int, float)) else "?"
    job = f", SLURM job {lock['job_id']}" if lock.get("job_id") else ""
    return f"{lock.get('command', 'a writer')} (pid {lock.get('pid')} on {lock.get('host')}{job}, since {when})"


def _lock_age(path: Path) -> float:
    try:
        return time.time() - path.stat().st_mtime
    except OSError:
        return 0.0


def _take_over(path: Path, stale: Dict[str, Any]) -> None:
    """Move a stale lock out of the way; should another process have replaced it meanwhile, put that one back."""
    aside = path.with_name(f"{path.name}.stale-{uuid.uuid4().hex[:8]}")
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return
    moved = _read_record(aside)
    if moved is not None and moved.get("token") != stale.get("token"):
        try:
            os.link(aside, path)  # a live lock, taken after we read the stale one: back where it was
        except OSError:
            pass
    aside.unlink(missing_ok=True)


def take_run_lock(folder: Path, command: str, accept_parent: bool = False) -> Path:
    """Become the one writer of the run ``folder`` (created): write :data:`RUN_LOCK` (host, pid, start time) with
    an exclusive create, or refuse in one line while another process holds it. A lock this process holds already
    is kept (with ``accept_parent``, also one held by the parent process: the launcher of the DDP ranks); a stale
    one (see the module docstring) is taken over. The lock is refreshed while held and released at exit (or by
    :func:`release_run_lock`). Returns the lock file."""
    folder = Path(folder)
    path = folder / RUN_LOCK
    folder.mkdir(parents=True, exist_ok=True)
    me = this_process()
    for _ in range(8):
        with _held_guard:
            if path in _held and (read_run_lock(folder) or {}).get("token") == _held[path]:
                return path
        token = uuid.uuid4().hex
        record = {"written_by": "nvsmask3d", "command": command, **me, "started": time.time(), "token": token}
        try:
            fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            holder = read_run_lock(folder)
            if holder is None:  # being written this instant, or not ours: look again, then refuse
                time.sleep(0.05)
                holder = read_run_lock(folder)
                if holder is None:
                    raise UserInputError(f"{folder}: {RUN_LOCK} is not a lock nvsmask3d wrote; remove it if no "
                                         "ns-train writes this run") from None
            if _is_process(holder, me["pid"]) or (accept_parent and _is_process(holder, os.getppid())):
                with _held_guard:
                    _held.setdefault(path, holder.get("token"))
                return path
            if _gone(holder, _lock_age(path)):
                _take_over(path, holder)
                continue
            raise UserInputError(
                f"{folder}: another writer has this run, {_describe(holder)}; wait for it to end, or pick another "
                "--timestamp / --output-dir") from None
        with os.fdopen(fd, "wb") as handle:
            handle.write(json.dumps(record, indent=2).encode())
            handle.flush()
            os.fsync(handle.fileno())
        with _held_guard:
            _held[path] = token
        _start_refresher()
        return path
    raise UserInputError(f"{folder}: its run lock {RUN_LOCK} keeps changing hands; another writer has this run")


def holds_run_lock(folder: Path) -> bool:
    """Whether this process holds the run lock of ``folder``."""
    path = Path(folder) / RUN_LOCK
    with _held_guard:
        return path in _held and (read_run_lock(folder) or {}).get("token") == _held[path]


def release_run_lock(folder: Path) -> None:
    """Remove the run lock of ``folder`` when this process holds it (a lock taken over by another is left)."""
    path = Path(folder) / RUN_LOCK
    with _held_guard:
        token = _held.pop(path, None)
        if token is not None and (read_run_lock(folder) or {}).get("token") == token:
            path.unlink(missing_ok=True)


def _release_all() -> None:
    for path in list(_held):
        release_run_lock(path.parent)


atexit.register(_release_all)

_refresher: Optional[threading.Thread] = None


def _start_refresher() -> None:
    """Refresh the held locks' modification time from a daemon thread (what tells another host it is alive)."""
    global _refresher
    if _refresher is not None and _refresher.is_alive():
        return

    def refresh() -> None:
        while True:
            time.sleep(LOCK_REFRESH_S)
            with _held_guard:
                held = list(_held)
            for path in held:
                try:
                    os.utime(path)
                except OSError:  # released meanwhile, or an unreachable disk: the next round tries again
                    pass

    _refresher = threading.Thread(target=refresh, name="run-lock-refresh", daemon=True)
    _refresher.start()
