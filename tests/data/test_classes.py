from __future__ import annotations

import pytest

from nvsmask3d.console import UserInputError
from nvsmask3d.data.classes import ClassList
from nvsmask3d.datasets.registry import get_class_list


def test_replica_48_classes_with_gt_ids():
    c = get_class_list("replica")
    assert len(c.names) == len(c.eval_names) == len(c) == 48
    assert c.eval_ids == c.ids
    assert c.name_to_id["basket"] == 3 and c.name_to_id["chair"] == 20 and c.id_to_name[80] == "table"
    assert not {"floor", "ceiling", "wall", "undefined"} & set(c.names)


def test_scannet_18_classes_with_nyu40_ids():
    c = get_class_list("scannet")
    assert c.eval_ids == (3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39)
    assert c.eval_names[0] == "cabinet" and c.eval_names[-1] == "otherfurniture"
    assert c.id_to_name[28] == "shower curtain"


def test_scannetpp_top100_ids_and_84_instance_classes():
    c = get_class_list("scannetpp")
    assert len(c.names) == 100 and c.ids == tuple(range(100))
    assert c.names[:4] == ("wall", "ceiling", "floor", "table")
    assert len(c.eval_names) == 84 and c.eval_names[0] == "table"
    assert c.name_to_id["table"] == 3 and c.eval_ids[0] == 3
    assert all(c.names[i] == n for i, n in zip(c.eval_ids, c.eval_names))
    excluded = set(c.names) - set(c.eval_names)
    assert len(excluded) == 16 and {"wall", "ceiling", "floor", "doorframe"} <= excluded


def test_unknown_list_and_bad_definitions():
    with pytest.raises(UserInputError, match="replica"):
        get_class_list("nyu")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ClassList("x", ("a", "b"), (1,), ("a",))
    with pytest.raises(ValueError):
        ClassList("x", ("a", "b"), (1, 2), ("c",))
