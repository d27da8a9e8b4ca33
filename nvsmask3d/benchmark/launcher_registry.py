"""The benchmark's launchers by name: what ``--launcher`` offers, its help, and the class each name starts.

One :class:`LauncherEntry` per launcher in :data:`LAUNCHERS` (name -> its one-line summary, its options dataclass and
its :class:`~nvsmask3d.benchmark.launchers.Launcher` class), so a new launcher is one entry
(:func:`register_launcher`): the command's ``--launcher`` choices and help are the registry's, the command builds
the chosen launcher from its entry, and a later command rebuilds the launcher of a job DIR/jobs.json records
(:func:`job_of`). Light on purpose: the ``nvsmask3d`` command declares its options from here without importing the
launchers (torch, submitit), which are imported when one is used; they do not import this module.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Type

from nvsmask3d.benchmark.files import JOBS_FILE, in_folder, read_json
from nvsmask3d.console import UserInputError
from nvsmask3d.settings.local import LocalOptions
from nvsmask3d.settings.slurm import SlurmOptions

#: A :class:`~nvsmask3d.benchmark.launchers.Launcher` (not imported here: the launchers import torch).
Launcher = Any


@dataclass(frozen=True)
class LauncherEntry:
    """One launcher of the registry."""

    name: str
    """Its ``--launcher`` name, as DIR/jobs.json records it (its class's ``name``)."""
    summary: str
    """What it does, in a few words: its part of ``--launcher``'s help."""
    options: Type[Any]
    """Its options dataclass. The command's option group of this name (``--slurm.*``; the local options without a
    prefix) holds its values; a launcher the command has no group for gets the dataclass's defaults."""
    load: Callable[[], Type[Launcher]]
    """Its launcher class, imported on use; the class is built from one ``options`` instance."""

    def build(self, options: Optional[Any] = None) -> Launcher:
        """The launcher, with these options (None: the options dataclass's defaults)."""
        return self.load()(options if options is not None else self.options())


def _launcher_class(name: str) -> Callable[[], Type[Launcher]]:
    def load() -> Type[Launcher]:  # on use: the launchers import torch (module docstring)
        return getattr(importlib.import_module("nvsmask3d.benchmark.launchers"), name)

    return load


LAUNCHERS: Dict[str, LauncherEntry] = {
    entry.name: entry
    for entry in (
        LauncherEntry("local", "worker processes on this machine", LocalOptions, _launcher_class("LocalLauncher")),
        LauncherEntry("slurm", "a SLURM job array with one job per scene", SlurmOptions,
                      _launcher_class("SlurmLauncher")),
    )
}
"""Every launcher by its ``--launcher`` name."""


def register_launcher(entry: LauncherEntry) -> None:
    """Add a launcher to the registry (a name already taken is a ValueError)."""
    if entry.name in LAUNCHERS:
        raise ValueError(f"a launcher named {entry.name!r} is registered already")
    LAUNCHERS[entry.name] = entry


def launcher_entry(name: str) -> LauncherEntry:
    """The registry's entry of ``--launcher NAME``; one line naming the registered launchers otherwise."""
    try:
        return LAUNCHERS[name]
    except KeyError:
        raise UserInputError(f"--launcher {name}: no such launcher (registered: {', '.join(LAUNCHERS)})") from None


def launcher_help() -> str:
    """``--launcher``'s help: every registered launcher and its summary."""
    return "; ".join(f"{e.name}: {e.summary}" for e in LAUNCHERS.values()) + "."


def launcher_choices() -> str:
    """``--launcher``'s metavar: the registered names."""
    return "{" + ",".join(LAUNCHERS) + "}"


def job_of(output: Path, scene: str, recorded_output: Optional[Path] = None) -> Optional[Any]:
    """The :class:`~nvsmask3d.benchmark.launchers.LaunchedJob` recorded for a scene in DIR/jobs.json, its launcher
    rebuilt from the registry by its recorded name, to ask its state (None when there is none to ask: no entry, a
    launcher not registered here, or one that cannot reattach); its files are read in ``output`` (see
    :func:`~nvsmask3d.benchmark.files.in_folder` for ``recorded_output``)."""
    record = read_json(Path(output) / JOBS_FILE) or {}
    entry = record.get("scenes", {}).get(scene)
    registered = LAUNCHERS.get(entry["launcher"]) if entry is not None else None
    if registered is None:
        return None
    from nvsmask3d.benchmark.launchers import LaunchedJob  # on use: the launchers import torch (module docstring)

    launcher = registered.build()
    job = launcher.reattach(in_folder(output, entry["stdout"], recorded_output).parent, entry["job_id"])
    return None if job is None else LaunchedJob(job, [scene], launcher)
