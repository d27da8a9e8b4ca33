"""Published numbers the report sets beside its own: the rows of the NVSMask3D paper's Tables 1, 2 and 3.

Each :class:`PublishedRow` is one row as the paper prints it (AP / AP50 / AP25 in %, the mean over the paper's
scenes: 8 Replica scenes, 50 ScanNet++ validation scenes), with its source. They are shown in tables.md and
report.html marked *published* (not measured here) and compared in the best-value markers; docs/benchmark.md
(``#published-numbers``) lists them with their citations, and ``tests/benchmark/test_published.py`` compares that
table with this module row by row. The paper reports Open-YOLO 3D on neither dataset; on ScanNet200 the anchors'
own publications give the AP of OpenMask3D and of Open-YOLO 3D (pooled over the validation scenes, ScanNet's
benchmark), the only number of each carried here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Literal, Optional, Tuple

PAPER = "NVSMask3D paper"
"""How a source names the paper (docs/method.md: *NVSMask3D: Hard Visual Prompting with Camera Pose Interpolation
for 3D Open Vocabulary Instance Segmentation*)."""
TABLE_NUMBERS = {"table1": 1, "table2": 2, "table3": 3}
"""The paper's number of each table key of the benchmark (``nvsmask3d.benchmark.grid.TABLES``)."""
PAPER_SCENES = {"replica": 8, "scannetpp": 50}
"""How many scenes of each dataset the paper's numbers are the mean over (its section 4: 8 Replica scenes, 50 of
the ScanNet++ validation set)."""


@dataclass(frozen=True)
class PublishedRow:
    """One row of a published table."""

    dataset: str
    """The dataset profile it was measured on (``replica``, ``scannetpp``)."""
    table: str
    """The benchmark's table key it belongs to (``table1``, ``table2``, ``table3``)."""
    cells: Tuple[Tuple[str, str], ...]
    """(column, text) of the descriptive columns, the columns of that table (``grid.TABLES``)."""
    ap: float
    """AP in %, as published."""
    ap50: Optional[float]
    """AP50 in %, as published (None: not carried)."""
    ap25: Optional[float]
    """AP25 in %, as published (None: not carried)."""
    source: str
    """Where the numbers are printed: the paper and its table; for a method other than NVSMask3D, also whose method
    it is (the paper's reference)."""
    block: Literal["scene_mean", "pooled"] = "scene_mean"
    """Which of the report's blocks the numbers are: the mean over scenes (the paper's) or pooled over scenes
    (ScanNet's benchmark, as the anchors report ScanNet200)."""

    @property
    def name(self) -> str:
        """The row's first descriptive cell (the method, the visual prompt or the fusion)."""
        return self.cells[0][1]

    @property
    def label(self) -> str:
        """The row named by all its descriptive cells, e.g. ``NVSMask3D + SAM (Mask3D, SAM, ✓)``."""
        rest = ", ".join(v for _, v in self.cells[1:])
        return f"{self.name} ({rest})" if rest else self.name

    def values(self) -> Dict[str, float]:
        """AP / AP50 / AP25 as fractions (as summary.json holds its own numbers); those not carried left out."""
        found = {"AP": self.ap, "AP50": self.ap50, "AP25": self.ap25}
        return {k: v / 100.0 for k, v in found.items() if v is not None}


_T1 = f"{PAPER}, Table 1"
_OM3D = "OpenMask3D (Takmaz et al., NeurIPS 2023)"


def _t1(dataset: str, method: str, mask3d: str, mask2d: str, interp: bool, ap: float, ap50: float, ap25: float,
        by: str = "") -> PublishedRow:
    cells = (("Method", method), ("3D Mask", mask3d), ("2D Mask", mask2d),
             ("Camera Interpolation", "✓" if interp else "✗"))
    return PublishedRow(dataset, "table1", cells, ap, ap50, ap25, f"{_T1}" + (f"; method: {by}" if by else ""))


def _t2(prompt: str, interp: bool, ap: float, ap50: float, ap25: float) -> PublishedRow:
    cells = (("Visual prompt", prompt), ("Interp", "✓" if interp else "✗"))
    return PublishedRow("replica", "table2", cells, ap, ap50, ap25, f"{PAPER}, Table 2")


def _t3(fusion: str, n: int, ap: float, ap50: float, ap25: float) -> PublishedRow:
    cells = (("Feature Fusion", fusion), ("N Interpolation", str(n) if n else "✗"))
    return PublishedRow("replica", "table3", cells, ap, ap50, ap25, f"{PAPER}, Table 3")


PUBLISHED: Tuple[PublishedRow, ...] = (
    # Table 1, Replica (8 scenes)
    _t1("replica", "OpenScene", "Mask3D", "✗", False, 10.9, 15.6, 17.3, "OpenScene (Peng et al., CVPR 2023)"),
    _t1("replica", "OpenMask3D", "Mask3D", "SAM", False, 13.1, 18.4, 24.2, _OM3D),
    _t1("replica", "Open3DIS (only 3D)", "ISBNet + SuperPoint", "✗", False, 14.9, 18.8, 23.6,
        "Open3DIS (Nguyen et al., CVPR 2024)"),
    _t1("replica", "OpenMask3D†", "Mask3D", "✗", False, 14.9, 18.9, 22.5,
        _OM3D + " with projected, occluded 3D masks instead of SAM's"),
    _t1("replica", "NVSMask3D", "Mask3D", "✗", True, 17.8, 21.8, 26.4),
    _t1("replica", "NVSMask3D + SAM", "Mask3D", "SAM", True, 18.9, 23.9, 27.0),
    # Table 1, ScanNet++ (50 validation scenes)
    _t1("scannetpp", "OpenMask3D†", "Mask3D", "✗", False, 7.7, 11.4, 14.5,
        _OM3D + " with projected, occluded 3D masks instead of SAM's"),
    _t1("scannetpp", "OpenMask3D", "Mask3D", "SAM", False, 11.8, 19.2, 25.0, _OM3D),
    _t1("scannetpp", "NVSMask3D", "Mask3D", "✗", True, 8.3, 12.4, 15.7),
    _t1("scannetpp", "NVSMask3D + SAM", "Mask3D", "SAM", True, 12.1, 19.6, 25.4),
    # Table 2, Replica: secondary visual prompts (no SAM, WFB α = 0.5)
    _t2("Cropping", False, 14.9, 18.9, 22.5),
    _t2("Cropping", True, 16.1, 20.0, 24.3),
    _t2("Blur Reverse Mask", True, 15.6, 19.4, 23.5),
    _t2("Segmented Gaussian (Ours)", True, 17.8, 21.8, 26.4),
    # Table 3, Replica: feature fusion
    _t3("average", 0, 14.9, 18.9, 22.5),
    _t3("average", 1, 16.1, 20.0, 24.3),
    _t3("average", 2, 14.5, 18.0, 22.1),
    _t3("average", 3, 13.6, 16.8, 20.4),
    _t3("WFB (α = 1)", 1, 16.1, 20.0, 24.3),
    _t3("WFB (α = 1)", 2, 15.9, 19.8, 24.0),
    _t3("WFB (α = 1)", 3, 15.9, 19.8, 24.0),
    _t3("WFB (α = 0.5)", 1, 17.8, 21.8, 26.4),
    _t3("WFB (α = 0.5)", 2, 17.6, 21.6, 26.2),
    _t3("WFB (α = 0.5)", 3, 17.8, 21.8, 26.4),
    # ScanNet200 (312 validation scenes, pooled): the anchors' own publications, AP only
    PublishedRow("scannet200", "table1", (("Method", "OpenMask3D"), ("3D Mask", "Mask3D"), ("2D Mask", "SAM"),
                                          ("Camera Interpolation", "✗")), 15.4, None, None,
                 "OpenMask3D (Takmaz et al., NeurIPS 2023): ScanNet200 validation AP", "pooled"),
    PublishedRow("scannet200", "table1", (("Method", "Open-YOLO 3D"), ("3D Mask", "Mask3D"), ("2D Mask", "✗"),
                                          ("Camera Interpolation", "✗")), 24.7, None, None,
                 "Open-YOLO 3D (Boudjoghra et al., ICLR 2025), its README: ScanNet200 validation mAP 24.7", "pooled"),
)
"""Every published row, in the paper's order."""


def published_rows(dataset: str, table: str) -> Tuple[PublishedRow, ...]:
    """The rows a report table of ``dataset`` sets beside its own: the paper's rows of that table (``table1``,
    ``table2``, ``table3``) on that dataset; for any other table (the user's grids), or a table the paper has no rows
    of on that dataset, its Table 1 rows on the dataset. None for a dataset the paper does not report."""
    own = tuple(r for r in PUBLISHED if r.dataset == dataset and r.table == table)
    return own or tuple(r for r in PUBLISHED if r.dataset == dataset and r.table == "table1")
