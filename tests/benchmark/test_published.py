"""The published rows: docs/benchmark.md's table is nvsmask3d/benchmark/published.py, row by row."""

from __future__ import annotations

from pathlib import Path
from typing import List, Tuple

from nvsmask3d.benchmark.grid import TABLES
from nvsmask3d.benchmark.published import PUBLISHED, TABLE_NUMBERS, published_rows

DOC = Path(__file__).resolve().parents[2] / "docs" / "benchmark.md"


def doc_rows() -> List[Tuple[str, ...]]:
    """docs/benchmark.md's published table: (dataset, table number, row, AP, AP50, AP25, source) per line."""
    body = DOC.read_text(encoding="utf-8").split("<!-- published-table -->")[1].split("<!-- /published-table -->")[0]
    lines = [[c.strip() for c in line.strip().strip("|").split("|")] for line in body.strip().splitlines()]
    assert lines[0] == ["dataset", "table", "row", "AP", "AP50", "AP25", "source"]
    return [tuple(r) for r in lines[2:]]


def test_the_docs_table_is_the_module_row_by_row() -> None:
    def cell(v):
        return "–" if v is None else f"{v:.1f}"

    expected = [(r.dataset, str(TABLE_NUMBERS[r.table]), r.label, cell(r.ap), cell(r.ap50), cell(r.ap25), r.source)
                for r in PUBLISHED]
    assert doc_rows() == expected


def test_the_headline_rows_are_the_papers_table1() -> None:
    """The paper's Table 1 rows of NVSMask3D and OpenMask3D (AP / AP50 / AP25 in %)."""
    paper = [r for r in PUBLISHED if r.dataset in ("replica", "scannetpp")]
    t1 = {(r.dataset, r.name): (r.ap, r.ap50, r.ap25) for r in paper if r.table == "table1"}
    assert t1 == {
        ("replica", "OpenScene"): (10.9, 15.6, 17.3),
        ("replica", "OpenMask3D"): (13.1, 18.4, 24.2),
        ("replica", "Open3DIS (only 3D)"): (14.9, 18.8, 23.6),
        ("replica", "OpenMask3D†"): (14.9, 18.9, 22.5),
        ("replica", "NVSMask3D"): (17.8, 21.8, 26.4),
        ("replica", "NVSMask3D + SAM"): (18.9, 23.9, 27.0),
        ("scannetpp", "OpenMask3D†"): (7.7, 11.4, 14.5),
        ("scannetpp", "OpenMask3D"): (11.8, 19.2, 25.0),
        ("scannetpp", "NVSMask3D"): (8.3, 12.4, 15.7),
        ("scannetpp", "NVSMask3D + SAM"): (12.1, 19.6, 25.4),
    }
    assert all(r.source.startswith(f"NVSMask3D paper, Table {TABLE_NUMBERS[r.table]}") for r in paper)
    assert all(r.block == "scene_mean" for r in paper)


def test_scannet200_rows_are_the_anchors_own_pooled_ap() -> None:
    rows = published_rows("scannet200", "grid")
    assert [(r.name, r.ap, r.ap50, r.ap25, r.block) for r in rows] == [
        ("OpenMask3D", 15.4, None, None, "pooled"), ("Open-YOLO 3D", 24.7, None, None, "pooled")]
    assert rows[1].values() == {"AP": 0.247}


def test_every_row_has_its_tables_columns() -> None:
    for r in PUBLISHED:
        assert tuple(col for col, _ in r.cells) == TABLES[r.table].columns, r


def test_which_rows_a_table_gets() -> None:
    assert [r.name for r in published_rows("replica", "table2")] == [
        "Cropping", "Cropping", "Blur Reverse Mask", "Segmented Gaussian (Ours)"]
    assert len(published_rows("replica", "table3")) == 10
    # a grid, or a table the paper has no rows of on the dataset: that dataset's Table 1
    assert [r.name for r in published_rows("scannetpp", "grid")] == [
        "OpenMask3D†", "OpenMask3D", "NVSMask3D", "NVSMask3D + SAM"]
    assert published_rows("scannetpp", "table2") == published_rows("scannetpp", "table1")
    assert published_rows("scannet", "table1") == () and published_rows("demo", "grid") == ()
