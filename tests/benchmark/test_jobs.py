"""The per-scene job: a scene's failure goes to its status and log, never up; scenes are claimed once."""

from __future__ import annotations

import json
import os
from pathlib import Path

from nvsmask3d.benchmark.grid import parse_configs
from nvsmask3d.benchmark.jobs import claim, run_scene
from nvsmask3d.benchmark.spec import BenchmarkSpec, TrainOptions
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig


def test_a_failing_scene_is_reported_in_its_status_and_log(tmp_path: Path, capsys) -> None:
    (tmp_path / "data").mkdir()
    spec = BenchmarkSpec(tmp_path / "out", "replica", tmp_path / "data", ["gone"], parse_configs([]), EvalConfig(),
                         ClipConfig(model="m", pretrained=None), TrainOptions(steps=3, device="cpu"))
    with capsys.disabled():  # the worker's own stdout and stderr (file descriptors 1 and 2) go to its log
        status = run_scene(spec, "gone", job_id="7_1")  # no such scene: fails before training, does not raise
    log = tmp_path / "out" / "logs" / "gone" / "worker.log"
    assert status["stage"] == "failed" and status["error"].startswith("UserInputError: ")
    assert str(tmp_path / "data") in status["error"]
    assert status["log"] == "logs/gone/worker.log" and status["job_id"] == "7_1" and status["host"] == os.uname().nodename
    assert json.loads((tmp_path / "out" / "scenes" / "gone" / "status.json").read_text()) == status
    text = " ".join(log.read_text().split())
    assert "Traceback" in text and f"gone failed: {status['error'][:40]}" in text


def test_a_scene_is_claimed_once(tmp_path: Path) -> None:
    claims = tmp_path / "claims"
    assert claim(claims, "a") and not claim(claims, "a") and claim(claims, "b")
    assert (claims / "a").read_text() == f"{os.getpid()} {os.uname().nodename}\n"
