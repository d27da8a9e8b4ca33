"""Reading a run's ``config.yml`` without running what it names.

nerfstudio writes the run config with PyYAML's python tags (``!!python/object:...``, ``!!python/name:...``,
``!!python/object/apply:...``), and PyYAML's full loader imports any module and calls any callable such a tag names:
a config.yml from a colleague or a download could run code (``!!python/object/apply:os.system [...]``). This loader
constructs only what a nerfstudio run config holds:

- classes (``python/name``) of the allowed modules: nerfstudio, nvsmask3d, torch, pathlib and the modules of
  registered dataset plugins;
- instances (``python/object``) of dataclasses of those modules, made without calling anything (PyYAML creates
  them with ``__new__`` and sets their fields);
- calls (``python/object/apply``, ``python/object/new``) only of path and enum classes (``PosixPath('…')``,
  ``EventName('…')``).

Anything else is a ``yaml.constructor.ConstructorError`` naming the tag, before the module is imported.
"""

from __future__ import annotations

import dataclasses
import enum
import pathlib
from typing import Iterable, Tuple

import yaml
from yaml.constructor import ConstructorError

ALLOWED_MODULES: Tuple[str, ...] = ("nerfstudio", "nvsmask3d", "torch", "pathlib")
"""Top-level packages whose classes a run config may name."""


def _allowed(module: str, extra: Iterable[str]) -> bool:
    roots = (*ALLOWED_MODULES, *extra)
    return any(module == root or module.startswith(root + ".") for root in roots)


class RunConfigLoader(yaml.Loader):
    """PyYAML's loader restricted to what a nerfstudio run config holds (see the module docstring)."""

    extra_modules: Tuple[str, ...] = ()
    """Further modules (with their submodules) whose classes may appear: the dataset plugins'."""

    def find_python_module(self, name, mark, unsafe=False):
        raise ConstructorError(None, None, f"!!python/module:{name} is not allowed in a run config", mark)

    def find_python_name(self, name, mark, unsafe=False):
        module = name.rpartition(".")[0] if "." in name else "builtins"
        if not _allowed(module, self.extra_modules):
            raise ConstructorError(None, None, f"{name}: not a class of nerfstudio or nvsmask3d, not loaded", mark)
        obj = super().find_python_name(name, mark)
        if not isinstance(obj, type):
            raise ConstructorError(None, None, f"{name}: not a class, not loaded", mark)
        return obj

    def make_python_instance(self, suffix, node, args=None, kwds=None, newobj=False):
        cls = self.find_python_name(suffix, node.start_mark)
        calls = not newobj or bool(args) or bool(kwds)
        if calls and not issubclass(cls, (pathlib.PurePath, enum.Enum)):
            raise ConstructorError(None, None, f"{suffix}: only paths and enum values are built by a call", node.start_mark)
        if not calls and not dataclasses.is_dataclass(cls):
            raise ConstructorError(None, None, f"{suffix}: not a config dataclass, not loaded", node.start_mark)
        return super().make_python_instance(suffix, node, args, kwds, newobj)


def load_run_config_text(text: str, extra_modules: Iterable[str] = ()):
    """The object of a run config's YAML text, with :class:`RunConfigLoader`."""
    loader = type("RunConfigLoaderWith", (RunConfigLoader,), {"extra_modules": tuple(extra_modules)})
    return yaml.load(text, Loader=loader)
