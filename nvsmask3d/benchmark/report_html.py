"""``DIR/report.html``: the benchmark on one page that opens anywhere, without a network.

Everything is inside the file: the CSS inline, every picture a base64 ``data:`` URI (the ablation plot, one AP per
class bar chart per configuration, the contact sheets of what CLIP saw), no script, no font or link to fetch. The
numbers are those of tables.md and summary.json (the same helpers make their rows). Every string that comes from
the user or the files (scene and class names, configuration ids, error lines, paths) goes through ``html.escape``.

Sections, in order: the headline, the failed or missing scenes with their last error line, the paper's tables
(each with the dataset's published rows, marked, and every AP column's best value in bold), the class groups (when
the class list has groups, e.g. ScanNet200's head / common / tail), the ablation plot, AP per class, the per-scene
table, per scene the contact sheets of a few proposals (:mod:`~nvsmask3d.benchmark.thumbnails`), then the
provenance (version, commit, command, CLIP weights, machines) and the seconds of every stage
(:mod:`~nvsmask3d.benchmark.provenance`).
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import AbstractSet, Any, Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from nvsmask3d.benchmark.provenance import STAGES
from nvsmask3d.benchmark.spec import BenchmarkSpec, scene_dir
from nvsmask3d.benchmark.tables import KEYS, PaperTable, headline, headline_note, paper_tables, pct, per_scene_table
from nvsmask3d.benchmark.thumbnails import sheet_order, sheets_of
from nvsmask3d.data.io import atomic_write_bytes
from nvsmask3d.settings.protocols import filled

BAR_COLOURS = {"AP": "#1b4965", "AP50": "#2a9d8f", "AP25": "#e9c46a"}
"""The bar colour of each AP threshold in the per-class charts."""
THUMB_WIDTH = 520
"""Contact sheets wider than this (pixels) are scaled down to it before they are embedded."""

CSS = """
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; margin: 24px auto; max-width: 1200px;
       padding: 0 16px; color: #1d1d1f; background: #fff; }
h1 { font-size: 24px; margin-bottom: 4px; } h2 { font-size: 19px; margin-top: 28px; border-bottom: 1px solid #ddd; }
h3 { font-size: 15px; margin: 16px 0 6px; }
table { border-collapse: collapse; margin: 8px 0; } th, td { padding: 3px 9px; border-bottom: 1px solid #e5e5e5; }
th { background: #f3f4f6; text-align: left; } td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
.note { color: #555; } .failed td { background: #fff1f0; } .error { color: #a8071a; font-family: monospace; }
img { max-width: 100%; height: auto; } .sheets { display: flex; flex-wrap: wrap; gap: 8px; }
.sheets img { border: 1px solid #ddd; } details { margin: 6px 0; } summary { cursor: pointer; font-weight: 600; }
code { font-size: 13px; } tr.published td { background: #f6f8fa; color: #444; font-style: italic; }
td.best { font-weight: 700; } td.num { white-space: nowrap; } dl.provenance dt { font-weight: 600; } dl.provenance dd { margin: 0 0 6px 16px; }
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def data_uri(png: bytes) -> str:
    """A PNG as a ``data:`` URI."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _img(png: bytes, alt: str, width: int = 0) -> str:
    """An inline picture; ``width`` (pixels, 0: its own) caps how wide it shows."""
    style = f' style="max-width: {width}px"' if width else ""
    return f'<img alt="{_e(alt)}"{style} src="{data_uri(png)}">'


def html_table(header: Sequence[str], rows: Sequence[Sequence[str]], right_from: int, row_class: str = "",
               best: AbstractSet[Tuple[int, int]] = frozenset(), row_classes: Optional[Dict[int, str]] = None) -> str:
    """A table of escaped cells; columns from ``right_from`` on are numbers (right-aligned); the (row, column)
    cells of ``best`` in bold (``<strong>`` in a ``best`` cell); ``row_classes``: a class for some rows (by
    index), else ``row_class``."""
    def cells(tag: str, values: Sequence[str], i: int = -1) -> str:
        out = []
        for j, v in enumerate(values):
            classes = (["num"] if j >= right_from else []) + (["best"] if (i, j) in best else [])
            attr = f' class="{" ".join(classes)}"' if classes else ""
            text = f"<strong>{_e(v)}</strong>" if (i, j) in best else _e(v)
            out.append(f"<{tag}{attr}>{text}</{tag}>")
        return "".join(out)

    def tr(i: int) -> str:
        cls = (row_classes or {}).get(i, row_class)
        return f'<tr class="{cls}">' if cls else "<tr>"

    body = "".join(f"{tr(i)}{cells('td', r, i)}</tr>" for i, r in enumerate(rows))
    return f"<table><thead><tr>{cells('th', header)}</tr></thead><tbody>{body}</tbody></table>"


def paper_table_html(table: PaperTable) -> str:
    """A paper table: its published rows with the class ``published``, its best cells in bold, its note below."""
    out = html_table(table.header, table.rows, table.right_from, best=table.best,
                     row_classes={i: "published" for i in table.published})
    return out + (f'<p class="note">{_e(table.note)}</p>' if table.note else "")


# ------------------------------------------------------------------------------------------------------------------
# Pictures
# ------------------------------------------------------------------------------------------------------------------


def class_chart_png(per_class: Dict[str, Dict[str, Optional[float]]], title: str) -> Optional[bytes]:
    """A horizontal bar chart (PNG) of AP / AP50 / AP25 in % per class, the classes with ground truth only, in the
    class list's order; None when no class has a number."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, v in per_class.items() if v.get("AP") is not None]
    if not names:
        return None
    y = np.arange(len(names))
    height = 0.27
    fig, ax = plt.subplots(figsize=(7.0, 0.9 + 0.32 * len(names)), dpi=90)
    for i, key in enumerate(KEYS):
        values = [100.0 * (per_class[n].get(key) or 0.0) for n in names]
        ax.barh(y + (i - 1) * height, values, height, label=key, color=BAR_COLOURS[key])
    ax.set_yticks(y)
    ax.set_yticklabels(names, fontsize=8)
    ax.invert_yaxis()  # the first class on top, as in the tables
    ax.set_xlim(0, 100)
    ax.set_xlabel("%, pooled over the scenes")
    ax.set_title(title, fontsize=10)
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def thumbnail_png(path: Path, width: int = THUMB_WIDTH) -> Optional[bytes]:
    """A contact sheet scaled down to at most ``width`` pixels across, as PNG bytes; None when it cannot be read."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        return None
    if image.shape[1] > width:
        size = (width, max(1, round(image.shape[0] * width / image.shape[1])))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", image)
    return buf.tobytes() if ok else None


# ------------------------------------------------------------------------------------------------------------------
# Sections
# ------------------------------------------------------------------------------------------------------------------


def _missing_section(summary: Dict[str, Any]) -> str:
    if not summary["missing"]:
        return ""
    rows = []
    for scene, m in summary["missing"].items():
        error = f'<td class="error">{_e(m.get("error") or "no result yet")}</td>'
        rows.append(f'<tr class="failed"><td>{_e(scene)}</td><td>{_e(m["stage"])}</td>{error}'
                    f'<td><code>{_e(m.get("log") or "")}</code></td><td>{_e(", ".join(m["configs"]))}</td></tr>')
    head = "".join(f"<th>{h}</th>" for h in ("scene", "stage", "last error line", "log", "configurations"))
    return (f'<h2 id="failed">Failed or missing scenes ({len(summary["missing"])})</h2><p class="note">Not in the '
            f'numbers below.</p><table><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>')


def _groups_section(spec: BenchmarkSpec, summary: Dict[str, Any]) -> str:
    """The class groups' rows (configuration × group), when any configuration's class list has groups."""
    rows = []
    for c in spec.configs:
        for group, vals in (summary["configs"][c.id].get("groups") or {}).items():
            rows.append([c.id, group] + [pct(vals.get(k)) for k in KEYS])
    if not rows:
        return ""
    return ('<h2 id="groups">By class group</h2><p class="note">AP in %, pooled over the scenes.</p>'
            + html_table(["configuration", "group", *KEYS], rows, 2))


def _class_section(spec: BenchmarkSpec, summary: Dict[str, Any]) -> str:
    parts = []
    for c in spec.configs:
        png = class_chart_png(summary["configs"][c.id].get("per_class") or {}, f"{c.id}: AP per class")
        if png is None:
            continue
        opened = " open" if not parts else ""  # the first configuration's chart shows; the others one click away
        parts.append(f"<details{opened}><summary>{_e(c.id)}</summary>{_img(png, f'AP per class, {c.id}')}</details>")
    if not parts:
        return ""
    return ('<h2 id="classes">AP per class</h2><p class="note">Classes with ground truth in the finished scenes.</p>'
            + "".join(parts))


def _sheets_section(spec: BenchmarkSpec) -> str:
    """Per scene, the contact sheets of the configuration that keeps them (the first with interpolated views,
    :func:`~nvsmask3d.benchmark.thumbnails.sheet_config`), else of the first that kept some."""
    parts = []
    for scene in spec.scenes:
        for c in sheet_order(spec.configs, spec.settings):
            sheets = sheets_of(scene_dir(spec, scene) / c.id)
            if not sheets:
                continue
            shown = [(png, p) for png, p in ((thumbnail_png(p), p) for p in sheets) if png is not None]
            tiles = "".join(_img(png, f"{scene}: {p.stem}") for png, p in shown)
            n_interp = filled(c.settings(spec.settings)).n_interp
            parts.append(f'<h3>{_e(scene)} <span class="note">({_e(c.id)}, N_interp {n_interp}, {len(shown)} '
                         f'proposals)</span></h3><div class="sheets">{tiles}</div>')
            break
    if not parts:
        return ""
    return ('<h2 id="prompts">What CLIP saw</h2><p class="note">The prompt images of a few proposals per scene '
            '(reference views and the interpolated novel views), with the class they were given and, where the '
            'scene has ground truth, the class of the ground-truth instance each overlaps most.</p>'
            + "".join(parts))


def _seconds(value: Optional[float]) -> str:
    return "–" if value is None else f"{value:.1f}"


def _provenance_section(summary: Dict[str, Any]) -> str:
    """What produced the numbers (summary.json's ``provenance``), as a definition list."""
    prov = summary.get("provenance")
    if not prov:  # a summary of an earlier version
        return ""
    launch, report, clip = prov.get("launch") or {}, prov.get("report") or {}, prov.get("clip") or {}
    weights = clip.get("checkpoint") or clip.get("pretrained") or "random weights"
    if clip.get("checkpoint") and clip.get("checkpoint_bytes") is not None:
        weights += f" ({clip['checkpoint_bytes']} bytes)"
    if clip.get("checkpoint") and clip.get("pretrained"):
        weights += f", pretrained tag {clip['pretrained']}"
    items = [
        ("nvsmask3d", f"{launch.get('version') or 'not recorded'} (commit {launch.get('commit') or 'none'}); this "
                      f"page: {report.get('version')} (commit {report.get('commit') or 'none'})"),
        ("command", launch.get("command") or "not recorded"),
        ("CLIP", f"{clip.get('model')}: {weights}"),
        ("machine", ", ".join(prov.get("machines") or []) or "not recorded"),
    ]
    body = "".join(f"<dt>{_e(k)}</dt><dd>{'<code>' + _e(v) + '</code>' if k == 'command' else _e(v)}</dd>"
                   for k, v in items)
    return f'<h2 id="provenance">Provenance</h2><dl class="provenance">{body}</dl>'


def _timings_section(spec: BenchmarkSpec, summary: Dict[str, Any]) -> str:
    """Seconds per stage: each configuration's mean over its scenes, and each scene's training."""
    rows = []
    for c in spec.configs:
        mean = (summary["configs"][c.id].get("timings_s") or {}).get("mean") or {}
        if mean:
            rows.append([c.id] + [_seconds(mean.get(k)) for k in (*STAGES, "total")])
    train = summary.get("training_s") or {}
    if not rows and not train:
        return ""
    out = ['<h2 id="timings">Timings</h2>']
    if rows:
        out += ['<p class="note">Seconds per evaluation stage, the mean over the configuration\'s finished scenes '
                '(results.json\'s <code>timings_s</code>).</p>',
                html_table(["configuration", *STAGES, "total"], rows, 1)]
    if train:
        out += ['<p class="note">Training, seconds per scene.</p>',
                html_table(["scene", "training"], [[s, _seconds(v)] for s, v in train.items()], 1)]
    return "".join(out)


def render_html(spec: BenchmarkSpec, summary: Dict[str, Any], ablation_png: Optional[bytes]) -> str:
    """The page (see the module docstring)."""
    title = f"nvsmask3d benchmark: {spec.dataset}"
    body: List[str] = [f"<h1>{_e(title)}</h1>", f"<p>{_e(headline(spec, summary))}</p>",
                       f'<p class="note">{_e(headline_note(spec, summary))}</p>', _missing_section(summary)]
    for table in paper_tables(spec, summary):
        body += [f"<h2>{_e(table.title)}</h2>", paper_table_html(table)]
    body.append(_groups_section(spec, summary))
    if ablation_png is not None:
        body += ['<h2 id="ablation">AP against N_interp</h2>', _img(ablation_png, "ablation plot", 640)]
    body.append(_class_section(spec, summary))
    header, rows = per_scene_table(spec, summary)
    body += ['<h2 id="scenes">Per scene</h2>', html_table(header, rows, 1), _sheets_section(spec),
             _provenance_section(summary), _timings_section(spec, summary)]
    return ('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{_e(title)}</title><style>{CSS}</style></head>\n<body>\n"
            + "\n".join(part for part in body if part) + "\n</body></html>\n")


def write_html(spec: BenchmarkSpec, summary: Dict[str, Any], path: Path, ablation: Optional[Path]) -> Path:
    """Write the page to ``path`` atomically (``ablation``: the ablation plot's PNG, when there is one)."""
    png = Path(ablation).read_bytes() if ablation is not None else None
    atomic_write_bytes(Path(path), render_html(spec, summary, png).encode("utf-8"))
    return Path(path)
