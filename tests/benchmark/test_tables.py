"""The benchmark's tables: Table 2's rows are the prompt-kind records' (a kind registered later has its rows in
tables.md and report.html)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nvsmask3d.benchmark.grid import parse_configs
from nvsmask3d.benchmark.report_html import render_html
from nvsmask3d.benchmark.spec import BenchmarkSpec, TrainOptions
from nvsmask3d.benchmark.tables import markdown, paper_tables
from nvsmask3d.nvs.prompts import PROMPT_KINDS, PromptKindSpec, SheetSection
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig

HEADER = ["Visual prompt", "Interp", "AP", "AP50", "AP25", "AP spread", "AP50 spread", "AP25 spread", "AP pooled",
          "AP50 pooled", "AP25 pooled", "scenes"]
PUBLISHED_TABLE2 = [  # the paper's Table 2 (docs/benchmark.md#published-numbers), scene means; no spread, no pooled
    ["Cropping", "✗", "14.9", "18.9", "22.5"] + ["–"] * 6 + ["published"],
    ["Cropping", "✓", "16.1", "20.0", "24.3"] + ["–"] * 6 + ["published"],
    ["Blur Reverse Mask", "✓", "15.6", "19.4", "23.5"] + ["–"] * 6 + ["published"],
    ["Segmented Gaussian (Ours)", "✓", "17.8", "21.8", "26.4"] + ["–"] * 6 + ["published"],
]


def _spec_and_summary(tmp_path: Path):
    """The table2 preset's configurations over two scenes, configuration i scoring AP = (i + 1) / 10 (the
    others follow from it), every scene done."""
    configs = parse_configs(["table2"])
    spec = BenchmarkSpec(output=tmp_path, dataset="replica", data=tmp_path, scenes=["s0", "s1"], configs=configs,
                         settings=EvalConfig(), clip=ClipConfig(), train=TrainOptions(steps=30))
    summary = {"missing": {}, "configs": {}}
    for i, c in enumerate(configs):
        ap = (i + 1) / 10
        summary["configs"][c.id] = {"scenes": ["s0", "s1"], "missing": [], "per_scene": {},
                                    "scene_mean": {"AP": ap, "AP50": ap + 0.05, "AP25": ap + 0.1},
                                    "pooled": {"AP": ap - 0.01, "AP50": ap + 0.04, "AP25": ap + 0.09}}
    return spec, summary


def test_table2_rows_are_the_prompt_kinds(tmp_path: Path) -> None:
    spec, summary = _spec_and_summary(tmp_path)
    [table] = paper_tables(spec, summary)
    assert (table.title, table.header, table.right_from) == (
        "Table 2: secondary visual prompts (no SAM, WFB α = 0.5)", HEADER, 2)
    no_spread = ["–"] * 3  # the hand-built summary has no per-scene numbers
    assert table.rows == [
        ["Cropping", "✗", "10.0", "15.0", "20.0", *no_spread, "9.0", "14.0", "19.0", "2/2"],
        ["Cropping", "✓", "20.0", "25.0", "30.0", *no_spread, "19.0", "24.0", "29.0", "2/2"],
        ["Blur Reverse Mask", "✓", "30.0", "35.0", "40.0", *no_spread, "29.0", "34.0", "39.0", "2/2"],
        ["Segmented Gaussian", "✓", "40.0", "45.0", "50.0", *no_spread, "39.0", "44.0", "49.0", "2/2"],
    ] + PUBLISHED_TABLE2
    assert table.published == frozenset({4, 5, 6, 7})
    # Segmented Gaussian's measured row is the best of every AP column (40.0 against the paper's 17.8, ...)
    assert table.best == frozenset((3, j) for j in (2, 3, 4, 8, 9, 10))


@pytest.fixture
def inverted_kind(monkeypatch) -> PromptKindSpec:
    """An extra prompt kind, registered for the test: rows at N_interp 1 and 2 in Table 2."""
    crop = PROMPT_KINDS["crop"]
    spec = PromptKindSpec("inverted", len(PROMPT_KINDS), "Inverted Crop", scene_rgb=True, object_render=False,
                          dataset_image=False, build=crop.build,
                          reference_section=SheetSection("reference inverted crops", 6),
                          interpolated_section=SheetSection("interpolated renders (inverted)", 7),
                          table2_interp=(1, 2))
    monkeypatch.setitem(PROMPT_KINDS, "inverted", spec)
    return spec


def test_a_registered_prompt_kind_has_its_table2_rows(tmp_path: Path, inverted_kind) -> None:
    spec, summary = _spec_and_summary(tmp_path)
    assert [c.id for c in spec.configs][-2:] == ["inverted_n1_wfb_a0.5_no-sam", "inverted_n2_wfb_a0.5_no-sam"]
    assert spec.configs[-1].overrides == {"prompt": "inverted", "n_interp": 2, "fusion": "wfb", "alpha": 0.5,
                                          "sam": False}
    [table] = paper_tables(spec, summary)
    rows = table.rows[:-len(PUBLISHED_TABLE2)]
    assert [r[:2] for r in rows] == [["Cropping", "✗"], ["Cropping", "✓"], ["Blur Reverse Mask", "✓"],
                                     ["Segmented Gaussian", "✓"], ["Inverted Crop", "✓"], ["Inverted Crop", "✓"]]
    assert table.rows[len(rows):] == PUBLISHED_TABLE2
    assert rows[-1] == ["Inverted Crop", "✓", "60.0", "65.0", "70.0", "–", "–", "–", "59.0", "64.0", "69.0", "2/2"]
    # tables.md and the report page print the same rows, the last configuration's numbers the best (bold)
    assert ("| Inverted Crop | ✓ | **60.0** | **65.0** | **70.0** | – | – | – | **59.0** | **64.0** | **69.0** | 2/2 |"
            in markdown(spec, summary).splitlines())
    cells = "".join(f'<td class="num best"><strong>{v}</strong></td>' if v != "–" else f'<td class="num">{v}</td>'
                    for v in rows[-1][2:-1]) + '<td class="num">2/2</td>'
    assert f"<tr><td>Inverted Crop</td><td>✓</td>{cells}</tr>" in render_html(spec, summary, None)


def test_a_pooled_dataset_leads_its_tables_with_the_pooled_numbers(tmp_path: Path) -> None:
    """ScanNet200's headline is pooled: the first AP columns are the pooled numbers, the scene mean after them, and
    the line under the title names both (tables.md and report.html)."""
    from dataclasses import replace

    from nvsmask3d.benchmark.tables import headline_note

    spec, summary = _spec_and_summary(tmp_path)
    spec = replace(spec, dataset="scannet200")
    [table] = paper_tables(spec, summary)
    header, rows = table.header, table.rows
    assert header[2:] == ["AP", "AP50", "AP25", "AP scene mean", "AP50 scene mean", "AP25 scene mean",
                          "AP scene mean spread", "AP50 scene mean spread", "AP25 scene mean spread", "scenes"]
    assert rows[0][2:8] == ["9.0", "14.0", "19.0", "10.0", "15.0", "20.0"]  # pooled first, then the scene mean
    # the paper reports no ScanNet200 numbers; the anchors' own pooled AP fills the pooled column
    assert table.published == frozenset({4, 5})
    assert rows[4] == ["OpenMask3D (Table 1)", "", "15.4"] + ["–"] * 8 + ["published"]
    assert rows[5][:3] == ["Open-YOLO 3D (Table 1)", "", "24.7"]
    assert table.note.startswith("Rows marked published: the methods' own publications, pooled")
    note = headline_note(spec, summary)
    assert note.startswith("AP / AP50 / AP25 in %: first the headline, pooled")
    assert note in markdown(spec, summary)
    replica_spec, _ = _spec_and_summary(tmp_path)
    assert headline_note(replica_spec, summary).startswith("AP / AP50 / AP25 in %: first the headline, scene mean")
