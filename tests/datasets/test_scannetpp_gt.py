"""Ground truth: the ScanNet++ segments_anno converter reproduces the toolkit (dropped segGroup 0 included)."""

from __future__ import annotations

import json

import numpy as np
import pytest

SEMANTIC = ["wall", "floor", "table", "chair", "lamp", "book"]
INSTANCE = ["table", "chair", "lamp", "book"]

MAPPING_CSV = """class,count,semantic_map_to,instance_map_to
wall,100,,
floor,90,,
table,80,,
desk,70,table,table
chair,60,,
lamp,50,,
book,40,,
bottle,30,None,None
"""

# 12 vertices in 8 segments; segment 99 of group 6 does not exist on the mesh
SEG_INDICES = [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 6]
GROUPS = [
    ("chair", [0]),  # 0: the first group: instance id 0, so the toolkit drops it
    ("desk", [1, 2]),  # 1: mapped to table, instance 1, 4 vertices
    ("wall", [3]),  # 2: a semantic-only class: no instance
    ("bottle", [4]),  # 3: mapped to None: ignored, but it still takes position 3
    ("lamp", [4]),  # 4: instance 4
    ("book", [2, 5]),  # 5: 3 vertices; on vertices 4, 5 it is smaller than the table
    ("chair", [1, 2, 99]),  # 6: 4 vertices, ties with the table on 2, 3 (first wins); third label on 4, 5
    ("ghost", [5]),  # 7: not in the mapping file: ignored
    ("chair", [2]),  # 8: vertices 4, 5 already carry 3 labels: not added, although it would be the smallest
    ("table", [6]),  # 9: instance 9
    ("lamp", [0, 3]),  # 10: 4 vertices; loses to the smaller group 0 on 0, 1 and to the wall on 6, 7
]
# worked out by hand from the toolkit's rules (see nvsmask3d/datasets/scannetpp/scannetpp_gt.py)
EXPECTED = [0, 0, 2001, 2001, 5005, 5005, 0, 0, 4004, 4004, 5005, 2009]


def _write_annotation(scans, seg=SEG_INDICES, groups=GROUPS):
    scans.mkdir(parents=True, exist_ok=True)
    (scans / "segments.json").write_text(json.dumps({"sceneId": "x", "segIndices": seg}))
    anno = {"sceneId": "x", "segGroups": [
        {"id": k, "objectId": k + 1, "label": label, "segments": segs, "obb": {}}
        for k, (label, segs) in enumerate(groups)
    ]}
    (scans / "segments_anno.json").write_text(json.dumps(anno))


def test_converter_reproduces_the_toolkit_on_a_hand_made_annotation(tmp_path):
    from nvsmask3d.datasets.scannetpp.scannetpp_gt import convert_scannetpp_annotation

    scans = tmp_path / "scans"
    _write_annotation(scans)
    (tmp_path / "map.csv").write_text(MAPPING_CSV)
    (tmp_path / "top.txt").write_text("\n".join(SEMANTIC) + "\n")
    (tmp_path / "inst.txt").write_text("\n".join(INSTANCE) + "\n")
    ids = convert_scannetpp_annotation(scans, tmp_path / "map.csv", tmp_path / "top.txt", tmp_path / "inst.txt",
                                       num_points=len(SEG_INDICES))
    assert ids.tolist() == EXPECTED
    # the first group is a real chair of two vertices: no chair instance survives anywhere
    assert not np.any(ids // 1000 == SEMANTIC.index("chair"))


def test_converter_rules_one_by_one():
    from nvsmask3d.datasets.scannetpp.scannetpp_gt import SegGroup, scannetpp_gt_from_annotation

    def gt(groups, seg, mapping=None):
        return scannetpp_gt_from_annotation(np.asarray(seg), [SegGroup(lab, np.asarray(s)) for lab, s in groups],
                                            SEMANTIC, INSTANCE, mapping).tolist()

    # group 0 is dropped, the same object as group 1 is kept (instance id = position, not objectId)
    assert gt([("table", [0]), ("table", [1])], [0, 1]) == [0, 2001]
    # an ignored group still counts as a position
    assert gt([("wall", [0]), ("nothing", [0]), ("book", [1])], [0, 1]) == [0, 5002]
    # overlap: smallest wins, even when it is not an instance class
    assert gt([("wall", [9]), ("table", [0, 1]), ("wall", [1])], [0, 0, 1]) == [2001, 2001, 0]
    # raw labels without a mapping are used directly; with one, unmapped labels are dropped
    assert gt([("wall", [9]), ("lamp", [0])], [0]) == [4001]
    assert gt([("wall", [9]), ("lamp", [0])], [0], mapping={"wall": "wall"}) == [0]


def test_mapping_csv_follows_filter_map_classes(tmp_path):
    from nvsmask3d.datasets.scannetpp.scannetpp_gt import read_benchmark_mapping_csv

    csv_path = tmp_path / "map_benchmark.csv"
    csv_path.write_text(
        "class,count,semantic_map_to,instance_map_to\n"
        "a,3,,\n"
        "b,2,None,\n"
        "c,1,x,\n"
        "d,,y,\n"  # no count: dropped by count >= thresh
        "e,NA,,\n"
        "f,0,,\n"
        "a,1,z,\n"  # a later explicit mapping overrides
        "c,1,,\n"  # a later empty one does not
        "NA,5,,\n"  # pandas reads this class as NaN: never matches a label
        "g,4,nan,\n"
    )
    assert read_benchmark_mapping_csv(csv_path) == {"a": "z", "c": "x", "f": "f", "g": "g"}
    as_pandas2 = read_benchmark_mapping_csv(csv_path, literal_none=False)
    assert as_pandas2 == {"a": "z", "b": "b", "c": "x", "f": "f", "g": "g"}
    assert read_benchmark_mapping_csv(csv_path, count_thresh=2) == {"a": "a", "g": "g"}


def test_fixture_annotation_converts_to_the_fixture_ground_truth(tiny_demo_root, tmp_path):
    from helpers.scannetpp_fixture import write_scannetpp_fixture

    from nvsmask3d.data.benchmark_io import read_ids, read_ignore
    from nvsmask3d.datasets.scannetpp.scannetpp_gt import convert_scannetpp_annotation

    fx = write_scannetpp_fixture(tiny_demo_root, tmp_path / "spp", render_depth=False)
    bench = fx.root / "metadata" / "semantic_benchmark"
    ids = convert_scannetpp_annotation(fx.scene_dir / "scans", bench / "map_benchmark.csv", num_points=fx.num_points)
    assert np.array_equal(ids, fx.gt)
    written = read_ids(fx.root / "ground_truth" / f"{fx.scene_id}.txt", fx.num_points)
    ignore = read_ignore(fx.scene_dir / "scans" / "mesh_aligned_0.05_mask.txt", fx.num_points)
    assert np.array_equal(written, ids) and ignore.dtype == bool and ignore[0] and not ignore[1]
    # 21 demo objects, all of instance classes, none is segGroup 0 (the room): 21 instances
    assert len(np.unique(ids[ids >= 1000])) == 21


def test_readers_reject_wrong_counts(tiny_demo_root, tmp_path):
    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.benchmark_io import read_ids, read_ignore
    from nvsmask3d.data.segment_annotation import read_segments_json

    path = tiny_demo_root / "ground_truth" / "demo.txt"
    ids = read_ids(path)
    assert ids.dtype == np.int64 and (ids[ids > 0] >= 1000).all()
    with pytest.raises(UserInputError, match=str(path)):
        read_ids(path, num_points=len(ids) + 1)
    mask = tmp_path / "mask.txt"
    mask.write_text("0\n5\n")
    assert read_ignore(mask, 6).tolist() == [True, False, False, False, False, True]
    with pytest.raises(UserInputError, match="mask.txt"):
        read_ignore(mask, 5)
    _write_annotation(tmp_path / "scans")
    with pytest.raises(UserInputError, match=r"segments.json: 12 segIndices, expected 13"):
        read_segments_json(tmp_path / "scans" / "segments.json", 13)
