"""Class lists of the instance benchmarks: names, ground-truth label ids and the subset that is evaluated.

The lists are data files packaged in ``nvsmask3d/data/classes/`` (loaded with :mod:`importlib.resources`):

- ``replica``: the 48 Replica instance classes (OpenYOLO3D / OpenMask3D list) with their ground-truth label ids;
  all 48 are evaluated (floor, ceiling, wall and undefined are not in the list, hence void).
- ``scannetpp``: the ScanNet++ top-100 semantic classes, label id = 0-based line index in ``scannetpp_top100.txt``;
  the instance benchmark evaluates the 84 names of ``scannetpp_top100_instance.txt`` (in that file's order).
- ``scannet`` (also ``scannet20``): the 18 ScanNet v2 instance classes with their NYU40 ids, all evaluated (the
  benchmark's 20 NYU40 classes less wall and floor, ScanNet's own convention).
- ``scannet200``: ScanNet200's 200 classes (``scannet200_constants.py``: label ids of the ``id`` column of
  ``scannetv2-labels.combined.tsv``), 198 evaluated (all but wall and floor), with the head / common / tail split
  of ``scannet200_splits.py`` as :attr:`ClassList.groups` (docs/scannet.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import Dict, Literal, Tuple

from nvsmask3d.console import UserInputError

ClassListName = Literal["replica", "scannetpp", "scannet", "scannet20", "scannet200"]
CLASS_LIST_NAMES: Tuple[str, ...] = ("replica", "scannetpp", "scannet", "scannet20", "scannet200")


@dataclass(frozen=True)
class ClassList:
    """A benchmark's classes.

    ``names[i]`` has ground-truth label id ``ids[i]`` (ground truth per point is ``label_id * 1000 + instance``).
    ``eval_names`` / ``eval_ids`` are the classes the instance benchmark scores, in reporting order; every other
    label (and every label not listed at all) is void for the evaluation.
    """

    name: str
    """Which benchmark (``replica``, ``scannetpp`` or ``scannet``)."""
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


def _read_text(filename: str) -> str:
    return resources.files("nvsmask3d.data").joinpath("classes", filename).read_text(encoding="utf-8")


def _read_lines(filename: str) -> Tuple[str, ...]:
    return tuple(line.strip() for line in _read_text(filename).splitlines() if line.strip())


def _from_json(name: str, filename: str) -> ClassList:
    """A list from its JSON: ``classes`` ([{id, name}]), optionally ``not_evaluated`` (names in the label space the
    benchmark does not score) and ``groups`` ({group: [names]})."""
    doc = json.loads(_read_text(filename))
    names = tuple(str(e["name"]) for e in doc["classes"])
    ids = tuple(int(e["id"]) for e in doc["classes"])
    void = set(doc.get("not_evaluated", ()))
    groups = {str(g): tuple(str(n) for n in members) for g, members in doc.get("groups", {}).items()}
    return ClassList(name=name, names=names, ids=ids, eval_names=tuple(n for n in names if n not in void),
                     groups=groups)


@lru_cache(maxsize=None)
def get_class_list(name: ClassListName) -> ClassList:
    """The class list of a benchmark: ``"replica"`` (48), ``"scannetpp"`` (100, 84 evaluated), ``"scannet"`` or
    ``"scannet20"`` (18) or ``"scannet200"`` (200, 198 evaluated, head / common / tail groups)."""
    if name == "replica":
        return _from_json("replica", "replica.json")
    if name in ("scannet", "scannet20"):
        return _from_json(name, "scannet.json")
    if name == "scannet200":
        return _from_json("scannet200", "scannet200.json")
    if name == "scannetpp":
        semantic = _read_lines("scannetpp_top100.txt")
        instance = _read_lines("scannetpp_top100_instance.txt")
        return ClassList(name="scannetpp", names=semantic, ids=tuple(range(len(semantic))), eval_names=instance)
    raise UserInputError(f"unknown class list {name!r}: choose one of {', '.join(CLASS_LIST_NAMES)}")
