"""DIR/report.html of a real tiny benchmark (one good scene, one broken), opened in headless Chromium."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest
from helpers.benchmark_inputs import clip_args, make_scenes, run_cli, truncate, write_tiny_clip

CONFIGS = ["n_interp=0,1", "fusion=wfb,average"]
IDS = ["n0_wfb", "n0_average", "n1_wfb", "n1_average"]
SIZE = (1280, 2600)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> Path:
    """The benchmark folder of CONFIGS on the scenes good and broken (a truncated depth map)."""
    root = tmp_path_factory.mktemp("report")
    data = make_scenes(root / "data", {"good": 0, "broken": 1})
    truncate(data / "broken" / "depth" / "3.png")
    clip = write_tiny_clip(root / "clip")
    out = root / "bench"
    proc = run_cli(["benchmark", "--data", str(data), "--output", str(out), "--configs", *CONFIGS, "--steps", "30",
                    "--save-every", "10", "--device", "cpu", "--top-k", "2", "--no-live", *clip_args(clip)], cwd=root)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    assert f"the page {out / 'report.html'}" in " ".join(proc.stdout.split())
    return out


def _lines(bench: Path, page: Path = None) -> List[str]:
    from nvsmask3d.testing.browser import page_text

    return page_text((page or bench / "report.html").as_uri()).splitlines()


def _contains_run(lines: List[str], run: List[str]) -> bool:
    return any(lines[i:i + len(run)] == run for i in range(len(lines) - len(run) + 1))


def _pct(v) -> str:
    return "–" if v is None else f"{100.0 * v:.1f}"


def test_page_text_has_the_summary_numbers_the_failed_scene_and_the_sheets(bench: Path, chromium: str) -> None:
    summary = json.loads((bench / "summary.json").read_text())
    lines = _lines(bench)
    assert lines[:2] == ["nvsmask3d benchmark: replica"] * 2  # the title, then the heading
    assert lines[2].startswith("2 scene(s), 1 complete; 30 training steps; CLIP nvsmask3d-tiny-test (weights ")
    # Every configuration's row of the grid table: its cells, then the numbers of summary.json in %.
    for cid, (n, fusion) in zip(IDS, [("0", "wfb"), ("0", "average"), ("1", "wfb"), ("1", "average")]):
        e = summary["configs"][cid]
        # one finished scene: no spread over scenes ("–"); bold cells are their own text nodes, as plain ones
        row = [n, fusion] + [_pct(e["scene_mean"][k]) for k in ("AP", "AP50", "AP25")] + ["–"] * 3 \
            + [_pct(e["pooled"][k]) for k in ("AP", "AP50", "AP25")] + ["1/2"]
        assert _contains_run(lines, row), (cid, row)
        per = e["per_scene"]["good"]
        assert _contains_run(lines, [cid, "missing", " / ".join(_pct(per[k]) for k in ("AP", "AP50", "AP25"))])
    # The failed scene, with the last error line its worker recorded.
    failed = summary["missing"]["broken"]
    assert failed["stage"] == "failed" and "3.png: truncated PNG depth map" in failed["error"]
    assert _contains_run(lines, ["broken", "failed", failed["error"], failed["log"], ", ".join(IDS)])
    assert "Failed or missing scenes (1)" in lines
    # The class list has no groups: no group table. AP per class: one chart per configuration.
    assert "By class group" not in lines
    assert [ln for ln in lines if ln in IDS][:4] == IDS  # the tables' and the charts' configuration names
    # The published rows of Replica's Table 1 close the grid table (the paper's numbers, no spread, no pooled).
    assert _contains_run(lines, ["NVSMask3D + SAM (Table 1)", "18.9", "23.9", "27.0"] + ["–"] * 6 + ["published"])
    # What CLIP saw: the sheets of the first configuration with interpolated views, 4 proposals (the default).
    assert _contains_run(lines, ["What CLIP saw"]) and "(n1_wfb, N_interp 1, 4 proposals)" in lines
    kept = {cid: sorted(p.name for p in (bench / "scenes" / "good" / cid / "prompts").glob("*.png")) for cid in IDS}
    assert kept == {"n1_wfb": [f"proposal_{i:04d}.png" for i in range(4)], "n0_wfb": [], "n0_average": [],
                    "n1_average": []}
    # Keeping them did not stop the next configuration from reading the prompt features from the cache.
    results = json.loads((bench / "scenes" / "good" / "n1_average" / "results.json").read_text())
    assert results["scenes"]["good"]["cached_features"] is True
    # Provenance and timings: the command that launched it, the CPU it ran on, every stage's seconds.
    prov = summary["provenance"]
    assert prov["launch"]["command"].startswith("nvsmask3d benchmark --data ")
    assert prov["machines"] and prov["machines"][0].startswith("CPU: ")
    assert set(summary["configs"]["n1_wfb"]["timings_s"]["mean"]) == {"load", "views", "prompts", "clip", "fusion",
                                                                       "labels", "total"}
    assert "Provenance" in lines and "Timings" in lines and prov["launch"]["command"] in lines


def _colour_pixels(png: Path, hex_colour: str, tol: int = 6) -> int:
    import cv2

    image = cv2.imread(str(png), cv2.IMREAD_COLOR)[..., ::-1].astype(int)
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(image - rgb).max(axis=-1) <= tol).sum())


def test_screenshot_shows_the_class_bars_and_the_failed_row(bench: Path, chromium: str, tmp_path: Path) -> None:
    from nvsmask3d.benchmark.report_html import BAR_COLOURS, render_html
    from nvsmask3d.benchmark.spec import BenchmarkSpec
    from nvsmask3d.testing.browser import screenshot

    summary = json.loads((bench / "summary.json").read_text())
    first = summary["configs"][IDS[0]]["per_class"]
    assert any((v["AP25"] or 0) > 0 for v in first.values()), first  # there are bars to draw
    shot = screenshot((bench / "report.html").as_uri(), tmp_path / "report.png", SIZE)
    import cv2

    assert cv2.imread(str(shot)).shape == (SIZE[1], SIZE[0], 3)
    with_bars = _colour_pixels(shot, BAR_COLOURS["AP25"])
    failed_row = _colour_pixels(shot, "#fff1f0", tol=1)
    # The same page without the per-class numbers: the bars' colour is gone, the rest stays.
    for e in summary["configs"].values():
        e["per_class"] = {}
    bare = tmp_path / "bare.html"
    bare.write_text(render_html(BenchmarkSpec.load(bench), summary, (bench / "ablation.png").read_bytes()))
    without = _colour_pixels(screenshot(bare.as_uri(), tmp_path / "bare.png", SIZE),
                             BAR_COLOURS["AP25"])
    assert with_bars > 300 and without < 20, (with_bars, without)
    assert failed_row > 20000, failed_row  # the failed scene's row is tinted


def test_page_is_self_contained(bench: Path) -> None:
    text = (bench / "report.html").read_text()
    assert re.findall(r"https?://", text) == []
    assert "<script" not in text and "<link" not in text and "@import" not in text and "url(" not in text
    sources = re.findall(r'src="([^"]*)"', text)
    # The ablation plot, one chart per configuration, the 4 contact sheets: every one inline.
    assert len(sources) == 1 + len(IDS) + 4
    assert all(s.startswith("data:image/png;base64,") for s in sources)


def test_every_string_is_escaped_and_class_groups_get_rows(bench: Path, chromium: str, tmp_path: Path) -> None:
    from nvsmask3d.benchmark.report_html import render_html
    from nvsmask3d.benchmark.spec import BenchmarkSpec

    summary = json.loads((bench / "summary.json").read_text())
    summary["missing"]["broken"]["error"] = 'RuntimeError: <img src=x onerror="alert(1)"> & more'
    groups: Dict[str, Dict[str, float]] = {"head": {"AP": 0.5, "AP50": 0.625, "AP25": 0.75},
                                           "common": {"AP": 0.25, "AP50": 0.3, "AP25": None},
                                           "tail": {"AP": 0.0, "AP50": 0.0, "AP25": 0.0}}
    summary["configs"]["n0_wfb"]["groups"] = groups
    page = render_html(BenchmarkSpec.load(bench), summary, None)
    assert "<img src=x" not in page and "RuntimeError: &lt;img src=x onerror=&quot;alert(1)&quot;&gt; &amp; more" in page
    path = tmp_path / "page.html"
    path.write_text(page)
    lines = _lines(bench, path)
    assert 'RuntimeError: <img src=x onerror="alert(1)"> & more' in lines
    assert "By class group" in lines and "AP against N_interp" not in lines  # no plot given
    for row in (["n0_wfb", "head", "50.0", "62.5", "75.0"], ["n0_wfb", "common", "25.0", "30.0", "–"],
                ["n0_wfb", "tail", "0.0", "0.0", "0.0"]):
        assert _contains_run(lines, row), row


def test_collect_writes_the_page_again(bench: Path) -> None:
    before = (bench / "report.html").read_bytes()
    (bench / "report.html").unlink()
    proc = run_cli(["benchmark", "--collect", str(bench)], cwd=bench.parent)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert (bench / "report.html").read_bytes() == before
    assert not list(bench.glob(".report.html.*"))  # nothing half-written left
