"""Every file of a benchmark's report, from the benchmark folder alone (``--collect`` runs it where the dataset is
not): tables.md, tables.csv, summary.json, ablation.png (:mod:`~nvsmask3d.benchmark.tables`) and the page
report.html (:mod:`~nvsmask3d.benchmark.report_html`)."""

from __future__ import annotations

from typing import Any, Dict

from rich.markup import escape

from nvsmask3d.benchmark.files import write_json
from nvsmask3d.benchmark.report_html import write_html
from nvsmask3d.benchmark.spec import BenchmarkSpec
from nvsmask3d.benchmark.tables import collect, csv_text, headline_note, markdown, plot_ablation
from nvsmask3d.console import CONSOLE
from nvsmask3d.data.io import atomic_write_bytes


def write_report(spec: BenchmarkSpec) -> Dict[str, Any]:
    """Collect and write DIR/tables.md, DIR/tables.csv, DIR/summary.json, DIR/ablation.png and DIR/report.html
    (each atomically); the summary."""
    summary = collect(spec)
    out = spec.output
    atomic_write_bytes(out / "tables.md", markdown(spec, summary).encode())
    atomic_write_bytes(out / "tables.csv", csv_text(spec, summary).encode())
    write_json(out / "summary.json", summary)
    plotted = plot_ablation(spec, summary, out / "ablation.png")
    write_html(spec, summary, out / "report.html", out / "ablation.png" if plotted else None)
    CONSOLE.print(f"Tables written to {escape(str(out / 'tables.md'))}, {escape(str(out / 'tables.csv'))}, "
                  f"{escape(str(out / 'summary.json'))}"
                  + (f", plot {escape(str(out / 'ablation.png'))}" if plotted else "")
                  + f"; the page {escape(str(out / 'report.html'))}")
    CONSOLE.print(escape(headline_note(spec, summary)), highlight=False)  # which numbers lead the tables
    return summary
