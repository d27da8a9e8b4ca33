"""The labelled proposals as rows, CSV and table (nvsmask3d.eval.labels_table) on a hand-made scene result."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import torch
from rich.console import Console

from nvsmask3d.eval.labelling import SceneResult
from nvsmask3d.eval.labels_table import (
    COLUMNS,
    by_score,
    label_rows,
    labels_csv,
    labels_csv_path,
    print_labels_table,
    write_labels_csv,
)
from nvsmask3d.features.fusion import FusedFeatures

NAMES = {0: "chair", 1: "lamp"}


def _result(name: str = "room", scores=(0.25, 0.75, 0.5)) -> SceneResult:
    """Four proposals (file columns 10..13) over 6 points; proposal 12 has no view and is dropped, so rows 0, 1, 3
    are labelled."""
    masks = torch.tensor([[1, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 1]],
                         dtype=torch.bool)
    features = torch.eye(4)[:, :3].clone()
    features[2] = float("nan")
    fused = FusedFeatures(features, torch.tensor([True, True, False, True]), torch.tensor([3, 2, 0, 1]),
                          torch.tensor([2, 0, 0, 4]))
    keep = torch.tensor([0, 1, 3])
    return SceneResult(name=name, dataset="replica", masks=masks[keep], label_ids=torch.tensor([1, 0, 1]),
                       scores=torch.tensor(scores, dtype=torch.float64), num_proposals=4, dropped_no_view=1,
                       gt_ids=None, ignore_path=None, proposal_ids=torch.tensor([10, 11, 13]), proposal_rows=keep,
                       fused=fused, scene_proposal_ids=torch.tensor([10, 11, 12, 13]),
                       scene_proposal_points=masks.sum(dim=1))


def test_rows_are_the_labelled_proposals_with_their_points_and_views() -> None:
    result = _result()
    assert torch.equal(result.features, torch.eye(4)[[0, 1, 3], :3])
    assert label_rows(result, NAMES) == [
        {"scene": "room", "proposal": 10, "class": "lamp", "label_id": 1, "score": 0.25, "points": 2,
         "reference_views": 3, "interpolated_views": 2},
        {"scene": "room", "proposal": 11, "class": "chair", "label_id": 0, "score": 0.75, "points": 1,
         "reference_views": 2, "interpolated_views": 0},
        {"scene": "room", "proposal": 13, "class": "lamp", "label_id": 1, "score": 0.5, "points": 2,
         "reference_views": 1, "interpolated_views": 4},
    ]


def test_csv_by_score_reads_back_exactly(tmp_path: Path) -> None:
    rows = by_score(label_rows(_result(scores=(0.1, 0.1, 1 / 3)), NAMES))
    assert [r["proposal"] for r in rows] == [13, 10, 11]  # 1/3, then the tie in proposal order
    path = write_labels_csv(labels_csv_path(tmp_path / "results.json"), rows)
    assert path == tmp_path / "results_labels.csv"
    text = path.read_text()
    assert text == labels_csv(rows)
    assert text.splitlines() == [",".join(COLUMNS), f"room,13,lamp,1,{1 / 3!r},2,1,4", "room,10,lamp,1,0.1,2,3,2",
                                 "room,11,chair,0,0.1,1,2,0"]
    back = list(csv.DictReader(io.StringIO(text)))
    assert [float(r["score"]) for r in back] == [r["score"] for r in rows]


def test_the_table_shows_the_best_forty_and_says_the_csv_has_all() -> None:
    console = Console(file=io.StringIO(), width=120, force_terminal=False)
    rows = [dict(r, proposal=i, score=i / 100) for i, r in enumerate(label_rows(_result(), NAMES) * 15)]  # 45
    print_labels_table(rows, console, Path("out/r_labels.csv"))
    lines = [line for line in console.file.getvalue().splitlines() if line.strip()]
    assert lines[0].strip() == "Labelled proposals of room"
    header = next(line for line in lines if "┃" in line)
    assert [c.strip() for c in header.split("┃")[1:-1]] == ["proposal", "class", "score", "points",
                                                            "reference views", "interpolated views"]
    body = [line for line in lines if line.startswith("│")]
    assert [int(line.split("│")[1]) for line in body] == list(range(44, 4, -1))  # the 40 best, best first
    assert lines[-1] == "The 40 best scores of 45 labelled proposals; out/r_labels.csv has all of them"


def test_rows_of_several_scenes_name_their_scene() -> None:
    console = Console(file=io.StringIO(), width=140, force_terminal=False)
    rows = label_rows(_result("a"), NAMES) + label_rows(_result("b", scores=(0.9, 0.0, 0.0)), NAMES)
    print_labels_table(rows, console)
    lines = console.file.getvalue().splitlines()
    body = [line.split("│")[1:3] for line in lines if line.startswith("│")]
    assert [(s.strip(), int(p)) for s, p in body] == [("b", 10), ("a", 11), ("a", 13), ("a", 10), ("b", 11),
                                                      ("b", 13)]
    assert not any("best scores" in line for line in lines)
