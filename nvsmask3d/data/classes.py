"""Class lists of the instance benchmarks: names, ground-truth label ids and the subset that is evaluated.

This is the dataset-free core: :class:`ClassList` and :class:`ClassListFiles`, the packaged files one list is read
from. Each dataset's profile (:mod:`nvsmask3d.datasets`) names its lists and their files, which lie beside the
dataset's code; :func:`nvsmask3d.datasets.registry.get_class_list` finds a list by name among the registered
profiles. Two file forms:

- JSON: ``classes`` ([{id, name}]), optionally ``not_evaluated`` (names of the label space the benchmark does not
  score) and ``groups`` ({group: [names]}, e.g. ScanNet200's head / common / tail);
- text: one class name per line, label id = 0-based line index, with a second text file naming the evaluated
  classes in reporting order (ScanNet++'s ``top100.txt`` and ``top100_instance.txt``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Dict, Optional, Tuple


@dataclass(frozen=True)
class ClassList:
    """A benchmark's classes.

    ``names[i]`` has ground-truth label id ``ids[i]`` (ground truth per point is ``label_id * 1000 + instance``).
    ``eval_names`` / ``eval_ids`` are the classes the instance benchmark scores, in reporting order; every other
    label (and every label not listed at all) is void for the evaluation.
    """

    name: str
    """The list's name (the ``class_list`` of a dataset's defaults)."""
    names: Tuple[str, ...]
    """All class names of the label space, in id-list order."""
    ids: Tuple[int, ...]
    """Ground-truth label id of each of ``names``."""
    eval_names: Tuple[str, ...]
    """Names of the evaluated classes (a subset of ``names``), in reporting order."""
    groups: Dict[str, Tuple[str, ...]] = field(default_factory=dict, hash=False)
    """Named subsets of the classes reported beside the overall AP (ScanNet200: ``head``, ``common``, ``tail``),
    each in class-list order; empty for lists without such a split. Only a group's evaluated classes are scored."""
    eval_ids: Tuple[int, ...] = field(init=False)
    """Label ids of ``eval_names``."""

    def __post_init__(self) -> None:
        if len(self.names) != len(self.ids):
            raise ValueError(f"class list {self.name}: {len(self.names)} names but {len(self.ids)} ids")
        if len(set(self.names)) != len(self.names) or len(set(self.ids)) != len(self.ids):
            raise ValueError(f"class list {self.name}: names and ids must be unique")
        lookup = dict(zip(self.names, self.ids))
        missing = [n for n in self.eval_names if n not in lookup]
        if missing:
            raise ValueError(f"class list {self.name}: evaluated classes {missing} are not in the label space")
        if len(set(self.eval_names)) != len(self.eval_names):
            raise ValueError(f"class list {self.name}: evaluated classes must be unique")
        object.__setattr__(self, "eval_ids", tuple(int(lookup[n]) for n in self.eval_names))
        for group, members in self.groups.items():
            unknown = [n for n in members if n not in lookup]
            if unknown:
                raise ValueError(f"class list {self.name}: group {group} names classes {unknown} not in the label space")

    @property
    def id_to_name(self) -> Dict[int, str]:
        """Label id → name over the whole label space."""
        return dict(zip(self.ids, self.names))

    @property
    def name_to_id(self) -> Dict[str, int]:
        """Name → label id over the whole label space."""
        return dict(zip(self.names, self.ids))

    def __len__(self) -> int:
        return len(self.eval_names)


@dataclass(frozen=True)
class ClassListFiles:
    """Where one packaged class list is read from: files of a package (a dataset's folder)."""

    package: str
    """The package holding the files (read with :mod:`importlib.resources`), e.g. ``nvsmask3d.datasets.replica``."""
    labels: str
    """The label space: a ``.json`` file (see the module docstring) or a ``.txt`` file (one name per line, id = line
    index)."""
    evaluated: Optional[str] = None
    """A ``.txt`` file naming the evaluated classes in reporting order; None: every class of ``labels`` less its
    ``not_evaluated``."""

    def read(self, filename: str) -> str:
        """The text of one of the files."""
        return resources.files(self.package).joinpath(filename).read_text(encoding="utf-8")

    def load(self, name: str) -> ClassList:
        """The list, named ``name``."""
        if self.labels.endswith(".json"):
            doc = json.loads(self.read(self.labels))
            names = tuple(str(e["name"]) for e in doc["classes"])
            ids = tuple(int(e["id"]) for e in doc["classes"])
            void = set(doc.get("not_evaluated", ()))
            groups = {str(g): tuple(str(n) for n in members) for g, members in doc.get("groups", {}).items()}
        else:
            names = _lines(self.read(self.labels))
            ids, void, groups = tuple(range(len(names))), set(), {}
        evaluated = _lines(self.read(self.evaluated)) if self.evaluated else tuple(n for n in names if n not in void)
        return ClassList(name=name, names=names, ids=ids, eval_names=evaluated, groups=groups)


def _lines(text: str) -> Tuple[str, ...]:
    return tuple(line.strip() for line in text.splitlines() if line.strip())
