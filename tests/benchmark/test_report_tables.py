"""The report as a paper's table, on hand-built results (nothing trained): the published rows and the best values
in tables.md and report.html, the spread over scenes, the provenance and timings, and which configuration's contact
sheets the page shows, with their ground-truth class."""

from __future__ import annotations

import html
import json
import subprocess
from pathlib import Path
from typing import Any, Dict

import numpy as np
import pytest

from nvsmask3d.benchmark import provenance as prov
from nvsmask3d.benchmark.grid import parse_configs
from nvsmask3d.benchmark.report_html import render_html
from nvsmask3d.benchmark.spec import BenchmarkSpec, TrainOptions, results_path, scene_dir
from nvsmask3d.benchmark.tables import markdown, paper_tables, scene_spread, spread_text
from nvsmask3d.benchmark.thumbnails import (
    PROMPTS_DIR,
    PromptKeeper,
    caption_lines,
    keeper_for,
    matched_truth,
    sheet_config,
)
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig

# Three scenes: AP 10 / 20 / 60 % (mean 30, sample std sqrt(0.07) = 26.458 %), AP50 and AP25 5 and 10 points above.
PER_SCENE = {"s0": {"AP": 0.1, "AP50": 0.15, "AP25": 0.2}, "s1": {"AP": 0.2, "AP50": 0.25, "AP25": 0.3},
             "s2": {"AP": 0.6, "AP50": 0.65, "AP25": 0.7}}


def _spec(tmp_path: Path, tokens, dataset: str = "replica", scenes=("s0", "s1", "s2")) -> BenchmarkSpec:
    return BenchmarkSpec(output=tmp_path, dataset=dataset, data=tmp_path, scenes=list(scenes),
                         configs=parse_configs(tokens), settings=EvalConfig(), clip=ClipConfig(),
                         train=TrainOptions(steps=30))


def _entry(mean: Dict[str, float], pooled: Dict[str, float], per_scene=None) -> Dict[str, Any]:
    per_scene = per_scene or {}
    return {"scenes": sorted(per_scene) or ["s0", "s1", "s2"], "missing": [], "per_scene": per_scene,
            "scene_mean": mean, "pooled": pooled, "spread": scene_spread(per_scene)}


def _table1_summary(spec: BenchmarkSpec) -> Dict[str, Any]:
    """table1-3d: OpenMask3D† (crop, no interpolation) at 12 / 20 / 25 %, NVSMask3D at 18 / 22 / 30 % (the
    per-scene numbers of PER_SCENE would give another mean: the spread is of the scenes, the mean as given)."""
    om3d, nvs = (c.id for c in spec.configs)
    return {"missing": {}, "configs": {
        om3d: _entry({"AP": 0.12, "AP50": 0.20, "AP25": 0.25}, {"AP": 0.11, "AP50": 0.19, "AP25": 0.24}),
        nvs: _entry({"AP": 0.18, "AP50": 0.22, "AP25": 0.30}, {"AP": 0.17, "AP50": 0.21, "AP25": 0.29}, PER_SCENE),
    }}


def test_scene_spread_by_hand() -> None:
    spread = scene_spread(PER_SCENE)
    assert spread["AP"]["std"] == pytest.approx(np.sqrt(0.07)) and spread["AP"]["scenes"] == 3
    assert (spread["AP"]["min"], spread["AP"]["max"]) == (0.1, 0.6)
    assert spread["AP25"]["std"] == pytest.approx(np.sqrt(0.07)) and spread["AP25"]["max"] == 0.7
    assert spread_text(spread["AP"]) == "±26.5 (10.0–60.0)"
    assert spread_text(spread["AP50"]) == "±26.5 (15.0–65.0)"
    # a scene without a number is left out (as the scene mean leaves it out); below two scenes no spread
    two = scene_spread({"a": {"AP": 0.2, "AP50": None, "AP25": 0.5}, "b": {"AP": 0.4, "AP50": 0.3, "AP25": None}})
    assert two["AP"] == {"std": pytest.approx(np.sqrt(0.02)), "min": 0.2, "max": 0.4, "scenes": 2}
    assert two["AP50"] == {"std": None, "min": 0.3, "max": 0.3, "scenes": 1} and spread_text(two["AP50"]) == "–"
    assert scene_spread({})["AP"] == {"std": None, "min": None, "max": None, "scenes": 0}


def test_table1_has_the_published_rows_and_the_best_values_in_bold(tmp_path: Path) -> None:
    spec = _spec(tmp_path, ["table1-3d"])
    summary = _table1_summary(spec)
    [table] = paper_tables(spec, summary)
    assert table.header == ["Method", "3D Mask", "2D Mask", "Camera Interpolation", "AP", "AP50", "AP25",
                            "AP spread", "AP50 spread", "AP25 spread", "AP pooled", "AP50 pooled", "AP25 pooled",
                            "scenes"]
    dash3 = ["–"] * 3
    assert table.rows == [
        ["OpenMask3D†", "Mask3D", "✗", "✗", "12.0", "20.0", "25.0", *dash3, "11.0", "19.0", "24.0", "3/3"],
        ["NVSMask3D", "Mask3D", "✗", "✓", "18.0", "22.0", "30.0", "±26.5 (10.0–60.0)", "±26.5 (15.0–65.0)",
         "±26.5 (20.0–70.0)", "17.0", "21.0", "29.0", "3/3"],
        ["OpenScene", "Mask3D", "✗", "✗", "10.9", "15.6", "17.3", *dash3, *dash3, "published"],
        ["OpenMask3D", "Mask3D", "SAM", "✗", "13.1", "18.4", "24.2", *dash3, *dash3, "published"],
        ["Open3DIS (only 3D)", "ISBNet + SuperPoint", "✗", "✗", "14.9", "18.8", "23.6", *dash3, *dash3, "published"],
        ["OpenMask3D†", "Mask3D", "✗", "✗", "14.9", "18.9", "22.5", *dash3, *dash3, "published"],
        ["NVSMask3D", "Mask3D", "✗", "✓", "17.8", "21.8", "26.4", *dash3, *dash3, "published"],
        ["NVSMask3D + SAM", "Mask3D", "SAM", "✓", "18.9", "23.9", "27.0", *dash3, *dash3, "published"],
    ]
    assert table.published == frozenset(range(2, 8))
    # AP and AP50: the paper's NVSMask3D + SAM (18.9, 23.9); AP25 ours (30.0); the pooled columns: ours alone
    assert table.best == frozenset({(7, 4), (7, 5), (1, 6), (1, 10), (1, 11), (1, 12)})
    lines = markdown(spec, summary).splitlines()
    assert ("| NVSMask3D + SAM | Mask3D | SAM | ✓ | **18.9** | **23.9** | 27.0 | – | – | – | – | – | – | published |"
            in lines)
    assert ("| NVSMask3D | Mask3D | ✗ | ✓ | 18.0 | 22.0 | **30.0** | ±26.5 (10.0–60.0) | ±26.5 (15.0–65.0) | "
            "±26.5 (20.0–70.0) | **17.0** | **21.0** | **29.0** | 3/3 |" in lines)
    note = ("Rows marked published: the NVSMask3D paper's Table 1, the mean over its 8 replica scenes, not measured "
            "here (sources: docs/benchmark.md, Published numbers). Bold: the best value of each AP column, measured "
            "or published.")
    assert note in lines
    page = render_html(spec, summary, None)
    num = '<td class="num">{}</td>'.format
    best = '<td class="num best"><strong>{}</strong></td>'.format
    assert ('<tr class="published"><td>NVSMask3D + SAM</td><td>Mask3D</td><td>SAM</td><td>✓</td>'
            + best("18.9") + best("23.9") + num("27.0") + num("–") * 6 + num("published") + "</tr>") in page
    assert (num("18.0") + num("22.0") + best("30.0") + num("±26.5 (10.0–60.0)")) in page
    assert f'<p class="note">{html.escape(note)}</p>' in page


def test_a_grid_gets_table1s_rows_and_a_dataset_without_published_numbers_none(tmp_path: Path) -> None:
    spec = _spec(tmp_path, ["n_interp=0,1"], dataset="scannetpp")
    summary = {"missing": {}, "configs": {c.id: _entry({"AP": 0.05, "AP50": 0.1, "AP25": 0.3}, {})
                                          for c in spec.configs}}
    [table] = paper_tables(spec, summary)
    assert [r[0] for r in table.rows] == ["0", "1", "OpenMask3D† (Table 1)", "OpenMask3D (Table 1)",
                                          "NVSMask3D (Table 1)", "NVSMask3D + SAM (Table 1)"]
    assert table.rows[-1][1:] == ["12.1", "19.6", "25.4"] + ["–"] * 6 + ["published"]
    # AP and AP50: the paper's NVSMask3D + SAM; AP25: ours, both configurations tie at 30.0 (both bold)
    assert table.best == frozenset({(5, 1), (5, 2), (0, 3), (1, 3)})
    assert "the mean over its 50 scannetpp scenes" in table.note
    demo = _spec(tmp_path, ["n_interp=0,1"], dataset="scannet")
    [plain] = paper_tables(demo, summary)
    assert len(plain.rows) == 2 and not plain.published and plain.note is None


# ------------------------------------------------------------------------------------------------------------------
# Provenance and timings
# ------------------------------------------------------------------------------------------------------------------


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(cwd), *args], capture_output=True, text=True, check=True).stdout.strip()


def test_git_commit_of_a_checkout_and_none_elsewhere(tmp_path: Path, monkeypatch) -> None:
    root = tmp_path / "checkout"
    (root / "nvsmask3d").mkdir(parents=True)
    (root / "nvsmask3d" / "__init__.py").write_text("")
    _git(root, "init", "-q")
    _git(root, "-c", "user.name=t", "-c", "user.email=t@t", "add", ".")
    _git(root, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x")
    head = _git(root, "rev-parse", "HEAD")
    assert prov.package_checkout(root / "nvsmask3d") == root
    assert prov.git_commit(root / "nvsmask3d") == head
    (root / "nvsmask3d" / "__init__.py").write_text("changed = 1\n")
    assert prov.git_commit(root / "nvsmask3d") == head + "+dirty"
    # an installed package (no .git above it), or no git on the PATH: none, never an error
    (tmp_path / "site" / "nvsmask3d").mkdir(parents=True)
    assert prov.package_checkout(tmp_path / "site" / "nvsmask3d") is None
    assert prov.git_commit(tmp_path / "site" / "nvsmask3d") is None
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert prov.git_commit(root / "nvsmask3d") is None


def test_command_line_and_machine() -> None:
    assert prov.command_line(["/opt/venv/bin/nvsmask3d", "benchmark", "--data", "my data", "--configs", "table1"]) \
        == "nvsmask3d benchmark --data 'my data' --configs table1"
    assert prov.command_line([]) == ""
    cli = Path(prov.__file__).resolve().parents[1] / "scripts" / "cli.py"  # python -m nvsmask3d.scripts.cli
    assert prov.command_line([str(cli), "benchmark", "--collect", "b"]) == "nvsmask3d benchmark --collect b"
    assert prov.command_line(["/home/me/run.py", "x"]) == "run.py x"
    assert prov.machine_name("cpu").startswith("CPU: ") and len(prov.machine_name("cpu")) > len("CPU: ")
    record = prov.launch_record(argv=["nvsmask3d", "benchmark"])
    assert set(record) == {"command", "version", "commit"} and record["command"] == "nvsmask3d benchmark"


def test_the_command_names_the_benchmark_folder_dir(tmp_path: Path) -> None:
    """The folder may be copied or moved: its recorded command names no path of it."""
    out = tmp_path / "bench"
    argv = ["nvsmask3d", "benchmark", "--data", str(tmp_path / "data"), "--output", str(out), "--configs", "table2"]
    assert prov.command_line(argv, out) == f"nvsmask3d benchmark --data {tmp_path / 'data'} --output DIR --configs table2"
    assert prov.command_line(["nvsmask3d", "benchmark", f"--output={out}/"], out) == "nvsmask3d benchmark --output=DIR"
    assert prov.launch_record(out, argv)["command"].endswith("--output DIR --configs table2")


def _write_result(spec: BenchmarkSpec, scene: str, config_id: str, timings: Dict[str, float], total: float,
                  machine: str = None) -> None:
    path = results_path(spec, scene, config_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {"scenes": {scene: {"timings_s": timings}}, "total_time_s": total}
    if machine is not None:
        record["machine"] = machine
    path.write_text(json.dumps(record))


def test_provenance_and_timings_in_summary_and_page(tmp_path: Path) -> None:
    spec = _spec(tmp_path, ["n_interp=0,1"], scenes=("s0", "s1"))
    spec.provenance = {"command": "nvsmask3d benchmark --data d --configs n_interp=0,1", "version": "0.1.0",
                       "commit": "0123456789abcdef0123456789abcdef01234567"}
    spec.clip = ClipConfig(model="ViT-L-14-336", pretrained="openai", checkpoint=tmp_path / "clip.bin")
    (tmp_path / "clip.bin").write_bytes(b"x" * 1234)
    n0, n1 = (c.id for c in spec.configs)
    stages = {"load": 1.0, "views": 2.0, "prompts": 3.0, "clip": 4.0, "fusion": 0.5, "labels": 0.25}
    _write_result(spec, "s0", n0, stages, 11.0, "NVIDIA H100 80GB HBM3")
    _write_result(spec, "s1", n0, {k: 3 * v for k, v in stages.items()}, 33.0, "NVIDIA H100 80GB HBM3")
    _write_result(spec, "s0", n1, stages, 12.0)  # a result of a version that recorded no machine
    status = tmp_path / "scenes" / "s0" / "status.json"
    status.write_text(json.dumps({"stage": "done", "train_s": 180.5}))
    done = {n0: ["s0", "s1"], n1: ["s0"]}
    record = prov.provenance(spec, done)
    assert record["launch"] == spec.provenance
    assert record["clip"] == {"model": "ViT-L-14-336", "pretrained": "openai", "checkpoint": str(tmp_path / "clip.bin"),
                              "checkpoint_bytes": 1234}
    assert record["machines"] == ["NVIDIA H100 80GB HBM3"]
    assert record["report"]["version"] == "0.1.0"
    timings = prov.config_timings(spec, n0, done[n0])
    assert timings["per_scene"]["s1"] == {**{k: 3 * v for k, v in stages.items()}, "total": 33.0}
    assert timings["mean"] == {**{k: 2 * v for k, v in stages.items()}, "total": 22.0}
    assert prov.training_times(spec) == {"s0": 180.5}
    # An earlier folder (no launch record): none, not the collecting process's
    spec_old = _spec(tmp_path, ["n_interp=0,1"], scenes=("s0", "s1"))
    assert prov.provenance(spec_old, done)["launch"] == {"command": None, "version": None, "commit": None}
    # benchmark.json keeps the launch record
    spec.save()
    assert BenchmarkSpec.load(tmp_path).provenance == spec.provenance
    summary = {"missing": {}, "provenance": record, "training_s": prov.training_times(spec), "configs": {
        n0: {**_entry({"AP": 0.1, "AP50": 0.2, "AP25": 0.3}, {}), "timings_s": timings},
        n1: {**_entry({"AP": 0.1, "AP50": 0.2, "AP25": 0.3}, {}), "timings_s": prov.config_timings(spec, n1, ["s0"])}}}
    page = render_html(spec, summary, None)
    assert ("<dt>command</dt><dd><code>nvsmask3d benchmark --data d --configs n_interp=0,1</code></dd>" in page)
    assert "<dd>0.1.0 (commit 0123456789abcdef0123456789abcdef01234567); this page: 0.1.0" in page
    assert f"<dd>ViT-L-14-336: {tmp_path / 'clip.bin'} (1234 bytes), pretrained tag openai</dd>" in page
    assert "<dt>machine</dt><dd>NVIDIA H100 80GB HBM3</dd>" in page
    cells = "".join(f'<td class="num">{v}</td>' for v in ("2.0", "4.0", "6.0", "8.0", "1.0", "0.5", "22.0"))
    assert f"<tr><td>{n0}</td>{cells}</tr>" in page
    assert '<tr><td>s0</td><td class="num">180.5</td></tr>' in page


# ------------------------------------------------------------------------------------------------------------------
# Contact sheets
# ------------------------------------------------------------------------------------------------------------------


def test_the_sheets_come_from_the_first_configuration_with_interpolated_views(tmp_path: Path) -> None:
    spec = _spec(tmp_path, ["table2"])  # crop n0, crop n1, blur n1, segmented-gaussian n1
    ids = [c.id for c in spec.configs]
    assert sheet_config(spec.configs, spec.settings).id == ids[1] == "crop_n1_wfb_a0.5_no-sam"
    assert sheet_config(parse_configs(["n_interp=0"]), EvalConfig()).id == "n0"  # none interpolates: the first
    # protocol-filled: with no n_interp override the protocol's (paper: 1) counts
    assert sheet_config(parse_configs(["prompt=crop"]), EvalConfig()).id == "crop"
    folder = scene_dir(spec, "s0")
    keepers = [keeper_for(4, "s0", folder, c, spec.configs, spec.settings) for c in spec.configs]
    assert [k is not None for k in keepers] == [False, True, False, False]
    assert keeper_for(0, "s0", folder, spec.configs[1], spec.configs, spec.settings) is None
    # An earlier version kept crop_n0's sheets: the page shows the interpolated configuration's once it has some.
    import cv2

    tile = np.full((10, 12, 3), 200, np.uint8)
    for cid in (ids[0], ids[1]):
        (folder / cid / PROMPTS_DIR).mkdir(parents=True)
        cv2.imwrite(str(folder / cid / PROMPTS_DIR / "proposal_0003.png"), tile)
    assert keeper_for(4, "s0", folder, spec.configs[1], spec.configs, spec.settings) is None  # has its sheets
    summary = {"missing": {}, "configs": {c.id: _entry({}, {}) for c in spec.configs}}
    page = render_html(spec, summary, None)
    assert f"<h3>s0 <span class=\"note\">({ids[1]}, N_interp 1, 1 proposals)</span></h3>" in page
    for f in (folder / ids[1] / PROMPTS_DIR).iterdir():
        f.unlink()
    page = render_html(spec, summary, None)
    assert f"<h3>s0 <span class=\"note\">({ids[0]}, N_interp 0, 1 proposals)</span></h3>" in page


def test_matched_truth_and_the_caption_by_hand() -> None:
    # points 0..9; ground truth: instance 5001 (class 5) on 0..3, instance 7002 (class 7) on 4..9
    gt = np.array([5001] * 4 + [7002] * 6)
    mask = np.zeros(10, bool)
    mask[2:6] = True  # 2 points of each: IoU 2 / (4 + 4 - 2) = 1/3 and 2 / (4 + 6 - 2) = 1/4
    assert matched_truth(mask, gt) == (5001, pytest.approx(1 / 3))
    mask[6] = True  # 3 of 7002: 3 / (5 + 6 - 3) = 3/8 > 2 / (5 + 4 - 2) = 2/7
    assert matched_truth(mask, gt) == (7002, pytest.approx(3 / 8))
    assert matched_truth(mask, np.where(gt == 5001, 5, 0)) is None  # ids below 1000 are no instances
    replica = get_class_list("replica")
    names = replica.id_to_name
    cls_a, cls_b = sorted(names)[:2]
    gt = np.array([cls_a * 1000 + 1] * 4 + [cls_b * 1000 + 2] * 6)
    assert caption_lines(cls_b, 0.314, replica, mask, gt) == [f"predicted: {names[cls_b]} (0.31)",
                                                             f"truth: {names[cls_b]} (IoU 0.38)"]
    assert caption_lines(cls_a, 0.5, replica) == [f"predicted: {names[cls_a]} (0.50)"]
    assert caption_lines(cls_a, 0.5, replica, mask, np.zeros(10, int))[1] == "truth: none (no ground-truth instance)"


def test_the_keeper_writes_the_truth_beside_the_prediction(tmp_path: Path, monkeypatch) -> None:
    import nvsmask3d.benchmark.thumbnails as thumbnails

    written = {}

    def fake_sheet(path, batch, m, title, lines, **kwargs):
        written[Path(path).name] = (title, lines)
        return Path(path)

    monkeypatch.setattr(thumbnails, "save_contact_sheet", fake_sheet)
    replica = get_class_list("replica")
    cls = sorted(replica.id_to_name)[0]
    keeper = PromptKeeper("room0", 2)
    keeper.labelled_order = [4, 9]  # labelled rows: proposal 4 is row 0, proposal 9 row 1
    keeper.kept = {9: (21, None)}
    masks = np.zeros((2, 6), bool)
    masks[1, :3] = True
    gt = np.array([cls * 1000 + 3] * 3 + [0] * 3)
    keeper.write(tmp_path, np.array([0, cls]), np.array([0.9, 0.25]), replica, masks, gt)
    name = replica.id_to_name[cls]
    assert written == {"proposal_0021.png": ("room0 proposal 21", [f"predicted: {name} (0.25)",
                                                                    f"truth: {name} (IoU 1.00)"])}
    keeper.write(tmp_path, np.array([0, cls]), np.array([0.9, 0.25]), replica)  # no ground truth: the prediction
    assert written["proposal_0021.png"][1] == [f"predicted: {name} (0.25)"]
