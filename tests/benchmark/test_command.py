"""`nvsmask3d benchmark`: registered, documented, and every user mistake is one red line with exit status 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers.benchmark_inputs import run_cli


def _one_line_error(proc) -> str:
    text = proc.stdout.strip()  # (stderr may hold third-party import warnings)
    assert proc.returncode == 2, (proc.stdout + proc.stderr)[-3000:]
    assert "Traceback" not in proc.stdout + proc.stderr and len(text.splitlines()) == 1, text
    assert text.startswith("error: ")
    return text


def test_help_lists_the_options(tmp_path: Path) -> None:
    proc = run_cli(["benchmark", "--help"], cwd=tmp_path)
    assert proc.returncode == 0
    for opt in ("--dataset", "--data", "--scenes", "--configs", "--steps", "--train-arg", "--launcher", "--workers",
                "--slurm-partition", "--slurm-gpus-per-job", "--slurm-cpus-per-job", "--slurm-mem-gb",
                "--slurm-time-min", "--slurm-array-parallelism", "--slurm-extra", "--no-wait", "--collect",
                "--clip-model", "--clip-pretrained", "--clip-checkpoint", "--prompt", "--n-interp", "--top-k"):
        assert opt in proc.stdout, opt


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "--data ROOT is needed"),
        (["--data", "{root}", "--scenes", "nope"], "no scene nope (found: s0)"),
        (["--data", "{root}", "--configs", "table1"], "run SAM: pass --sam-checkpoint"),
        (["--data", "{root}", "--configs", "n_interp=-1"], "configuration n-1: --n-interp must be >= 0"),
        (["--data", "{root}", "--train-arg", "=1"], "expected KEY=VALUE"),
        (["--collect", "{root}"], "no benchmark.json here"),
    ],
)
def test_mistakes_are_one_line(tmp_path: Path, args, message) -> None:
    root = tmp_path / "data"
    for sub in ("color", "depth", "poses"):
        (root / "s0" / sub).mkdir(parents=True)
    proc = run_cli(["benchmark", *[a.format(root=root) for a in args], "--output", str(tmp_path / "out")],
                   cwd=tmp_path)
    assert message in _one_line_error(proc)
    assert not (tmp_path / "out").exists()  # nothing written for a refused command


def test_default_scenes(tmp_path: Path) -> None:
    from nvsmask3d.scripts.benchmark import PAPER_REPLICA_SCENES, Benchmark

    replica = tmp_path / "replica"
    for name in (*PAPER_REPLICA_SCENES, "extra"):
        (replica / name / "color").mkdir(parents=True)
    assert Benchmark(data=replica).resolve_scenes() == list(PAPER_REPLICA_SCENES)  # the paper's 8
    (replica / "office3" / "color").rmdir()
    (replica / "office3").rmdir()
    assert Benchmark(data=replica).resolve_scenes() == sorted(set(PAPER_REPLICA_SCENES) - {"office3"} | {"extra"})
    assert Benchmark(data=replica, scenes=["room1", "office0", "room1"]).resolve_scenes() == ["room1", "office0"]
    spp = tmp_path / "scannetpp"
    for name in ("aa11", "bb22", "cc33"):
        (spp / "data" / name / "dslr").mkdir(parents=True)
    assert Benchmark(data=spp, dataset="scannetpp").resolve_scenes() == ["aa11", "bb22", "cc33"]
    (spp / "splits").mkdir()
    (spp / "splits" / "nvs_sem_val.txt").write_text("cc33\naa11\n")
    assert Benchmark(data=spp, dataset="scannetpp").resolve_scenes() == ["cc33", "aa11"]  # the validation split
