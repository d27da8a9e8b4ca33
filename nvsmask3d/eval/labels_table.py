"""The labelled proposals of a scene as rows: the table ``nvsmask3d eval`` prints when no AP is computed, and the
CSV it always writes (docs/evaluation.md#answers-without-ground-truth).

One row per labelled proposal: its scene, its id (its column in the proposals file, as ``results.json`` lists it
under ``scenes.<name>.instances``), its class, its score, its points, and the reference and interpolated views that
fed its fused feature. No torch here: the rows are plain dicts, built from a
:class:`~nvsmask3d.eval.labelling.SceneResult` through ``.tolist()``, so the command, a Python API and ``nvsmask3d
run`` call the same three functions.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, List, Mapping, Optional, Sequence

from rich.markup import escape
from rich.table import Table

from nvsmask3d.data.io import atomic_write_bytes

if TYPE_CHECKING:  # the labelling imports torch; the rows do not
    from rich.console import Console

    from nvsmask3d.eval.labelling import SceneResult

COLUMNS = ("scene", "proposal", "class", "label_id", "score", "points", "reference_views", "interpolated_views")
"""The CSV's columns, in order (one row per labelled proposal)."""

TABLE_ROWS = 40
"""The table shows at most this many rows (the best scores); the CSV has all."""


def labels_csv_path(output: Path) -> Path:
    """Where ``nvsmask3d eval --output OUTPUT`` writes its labels CSV: beside it, ``<OUTPUT stem>_labels.csv``
    (``results.json`` → ``results_labels.csv``), so two reports in one folder keep their own labels."""
    output = Path(output)
    return output.with_name(f"{output.stem}_labels.csv")


def label_rows(result: SceneResult, class_names: Mapping[int, str]) -> List[Dict[str, Any]]:
    """One row per labelled proposal of ``result``, in proposal order (the order of ``results.json``'s
    ``instances``): ``scene``, ``proposal`` (its column in the proposals file), ``class``, ``label_id``,
    ``score``, ``points``, ``reference_views`` and ``interpolated_views`` (None when the result carries no view
    counts).

    Args:
        result: one scene's labels.
        class_names: label id → class name (``ClassList.id_to_name``).
    """
    n = int(result.label_ids.numel())
    ids = result.proposal_ids.tolist() if result.proposal_ids is not None else list(range(n))
    reference = result.reference_views
    interpolated = result.interpolated_views
    reference = reference.tolist() if reference is not None else [None] * n
    interpolated = interpolated.tolist() if interpolated is not None else [None] * n
    return [
        {"scene": result.name, "proposal": int(i), "class": class_names[int(label)], "label_id": int(label),
         "score": float(score), "points": int(points), "reference_views": None if ref is None else int(ref),
         "interpolated_views": None if interp is None else int(interp)}
        for i, label, score, points, ref, interp in zip(ids, result.label_ids.tolist(), result.scores.tolist(),
                                                         result.points.tolist(), reference, interpolated)
    ]


def by_score(rows: Sequence[Mapping[str, Any]]) -> List[Mapping[str, Any]]:
    """``rows`` by score, highest first; equal scores keep their order (scene, then proposal order)."""
    return sorted(rows, key=lambda r: -r["score"])


def labels_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    """``rows`` as CSV text: a header of :data:`COLUMNS`, then one line per row in the order given; scores written
    exactly (``repr``, so they read back as the floats of ``results.json``), missing view counts empty."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow(["" if row[c] is None else repr(row[c]) if c == "score" else row[c] for c in COLUMNS])
    return out.getvalue()


def write_labels_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write ``rows`` (:func:`labels_csv`) to ``path`` atomically; returns ``path``."""
    atomic_write_bytes(Path(path), labels_csv(rows).encode("utf-8"))
    return Path(path)


def _views(row: Mapping[str, Any], column: str) -> str:
    return "" if row[column] is None else str(row[column])


def labels_table(rows: Sequence[Mapping[str, Any]], limit: int = TABLE_ROWS,
                 title: Optional[str] = None) -> Table:
    """The rich table of ``rows`` by score (:func:`by_score`), at most ``limit`` of them: proposal, class, score,
    points, reference and interpolated views, and the scene when the rows are of several scenes."""
    ordered = by_score(rows)
    several = len({r["scene"] for r in ordered}) > 1
    table = Table(title=escape(title) if title else None)
    for name in (("scene",) if several else ()) + ("proposal", "class", "score", "points", "reference views",
                                                    "interpolated views"):
        table.add_column(name, justify="left" if name in ("scene", "class") else "right")
    for row in ordered[:limit]:
        table.add_row(*((escape(row["scene"]),) if several else ()), str(row["proposal"]), escape(row["class"]),
                      f"{row['score']:.3f}", str(row["points"]), _views(row, "reference_views"),
                      _views(row, "interpolated_views"))
    return table


def print_labels_table(rows: Sequence[Mapping[str, Any]], console: Console, csv_path: Optional[Path] = None,
                       limit: int = TABLE_ROWS) -> None:
    """Print the table of ``rows`` (:func:`labels_table`) on ``console``; with more than ``limit`` rows, the best
    ``limit`` and one line saying how many there are and, given ``csv_path``, that the CSV has them all."""
    scenes = sorted({r["scene"] for r in rows})
    title = f"Labelled proposals of {', '.join(scenes)}" if len(scenes) <= 3 else f"Labelled proposals of " \
        f"{len(scenes)} scenes"
    console.print(labels_table(rows, limit, title))
    if len(rows) > limit:
        where = f"; {csv_path} has all of them" if csv_path is not None else ""
        console.print(escape(f"The {limit} best scores of {len(rows)} labelled proposals{where}"), soft_wrap=True,
                      highlight=False)
