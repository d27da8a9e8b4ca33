"""Old module paths that still import: run configs (``config.yml``) written by earlier versions name their classes by
module path (``!!python/object:nvsmask3d.data.replica.ReplicaDataParserConfig``), and those runs must still load in
``nvsmask3d eval``, ``ns-viewer`` and ``ns-eval``. Importing an old path gives the module that lives at the new one.

Installed once by ``nvsmask3d/__init__.py``; costs a dict lookup per import of an ``nvsmask3d`` module.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from typing import Dict

MOVED: Dict[str, str] = {
    "nvsmask3d.data.dataparser_base": "nvsmask3d.datasets.base",
    "nvsmask3d.data.replica": "nvsmask3d.datasets.replica.dataparser",
    "nvsmask3d.data.scannetpp": "nvsmask3d.datasets.scannetpp.dataparser",
    "nvsmask3d.data.scannetpp_io": "nvsmask3d.datasets.scannetpp.scannetpp_io",
    "nvsmask3d.data.scannetpp_depth": "nvsmask3d.datasets.scannetpp.scannetpp_depth",
    "nvsmask3d.data.scannetpp_gt": "nvsmask3d.datasets.scannetpp.scannetpp_gt",
}
"""Old module path -> where the module lives now."""


class _Alias(importlib.abc.Loader):
    """Loads an old path as the module at its new path (the same object, so classes compare equal)."""

    def __init__(self, target: str) -> None:
        self.target = target

    def create_module(self, spec):
        return importlib.import_module(self.target)

    def exec_module(self, module) -> None:  # already executed under its new name
        pass


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """Finds the old paths of :data:`MOVED`."""

    def find_spec(self, fullname, path=None, target=None):
        new = MOVED.get(fullname)
        return None if new is None else importlib.util.spec_from_loader(fullname, _Alias(new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())
