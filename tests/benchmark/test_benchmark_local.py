"""`nvsmask3d benchmark --launcher local` end to end on two demo scenes, one of them broken and then repaired."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers.benchmark_inputs import clip_args, make_scenes, run_cli, truncate

from nvsmask3d.datasets.registry import get_profile

CONFIGS = ["prompt=crop,segmented-gaussian", "n_interp=0", "+", "prompt=segmented-gaussian", "n_interp=1"]
IDS = ["crop_n0", "segmented-gaussian_n0", "segmented-gaussian_n1"]


def _bench(data: Path, out: Path, tiny_clip) -> list:
    return ["benchmark", "--data", str(data), "--output", str(out), "--configs", *CONFIGS, "--steps", "30",
            "--save-every", "10", "--device", "cpu", "--top-k", "2", "--no-live", *clip_args(tiny_clip)]


def _eval_alone(config_yml: Path, tiny_clip, settings, out: Path) -> dict:
    """What `nvsmask3d eval` gives on that scene alone (features recomputed, not read from the cache)."""
    from nvsmask3d.scripts.eval import Eval
    from nvsmask3d.settings.clip_options import ClipConfig

    clip = ClipConfig(model=tiny_clip["name"], pretrained=None, checkpoint=tiny_clip["weights"], device="cpu")
    Eval(load_config=[config_yml], settings=settings, clip=clip, output=out).main()
    return json.loads(out.read_text())


@pytest.mark.slow
def test_local_benchmark_survives_a_broken_scene_and_resumes_after_repair(tmp_path: Path, tiny_clip) -> None:
    from dataclasses import replace

    from nvsmask3d.settings.eval_options import EvalConfig

    data = make_scenes(tmp_path / "data", {"good": 0, "broken": 1})
    depth = data / "broken" / "depth" / "3.png"
    original = truncate(depth)
    out = tmp_path / "bench"

    # 1. The broken scene fails and is reported with its log and error line; the good one finishes.
    proc = run_cli(_bench(data, out, tiny_clip), cwd=tmp_path)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text[-4000:]
    assert json.loads((out / "scenes" / "good" / "status.json").read_text())["stage"] == "done"
    status = json.loads((out / "scenes" / "broken" / "status.json").read_text())
    log = out / "logs" / "broken" / "worker.log"
    assert status["stage"] == "failed" and status["log"] == "logs/broken/worker.log" and log.is_file()
    assert "3.png" in status["error"], status["error"]
    assert status["error"] in log.read_text().replace("\n", " ") or status["error"].split(": ")[0] in log.read_text()
    assert f"broken failed: {status['error'][:40]}" in " ".join(log.read_text().split())
    flat = " ".join(text.split())
    assert "broken failed:" in flat and str(log) in flat
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["missing"]) == ["broken"] and summary["missing"]["broken"]["log"] == str(log)
    tables = (out / "tables.md").read_text()
    assert "**Missing scenes**" in tables and f"- broken: failed: {status['error']} (log: `{log}`)" in tables
    assert (out / "tables.csv").is_file() and (out / "ablation.png").read_bytes()[:4] == b"\x89PNG"

    # 2. The good scene's numbers equal `nvsmask3d eval` on that scene alone.
    done_file = next((out / "scenes" / "good" / "train").rglob("train_done.json"))
    done = json.loads(done_file.read_text())
    assert done["config"] == "config.yml"  # relative to the run folder (the benchmark folder may move)
    for cid, overrides in zip(IDS, [dict(prompt="crop", n_interp=0), dict(prompt="segmented-gaussian", n_interp=0),
                                    dict(prompt="segmented-gaussian", n_interp=1)]):
        settings = replace(EvalConfig(top_k=2, use_cache=False), **overrides)
        alone = _eval_alone(done_file.parent / done["config"], tiny_clip, settings, tmp_path / f"eval_{cid}.json")["results"]
        mine = json.loads((out / "scenes" / "good" / cid / "results.json").read_text())["results"]
        assert mine["per_class"] == alone["per_class"]
        entry = summary["configs"][cid]
        # what ran, resolved: the --top-k option, the dataset's δ, the configuration's prompt
        replica = get_profile("replica").defaults
        assert (entry["settings"]["top_k"], entry["settings"]["depth_threshold"]) == (2, replica.depth_tolerance)
        assert entry["settings"]["sources"]["depth_threshold"] == "dataset"
        assert (entry["settings"]["prompt"], entry["settings"]["n_interp"]) == (overrides["prompt"],
                                                                                 overrides["n_interp"])
        for k in ("AP", "AP50", "AP25"):
            assert entry["per_scene"]["good"][k] == alone[k] == mine[k]
            assert entry["scene_mean"][k] == alone["scene_mean"][k]
            assert entry["pooled"][k] == alone[k]  # one scene: pooled = that scene
        assert entry["scenes"] == ["good"] and entry["missing"] == ["broken"]
        row = f"| {100 * alone['scene_mean']['AP']:.1f} | {100 * alone['scene_mean']['AP50']:.1f} |"
        assert row in tables
    # The dataparser checks every image and depth map before the first training step, so the broken scene failed
    # before any run finished.
    first_run = [p.parent for p in (out / "scenes" / "broken" / "train").rglob("train_done.json")]
    assert first_run == []
    good_results = {cid: (out / "scenes" / "good" / cid / "results.json").stat().st_mtime_ns for cid in IDS}

    # 3. Repaired, a rerun trains and evaluates only the broken scene; then both are in the tables.
    depth.write_bytes(original)
    proc = run_cli(_bench(data, out, tiny_clip), cwd=tmp_path)
    text = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 0, text[-4000:]
    assert "Up to date, skipped: good" in text and "To run: broken" in text
    assert {cid: (out / "scenes" / "good" / cid / "results.json").stat().st_mtime_ns for cid in IDS} == good_results
    assert json.loads((out / "scenes" / "broken" / "status.json").read_text())["stage"] == "done"
    # The repaired files make a new run: trained again, and evaluated on its checkpoint.
    runs = [p.parent for p in (out / "scenes" / "broken" / "train").rglob("train_done.json")]
    (second_run,) = set(runs) - set(first_run)
    for cid in IDS:
        checkpoint = json.loads((out / "scenes" / "broken" / cid / "results.json").read_text())["checkpoint"]
        assert Path(checkpoint).parent.parent == second_run
    assert "reusing the finished run" not in log.read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["missing"] == {}
    for cid in IDS:
        entry = summary["configs"][cid]
        assert entry["scenes"] == ["broken", "good"]  # table order: the scenes sorted
        per = entry["per_scene"]
        for k in ("AP", "AP50", "AP25"):
            assert entry["scene_mean"][k] == pytest.approx((per["good"][k] + per["broken"][k]) / 2, abs=1e-12)
    assert "**Missing scenes**" not in (out / "tables.md").read_text()

    # 4. Nothing left to do: no worker starts.
    proc = run_cli(_bench(data, out, tiny_clip), cwd=tmp_path)
    text = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 0 and "Up to date, skipped: broken, good" in text and "local worker" not in text
