"""``nvsmask3d run``: one command from a scene folder to labelled, exported instances; refusals before training."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Dict, List

import pytest

REAL_ROOM0 = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "replica-room0"


def checksums(folder: Path) -> Dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def listed_files(lines: List[str]) -> Dict[str, List[Path]]:
    """The final block's files by stage (after the 'files written' rule)."""
    start = next(i for i, line in enumerate(lines) if "files written" in line)
    stages: Dict[str, List[Path]] = {}
    stage = None
    for line in lines[start + 1:]:
        if line.startswith("Next:"):
            break
        if line.startswith("  "):
            stages[stage].append(Path(line.strip()))
        else:
            stage = line.strip()
            stages[stage] = []
    return stages


def test_run_trains_labels_and_exports_the_demo_and_lists_its_files(tiny_demo_root, tiny_clip_args, cli, tmp_path):
    before = checksums(tiny_demo_root / "demo")
    out = tmp_path / "outputs"
    r = cli("run", "--data", tiny_demo_root / "demo", "--dataparser", "replica", "--steps", "20",
            "--rasterizer", "torch", "--output-dir", out, *tiny_clip_args)
    assert r.code == 0, r.text
    assert "demo: training 20 steps (--steps), then labelling and export" in r.text
    files = listed_files(r.lines)
    assert list(files) == ["training", "labels", "export"]
    run = files["training"][0].parent
    assert run.parent == out / "demo" / "nvsmask3d"
    assert [p.name for p in files["training"]] == ["config.yml", "step-000000019.ckpt"]
    assert {p.name for p in files["labels"]} >= {"results.json", "predictions"}
    assert {p.name for p in files["export"]} == {"demo_instances.ply", "demo_classes.ply", "demo_legend.png",
                                                 "demo_splat.ply"}
    for paths in files.values():
        for path in paths:
            assert path.exists(), path
            assert run in path.parents
    results = json.loads((run / "results.json").read_text())
    assert 0.0 <= results["results"]["AP"] <= 1.0 and results["scenes"]["demo"]["labelled"] > 0
    assert results["scenes"]["demo"]["settings"]["top_k"] == 15  # Replica's, as eval resolves it
    assert (run / "predictions" / "demo.txt").is_file()
    assert checksums(tiny_demo_root / "demo") == before  # the user's scene is untouched


@pytest.mark.parametrize("args, line", [
    (["--data", "{tmp}/missing"], "--data {tmp}/missing: no such folder; pass the scene's folder"),
    (["--data", "{tmp}"], "holds no transforms.json (a capture); pass --dataparser"),
    (["--data", "{tmp}", "--dataparser", "nope"], "nope"),
    (["--data", "{tmp}", "--top-k", "0"], "--top-k"),
])
def test_run_refuses_in_one_line_before_any_work(args, line, cli, tmp_path, tiny_clip_args):
    out = tmp_path / "outputs"
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = cli("run", *argv, "--output-dir", out, *tiny_clip_args)
    assert r.code == 2, r.text
    assert len(r.lines) == 1 and line.replace("{tmp}", str(tmp_path)) in r.lines[0]
    assert not out.exists()


@pytest.mark.skipif(not REAL_ROOM0.is_dir(), reason=f"real Replica frames not found at {REAL_ROOM0}")
def test_run_labels_the_real_room0_capture_in_one_command(tiny_clip_args, cli, tmp_path):
    """20 real Replica room0 frames as an ns-process-data folder (depth, no PLY: fused; built-in proposals)."""
    from nvsmask3d.testing.capture import write_capture_from_demo

    before = checksums(REAL_ROOM0)
    capture = write_capture_from_demo(REAL_ROOM0.parent, REAL_ROOM0.name, tmp_path / "room0", ply=False,
                                      ground_truth=False, downscale=4, cache_dir=tmp_path / "replica_cache")
    out = tmp_path / "outputs"
    r = cli("run", "--data", capture, "--steps", "30", "--rasterizer", "torch", "--output-dir", out,
            "--vocabulary", "sofa, table, lamp, cushion, vase, picture", *tiny_clip_args)
    assert r.code == 0, r.text
    files = listed_files(r.lines)
    run = files["training"][0].parent
    results = json.loads((run / "results.json").read_text())
    scene = results["scenes"]["room0"]
    assert scene["labelled"] > 0 and results["results"] is None  # no ground truth: no AP
    assert {i["label"] for i in scene["instances"]} <= {"sofa", "table", "lamp", "cushion", "vase", "picture"}
    assert {p.name for p in files["export"]} == {f"room0{s}" for s in ("_instances.ply", "_classes.ply",
                                                                       "_legend.png", "_splat.ply")}
    assert checksums(REAL_ROOM0) == before
