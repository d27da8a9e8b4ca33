"""The benchmark's numbers: the paper's tables (Markdown), a CSV, summary.json and the ablation plot.

For every configuration the finished scenes' predictions are scored together with the evaluation's own
``score_results``: AP / AP50 / AP25 as the mean over scenes (how the paper reports them) and pooled over scenes
(the ScanNet benchmark's way), the dataset's headline (or ``--headline``) leading: first in every table, named in
the line under the title and in summary.json's ``headline``; plus every scene on its own
(``docs/method.md#evaluation-protocol``) and, for a class list with groups (ScanNet200), AP over each group's
classes (``groups``: head / common / tail), the spread over scenes (``spread``: std, min, max) and the seconds of
every stage (``timings_s``). A scene without an up-to-date result for a configuration is listed as missing, with
its stage, error line and log. Every table ends with the dataset's published rows
(:mod:`~nvsmask3d.benchmark.published`) and marks each AP column's best value; summary.json's ``provenance`` says
what produced the numbers (:mod:`~nvsmask3d.benchmark.provenance`).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, FrozenSet, List, Optional, Sequence, Tuple

import numpy as np

from nvsmask3d.benchmark.files import worker_log
from nvsmask3d.benchmark.grid import table_names, table_spec
from nvsmask3d.benchmark.processes import current_status
from nvsmask3d.benchmark.provenance import config_timings, provenance, training_times
from nvsmask3d.benchmark.published import PAPER, PAPER_SCENES, TABLE_NUMBERS, PublishedRow, published_rows
from nvsmask3d.benchmark.results import load_predictions
from nvsmask3d.benchmark.spec import BenchmarkSpec, recorded_configs, recorded_settings, scene_dir
from nvsmask3d.console import UserInputError, progress_bar
from nvsmask3d.data.io import atomic_write_bytes
from nvsmask3d.datasets.registry import get_class_list, get_profile
from nvsmask3d.eval.labelling import score_results
from nvsmask3d.settings.headline import DESCRIPTIONS, LABELS, MIXED_NOTE, RESULT_KEYS, Headline, leading_headline
from nvsmask3d.settings.protocols import filled

KEYS = ("AP", "AP50", "AP25")


def config_headline(spec: BenchmarkSpec, config: Any) -> Headline:
    """The headline a configuration's numbers lead with: its ``--headline``, else the dataset profile's."""
    return config.settings(spec.settings).headline or get_profile(spec.dataset).headline


def summary_headline(spec: BenchmarkSpec, summary: Dict[str, Any]) -> Tuple[Headline, bool]:
    """(the headline the tables lead with, whether the configurations disagreed: then the scene mean leads)."""
    return leading_headline(summary["configs"].get(c.id, {}).get("headline") or config_headline(spec, c)
                            for c in spec.configs)


def headline_note(spec: BenchmarkSpec, summary: Dict[str, Any]) -> str:
    """The line under the title of tables.md and report.html: which numbers lead and what each block is."""
    lead, mixed = summary_headline(spec, summary)
    other = next(h for h in RESULT_KEYS if h != lead)
    text = (f"AP / AP50 / AP25 in %: first the headline, {LABELS[lead]} ({DESCRIPTIONS[lead]}), then "
            f"{LABELS[other]} ({DESCRIPTIONS[other]}).")
    return text + (f" Note: {MIXED_NOTE}." if mixed else "")


def pct(value: Optional[float]) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100.0 * value:.1f}"


def _clean(value: Any) -> Optional[float]:
    if value is None:
        return None
    value = float(value)
    return None if math.isnan(value) else value


def collect(spec: BenchmarkSpec) -> Dict[str, Any]:
    """Score every configuration over its finished scenes; the content of summary.json."""
    class_list = get_class_list(get_profile(spec.dataset).defaults.class_list)
    done: Dict[str, List[str]] = {c.id: [] for c in spec.configs}
    for scene in spec.scenes:
        for c in recorded_configs(spec, scene):
            done[c.id].append(scene)
    configs: Dict[str, Any] = {}
    unreadable: Dict[str, str] = {}  # scene -> the line of its first predictions file that could not be read
    for c in spec.configs:
        results = []
        with progress_bar(f"reading {c.id}", unit="scenes", disable=len(done[c.id]) < 2) as bar:
            task = bar.add_task("scenes", total=len(done[c.id]))
            for s in list(done[c.id]):
                try:  # read inside the benchmark folder alone; a missing or damaged file fails its scene
                    results.append(load_predictions(scene_dir(spec, s) / c.id / "predictions.pt", spec.output))
                except UserInputError as err:
                    unreadable.setdefault(s, str(err))
                    done[c.id].remove(s)
                bar.advance(task)
        lead = config_headline(spec, c)
        scores = score_results(results, class_list, lead) if results else None
        settings = recorded_settings(spec, c, done[c.id])
        # a report-only option: as the benchmark resolves it now (results.json of a scene may predate a change)
        settings["headline"] = lead
        settings.setdefault("sources", {})
        if isinstance(settings["sources"], dict):
            settings["sources"]["headline"] = "option" if c.settings(spec.settings).headline else "dataset"
        entry: Dict[str, Any] = {"overrides": c.overrides, "settings": settings, "headline": lead,
                                 "AP": None, "AP50": None, "AP25": None, "scenes": done[c.id],
                                 "missing": [s for s in spec.scenes if s not in done[c.id]],
                                 "scene_mean": None, "pooled": None, "per_scene": {}, "per_class": {},
                                 "spread": scene_spread({}), "timings_s": config_timings(spec, c.id, done[c.id])}
        if scores is not None:
            entry["scene_mean"] = {k: _clean(scores["scene_mean"][k]) for k in KEYS}
            entry["pooled"] = {k: _clean(scores["pooled"][k]) for k in KEYS}
            entry.update(entry[RESULT_KEYS[lead]])  # the top level: the headline's numbers
            entry["per_scene"] = {s: {k: _clean(v[k]) for k in KEYS} for s, v in scores["per_scene"].items()}
            entry["spread"] = scene_spread(entry["per_scene"])
            # Pooled over the scenes (the benchmark's per-class numbers), and the class groups when the list has.
            entry["per_class"] = {n: {k: _clean(v[k]) for k in KEYS} for n, v in scores["per_class"].items()}
            if scores.get("groups"):
                entry["groups"] = {g: {k: _clean(v[k]) for k in KEYS} for g, v in scores["groups"].items()}
        configs[c.id] = entry
    missing = {}
    for scene in spec.scenes:
        if any(scene in e["missing"] for e in configs.values()):
            st = current_status(spec.output, scene)  # a scene whose worker is gone is "stale", with the reason
            if scene in unreadable:
                st = {**st, "stage": "failed", "error": unreadable[scene], "log": None}
            log = str(worker_log(spec.output, scene)) if st.get("log") else None  # in this folder, wherever it is
            missing[scene] = {"stage": st.get("stage", "queued"), "error": st.get("error"), "log": log,
                              "configs": [cid for cid, e in configs.items() if scene in e["missing"]]}
    lead, mixed = leading_headline(e["headline"] for e in configs.values())
    return {"dataset": spec.dataset, "data": str(spec.data), "scenes": spec.scenes, "missing": missing,
            "headline": lead, "headline_note": MIXED_NOTE if mixed else None,
            "clip": {"model": spec.clip.model, "pretrained": spec.clip.pretrained,
                     "checkpoint": str(spec.clip.checkpoint) if spec.clip.checkpoint else None},
            "steps": spec.train.steps, "provenance": provenance(spec, done), "training_s": training_times(spec),
            "configs": configs}


# ------------------------------------------------------------------------------------------------------------------
# Markdown and CSV
# ------------------------------------------------------------------------------------------------------------------


def _md_table(header: List[str], rows: List[List[str]], right_from: int) -> str:
    align = ["---" if i < right_from else "---:" for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


@dataclass(frozen=True)
class PaperTable:
    """One table of tables.md and report.html: its rows as text, which cells hold a column's best value and which
    rows are published numbers."""

    title: str
    """The caption above the table."""
    header: List[str]
    """Column names."""
    rows: List[List[str]]
    """Cells as text: the configurations' rows, then the published rows."""
    right_from: int
    """Index of the first number column."""
    best: FrozenSet[Tuple[int, int]] = frozenset()
    """(row, column) of every cell that holds its AP column's best value among all the rows (ties all)."""
    published: FrozenSet[int] = frozenset()
    """Indices of the rows that are published numbers (:mod:`~nvsmask3d.benchmark.published`)."""
    note: Optional[str] = None
    """The line under the table (what the published rows are, what bold means); None without published rows."""


SPREAD_LABEL = "spread"
"""Suffix of the spread columns beside the scene mean (``AP spread``: ±std (min–max) over the scenes)."""


def scene_spread(per_scene: Dict[str, Dict[str, Optional[float]]]) -> Dict[str, Dict[str, Any]]:
    """The spread over scenes of each of AP / AP50 / AP25: ``{"std", "min", "max", "scenes"}`` over the scenes with
    a number (a scene without an evaluated ground-truth instance has none, as the scene mean leaves it out); ``std``
    is the sample standard deviation (n − 1), None below two scenes; ``min`` / ``max`` None without any."""
    out: Dict[str, Dict[str, Any]] = {}
    for key in KEYS:
        values = np.array([v[key] for v in per_scene.values() if v.get(key) is not None], dtype=np.float64)
        out[key] = {"std": float(np.std(values, ddof=1)) if len(values) >= 2 else None,
                    "min": float(values.min()) if len(values) else None,
                    "max": float(values.max()) if len(values) else None, "scenes": int(len(values))}
    return out


def spread_text(spread: Optional[Dict[str, Any]]) -> str:
    """A spread cell in %: ``±std (min–max)``; "–" below two scenes."""
    if not spread or spread.get("std") is None:
        return "–"
    return f"±{pct(spread['std'])} ({pct(spread['min'])}–{pct(spread['max'])})"


def best_cells(rows: Sequence[Sequence[str]], columns: Sequence[int]) -> FrozenSet[Tuple[int, int]]:
    """(row, column) of the cells of each of ``columns`` whose number (as printed) is the column's highest; cells
    that are not numbers ("–") are never best."""
    best = set()
    for j in columns:
        values = {}
        for i, row in enumerate(rows):
            try:
                values[i] = float(row[j])
            except ValueError:
                continue
        if values:
            top = max(values.values())
            best |= {(i, j) for i, v in values.items() if v == top}
    return frozenset(best)


def _published_cells(row: PublishedRow, table: str, columns: Sequence[str]) -> List[str]:
    """A published row's descriptive cells in a table with ``columns``: its own cells in its own table; elsewhere
    its name and table in the first column."""
    if row.table == table:
        cells = dict(row.cells)
        return [cells.get(col, "") for col in columns]
    return [f"{row.name} (Table {TABLE_NUMBERS[row.table]})"] + [""] * (len(columns) - 1)


def published_note(rows: Sequence[PublishedRow], dataset: str) -> str:
    """The line under a table with published rows."""
    if not all(r.source.startswith(PAPER) for r in rows):  # the anchors' own publications (ScanNet200)
        return ("Rows marked published: the methods' own publications, pooled over the validation scenes, not "
                "measured here (sources: docs/benchmark.md, Published numbers). Bold: the best value of each AP "
                "column, measured or published.")
    tables = ", ".join(dict.fromkeys(f"Table {TABLE_NUMBERS[r.table]}" for r in rows))
    scenes = PAPER_SCENES.get(dataset)
    over = f", the mean over its {scenes} {dataset} scenes" if scenes else ""
    return (f"Rows marked published: the {PAPER}'s {tables}{over}, not measured here (sources: docs/benchmark.md, "
            f"Published numbers). Bold: the best value of each AP column, measured or published.")


def paper_tables(spec: BenchmarkSpec, summary: Dict[str, Any]) -> List[PaperTable]:
    """Every paper table / grid of tables.md and report.html: per configuration its row (the headline's AP / AP50 /
    AP25, then the other block's, the spread over scenes beside the scene mean, the scenes done), then the published
    rows of the dataset (:func:`~nvsmask3d.benchmark.published.published_rows`, scene means: the spread and the
    pooled numbers "–"), each AP column's best value marked."""
    out = []
    lead, _ = summary_headline(spec, summary)
    other = next(k for k in RESULT_KEYS if k != lead)
    blocks = [(RESULT_KEYS[lead], list(KEYS)), (RESULT_KEYS[other], [f"{k} {LABELS[other]}" for k in KEYS])]
    for name in table_names(spec.configs):
        spec_t = table_spec(name, spec.configs)
        header = list(spec_t.columns)
        metric_columns = []
        for block, labels in blocks:
            metric_columns += range(len(header), len(header) + len(labels))
            header += labels + ([f"{label} {SPREAD_LABEL}" for label in labels] if block == "scene_mean" else [])
        header.append("scenes")
        rows = []
        for c in spec.configs:
            for row in c.rows:
                if row.table != name:
                    continue
                cells = dict(row.cells)
                e = summary["configs"][c.id]
                numbers: List[str] = []
                for block, _ in blocks:
                    vals = e.get(block) or {}
                    numbers += [pct(vals.get(k)) for k in KEYS]
                    if block == "scene_mean":
                        spread = e.get("spread") or {}
                        numbers += [spread_text(spread.get(k)) for k in KEYS]
                rows.append([cells.get(col, "") for col in spec_t.columns] + numbers
                            + [f"{len(e['scenes'])}/{len(spec.scenes)}"])
        published = published_rows(spec.dataset, name)
        first_published = len(rows)
        for p in published:
            numbers = []
            values = p.values()
            for block, _ in blocks:
                numbers += [pct(values[k]) if block == p.block and k in values else "–" for k in KEYS]
                numbers += ["–"] * len(KEYS) if block == "scene_mean" else []
            rows.append(_published_cells(p, name, spec_t.columns) + numbers + ["published"])
        out.append(PaperTable(spec_t.title, header, rows, len(spec_t.columns), best_cells(rows, metric_columns),
                              frozenset(range(first_published, len(rows))),
                              published_note(published, spec.dataset) if published else None))
    return out


def per_scene_table(spec: BenchmarkSpec, summary: Dict[str, Any]) -> Tuple[List[str], List[List[str]]]:
    """(header, rows): per configuration, each scene's AP / AP50 / AP25 in % ("missing" where it has none)."""
    header = ["configuration"] + [f"{s} AP / AP50 / AP25" for s in spec.scenes]
    rows = []
    for c in spec.configs:
        per = summary["configs"][c.id]["per_scene"]
        rows.append([c.id] + [" / ".join(pct(per[s][k]) for k in KEYS) if s in per else "missing"
                              for s in spec.scenes])
    return header, rows


def markdown(spec: BenchmarkSpec, summary: Dict[str, Any]) -> str:
    """tables.md: one table per paper table / grid (rows = configurations), then the per-scene table."""
    out = [f"# nvsmask3d benchmark: {spec.dataset}", ""]
    out += [headline(spec, summary), headline_note(spec, summary)]
    if summary["missing"]:
        out += ["", "**Missing scenes** (not in the numbers below):", ""]
        for scene, m in summary["missing"].items():
            out.append(f"- {scene}: {missing_line(m)}" + (f" (log: `{m['log']}`)" if m.get("log") else ""))
    for table in paper_tables(spec, summary):
        rows = [[f"**{v}**" if (i, j) in table.best else v for j, v in enumerate(r)] for i, r in enumerate(table.rows)]
        out += ["", f"## {table.title}", "", _md_table(table.header, rows, table.right_from)]
        out += ["", table.note] if table.note else []
    out += _group_table(summary)
    header, rows = per_scene_table(spec, summary)
    rows = [[f"`{r[0]}`"] + r[1:] for r in rows]
    out += ["", "## Per scene", "", _md_table(header, rows, 1), ""]
    return "\n".join(out)


def _group_table(summary: Dict[str, Any]) -> List[str]:
    """Markdown lines of the per-group table (ScanNet200's head / common / tail), none without groups."""
    with_groups = {cid: e["groups"] for cid, e in summary["configs"].items() if e.get("groups")}
    if not with_groups:
        return []
    names = list(next(iter(with_groups.values())))
    header = ["configuration"] + [f"{g} {k}" for g in names for k in KEYS]
    rows = [[f"`{cid}`"] + [pct(groups.get(g, {}).get(k)) for g in names for k in KEYS]
            for cid, groups in with_groups.items()]
    return ["", "## AP over class groups (mean of the pooled per-class AP of each group's classes)", "",
            _md_table(header, rows, 1)]


def headline(spec: BenchmarkSpec, summary: Dict[str, Any]) -> str:
    """The line under the title: scenes (complete), training steps, CLIP model and weights."""
    n_ok = len([s for s in spec.scenes if s not in summary["missing"]])
    weights = f"weights {spec.clip.checkpoint}" if spec.clip.checkpoint else spec.clip.pretrained or "random weights"
    return (f"{len(spec.scenes)} scene(s), {n_ok} complete; {spec.train.steps} training steps; CLIP "
            f"{spec.clip.model} ({weights}).")


def missing_line(m: Dict[str, Any]) -> str:
    """A missing scene's stage and its last error line, as the tables print it."""
    return m["stage"] + (f": {m['error']}" if m.get("error") else "")


def csv_text(spec: BenchmarkSpec, summary: Dict[str, Any]) -> str:
    """tables.csv: one line per configuration and scope (scene_mean, pooled, or a scene), AP values in %."""
    buf = io.StringIO()
    keys = sorted({k for c in spec.configs for k in c.overrides})
    w = csv.writer(buf)
    w.writerow(["config_id", "tables", *keys, "scope", "AP", "AP50", "AP25", "scenes"])
    for c in spec.configs:
        e = summary["configs"][c.id]
        tables = ";".join(dict.fromkeys(r.table for r in c.rows))
        base = [c.id, tables, *[c.overrides.get(k, "") for k in keys]]
        groups = [(f"group:{g}", v) for g, v in (e.get("groups") or {}).items()]
        scopes = [("scene_mean", e["scene_mean"]), ("pooled", e["pooled"])] + groups + list(e["per_scene"].items())
        for scope, vals in scopes:
            vals = vals or {}
            pooled = scope in ("scene_mean", "pooled") or scope.startswith("group:")
            w.writerow(base + [scope] + ["" if vals.get(k) is None else f"{100.0 * vals[k]:.4f}" for k in KEYS]
                       + [len(e["scenes"]) if pooled else 1])
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------------------------
# Plot
# ------------------------------------------------------------------------------------------------------------------


def plot_ablation(spec: BenchmarkSpec, summary: Dict[str, Any], path: Path) -> bool:
    """ablation.png: AP (the headline's: mean over scenes or pooled) against N_interp, one line per prompt kind (and fusion / α / SAM where
    the configurations vary them). False (no file) when no configuration has a number."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: Dict[str, List] = {}
    varied = {k for k in ("fusion", "alpha", "sam") if len({str(filled(c.settings(spec.settings)).__dict__[k])
                                                           for c in spec.configs}) > 1}
    lead, _ = summary_headline(spec, summary)
    for c in spec.configs:
        s = filled(c.settings(spec.settings))
        mean = summary["configs"][c.id][RESULT_KEYS[lead]]
        if not mean or mean.get("AP") is None:
            continue
        label = s.prompt
        if "fusion" in varied or "alpha" in varied:
            label += " · " + ("average" if s.fusion == "average" else f"WFB α={s.alpha:g}")
        if "sam" in varied and s.sam:
            label += " + SAM"
        series.setdefault(label, []).append((s.n_interp, 100.0 * mean["AP"]))
    if not series:
        return False
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for label, pts in series.items():
        pts = sorted(dict(pts).items())
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=label)
    ns = sorted({n for pts in series.values() for n, _ in pts})
    ax.set_xticks(ns)
    ax.set_xlabel("N_interp (novel views between consecutive reference views)")
    ax.set_ylabel("AP (%), " + ("mean over scenes" if lead == "scene-mean" else "pooled over scenes"))
    n_ok = len([s for s in spec.scenes if s not in summary["missing"]])
    ax.set_title(f"{spec.dataset}: AP against N_interp ({n_ok}/{len(spec.scenes)} scenes)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return True
