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

The work is bounded too: at most :data:`MAX_ALIASES` aliases (``*id001``; nerfstudio writes a few, for the
optimiser class its optimisers share), nesting at most :data:`MAX_DEPTH` deep, and at most :data:`MAX_NODES` nodes
with every alias expanded, so an alias bomb (aliases of aliases, a billion nodes once ``repr`` or a deep copy
walks them) or a recursive alias is a ``yaml.composer.ComposerError`` before anything is built. The callers cap
the file's size (:data:`MAX_BYTES`).
"""

from __future__ import annotations

import dataclasses
import enum
import pathlib
from typing import Dict, Iterable, List, Set, Tuple

import yaml
from yaml.composer import ComposerError
from yaml.constructor import ConstructorError
from yaml.events import AliasEvent
from yaml.nodes import MappingNode, Node, SequenceNode

ALLOWED_MODULES: Tuple[str, ...] = ("nerfstudio", "nvsmask3d", "torch", "pathlib")
"""Top-level packages whose classes a run config may name."""


MAX_BYTES = 1 << 20
"""Largest run config read (nerfstudio writes about 8 KB)."""
MAX_ALIASES = 64
"""Most aliases (``*name``) a run config may hold (nerfstudio writes one per optimiser)."""
MAX_DEPTH = 64
"""Deepest nesting of a run config (nerfstudio's: about 6 levels)."""
MAX_NODES = 100_000
"""Most YAML nodes of a run config with every alias expanded (nerfstudio's: a few hundred)."""


def _children(node: Node) -> List[Node]:
    if isinstance(node, SequenceNode):
        return list(node.value)
    if isinstance(node, MappingNode):
        return [part for pair in node.value for part in pair]
    return []


def expanded_nodes(root: Node, limit: int = MAX_NODES) -> int:
    """How many nodes the document ``root`` has with every alias expanded (a shared node counts each time it is
    reached), counted without expanding anything (each shared node's count is kept); a ``ComposerError`` once the
    count passes ``limit`` or when an alias refers to a node that holds it (a recursive structure)."""
    sizes: Dict[int, int] = {}
    path: Set[int] = set()  # the nodes whose count is under way: the current node's ancestors
    stack: List[Tuple[Node, bool]] = [(root, False)]
    while stack:
        node, children_counted = stack.pop()
        key = id(node)
        if children_counted:
            path.discard(key)
            sizes[key] = 1 + sum(sizes[id(child)] for child in _children(node))
            if sizes[key] > limit:
                raise ComposerError(None, None, f"line {node.start_mark.line + 1}: more than {limit} nodes once its "
                                    "aliases are expanded (an alias bomb?); a run config has a few hundred")
            continue
        if key in sizes:
            continue
        path.add(key)
        stack.append((node, True))
        for child in _children(node):
            if id(child) in path:
                raise ComposerError(None, None, f"line {child.start_mark.line + 1}: a recursive alias (a node that "
                                    "holds itself); a run config has none")
            if id(child) not in sizes:
                stack.append((child, False))
    return sizes[id(root)]


def _allowed(module: str, extra: Iterable[str]) -> bool:
    roots = (*ALLOWED_MODULES, *extra)
    return any(module == root or module.startswith(root + ".") for root in roots)


class RunConfigLoader(yaml.Loader):
    """PyYAML's loader restricted to what a nerfstudio run config holds (see the module docstring)."""

    extra_modules: Tuple[str, ...] = ()
    """Further modules (with their submodules) whose classes may appear: the dataset plugins'."""

    def __init__(self, stream) -> None:
        super().__init__(stream)
        self._aliases = 0
        self._depth = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise ComposerError(None, None, f"line {event.start_mark.line + 1}: more than {MAX_ALIASES} aliases "
                                    "(*name); a run config has a few")
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise ComposerError(None, None, f"line {event.start_mark.line + 1}: nested more than {MAX_DEPTH} "
                                    "levels deep; a run config has a few")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_document(self):
        node = super().compose_document()
        if node is not None:
            expanded_nodes(node)
        return node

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
