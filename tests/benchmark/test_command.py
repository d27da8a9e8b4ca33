"""`nvsmask3d benchmark`: registered, documented, and every user mistake is one red line with exit status 2."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, List

import pytest
from helpers.benchmark_inputs import make_scenes, run_cli
from helpers.file_checksums import checksums


def _one_line_error(proc) -> str:
    text = proc.stdout.strip()  # (stderr may hold third-party import warnings)
    assert proc.returncode == 2, (proc.stdout + proc.stderr)[-3000:]
    assert "Traceback" not in proc.stdout + proc.stderr and len(text.splitlines()) == 1, text
    assert text.startswith("error: ")
    return text


def test_help_lists_the_options(tmp_path: Path) -> None:
    proc = run_cli(["benchmark", "--help"], cwd=tmp_path, env={"COLUMNS": "80"})  # one column of options
    assert proc.returncode == 0
    for opt in ("--dataset", "--data", "--scenes", "--configs", "--steps", "--train-arg", "--launcher", "--workers",
                "--slurm.partition", "--slurm.gpus-per-job", "--slurm.cpus-per-job", "--slurm.mem-gb",
                "--slurm.time-min", "--slurm.array-parallelism", "--slurm.extra", "--no-wait", "--collect",
                "--prompt", "--n-interp", "--top-k",
                "--clip.model", "--clip.pretrained", "--clip.checkpoint", "--clip.model-config", "--clip.precision"):
        assert opt in proc.stdout, opt
    # --launcher's choices and help are the launcher registry's
    import typing

    from nvsmask3d.benchmark.launcher_registry import launcher_help
    from nvsmask3d.scripts import benchmark

    text = " ".join(proc.stdout.replace("│", " ").split())  # tyro's layout depends on the longest metavar
    assert "--launcher {local,slurm} local: worker processes on this machine; slurm: a SLURM job array" in text
    [arg] = typing.get_type_hints(benchmark.Benchmark, include_extras=True)["launcher"].__metadata__
    assert (arg.metavar, arg.help) == ("{local,slurm}", launcher_help()) == (
        "{local,slurm}", "local: worker processes on this machine; slurm: a SLURM job array with one job per scene.")


def test_clip_options_are_the_nested_clip_config(tmp_path: Path) -> None:
    import tyro

    from nvsmask3d.scripts.benchmark import Benchmark
    from nvsmask3d.scripts.cli import Commands
    from nvsmask3d.settings.clip_options import ClipConfig

    weights, arch = tmp_path / "w.pt", tmp_path / "tiny.json"
    nested = ["benchmark", "--data", str(tmp_path), "--clip.model", "tiny", "--clip.pretrained", "None",
              "--clip.checkpoint", str(weights), "--clip.model-config", str(arch), "--clip.precision", "fp32"]
    parsed = [tyro.cli(Commands, args=nested)]
    assert isinstance(parsed[0], Benchmark)
    assert parsed[0].clip == ClipConfig(model="tiny", pretrained=None, checkpoint=weights, model_config=arch,
                                        precision="fp32")
    assert Benchmark().clip == ClipConfig()  # the defaults of nvsmask3d eval


def test_slurm_options_are_the_nested_slurm_options(tmp_path: Path) -> None:
    import tyro

    from nvsmask3d.scripts.benchmark import Benchmark
    from nvsmask3d.scripts.cli import Commands
    from nvsmask3d.settings.slurm import SlurmOptions

    nested = ["benchmark", "--data", str(tmp_path), "--launcher", "slurm", "--slurm.partition", "gpu",
              "--slurm.gpus-per-job", "2", "--slurm.cpus-per-job", "4", "--slurm.mem-gb", "None",
              "--slurm.time-min", "60", "--slurm.array-parallelism", "3", "--slurm.extra", "account=mylab",
              "--slurm.extra", "exclusive"]
    parsed = [tyro.cli(Commands, args=nested)]
    assert isinstance(parsed[0], Benchmark)
    assert parsed[0].slurm == SlurmOptions(partition="gpu", gpus_per_job=2, cpus_per_job=4, mem_gb=None,
                                           time_min=60, array_parallelism=3, extra=["account=mylab", "exclusive"])
    assert Benchmark().slurm == SlurmOptions() == SlurmOptions(None, 1, 8, 64, 240, 64, [])


def test_clip_files_must_exist_and_travel_as_absolute_paths(tmp_path: Path, monkeypatch) -> None:
    from nvsmask3d.console import UserInputError
    from nvsmask3d.scripts.benchmark import Benchmark
    from nvsmask3d.settings.clip_options import ClipConfig

    for sub in ("color", "depth", "poses"):
        (tmp_path / "data" / "s0" / sub).mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.json").write_text("{}")
    with pytest.raises(UserInputError, match="--clip.checkpoint w.pt: not found"):
        Benchmark(data=Path("data"), clip=ClipConfig(checkpoint=Path("w.pt"))).spec()
    with pytest.raises(UserInputError, match="--clip.model-config nope.json: not found"):
        Benchmark(data=Path("data"), clip=ClipConfig(model_config=Path("nope.json"))).spec()
    (tmp_path / "w.pt").write_bytes(b"weights")
    clip = ClipConfig(model="tiny", checkpoint=Path("w.pt"), model_config=Path("tiny.json"), cache_dir=Path("hub"),
                      batch_size=3)
    spec = Benchmark(data=Path("data"), clip=clip).spec()
    assert spec.clip == ClipConfig(model="tiny", checkpoint=tmp_path / "w.pt", model_config=tmp_path / "tiny.json",
                                   cache_dir=tmp_path / "hub", batch_size=3)


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "--data ROOT is needed"),
        (["--data", "{root}", "--scenes", "nope"], "no scene nope (found: s0)"),
        (["--data", "{root}", "--scenes", *[f"n{i}" for i in range(12)]],
         "no scene n0, n1, n2, n3, n4, n5, n6, n7, n8, n9 and 2 more (found: s0)"),  # a split's hundreds, shortened
        (["--data", "{root}", "--configs", "table1"], "run SAM: pass --sam-checkpoint"),
        (["--data", "{root}", "--vocabulary", "chair, lamp"], "--vocabulary: the benchmark scores each dataset's own "
         "class list (its tables are the paper's); label scenes with your own words with nvsmask3d eval --vocabulary"),
        (["--data", "{root}", "--configs", "n_interp=-1"], "configuration n-1: --n-interp must be in [0, 32], got -1"),
        (["--data", "{root}", "--train-arg", "=1"], "expected KEY=VALUE"),
        (["--data", "{root}", "--launcher", "nope"], "error: --launcher nope: no such launcher (registered: local, "
         "slurm)"),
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
    from nvsmask3d.datasets.replica import PAPER_SCENES as PAPER_REPLICA_SCENES
    from nvsmask3d.scripts.benchmark import Benchmark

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


@dataclass
class _NoteOptions:
    """The options of the test's launcher."""

    note: str = "from the registry's defaults"
    """Recorded with each launch."""


@dataclass
class _RecordingLauncher:
    """A launcher that starts nothing and records what it was asked to launch (a scheduler's: the command leaves
    its jobs running)."""

    options: _NoteOptions = field(default_factory=_NoteOptions)
    """Its options."""
    name: ClassVar[str] = "recording"
    scheduled: ClassVar[bool] = True
    launches: ClassVar[List[Any]] = []

    def launch(self, spec, scenes, into, *, wait=True):
        self.launches.append((list(scenes), self.options.note, wait, spec.output))
        return into

    def stop(self, launched) -> None:
        return None

    def state(self, job) -> str:
        return "UNKNOWN"

    def job_id(self, job) -> str:
        return "0"

    def log_path(self, job, stream) -> Path:
        return Path(stream)

    def reattach(self, folder, job_id) -> None:
        return None


def test_a_registered_launcher_is_a_choice_and_is_the_one_that_runs(tmp_path: Path, monkeypatch, capsys) -> None:
    import tyro

    from nvsmask3d.benchmark import launcher_registry as registry
    from nvsmask3d.benchmark.launchers import Launcher, LocalLauncher, SlurmLauncher
    from nvsmask3d.scripts.cli import Commands
    from nvsmask3d.settings.local import LocalOptions
    from nvsmask3d.settings.slurm import SlurmOptions

    assert [(e.name, e.options, e.load()) for e in registry.LAUNCHERS.values()] == [
        ("local", LocalOptions, LocalLauncher), ("slurm", SlurmOptions, SlurmLauncher)]
    assert all(e.load().name == e.name for e in registry.LAUNCHERS.values())
    entry = registry.LauncherEntry("recording", "records what it launches", _NoteOptions, lambda: _RecordingLauncher)
    monkeypatch.setitem(registry.LAUNCHERS, entry.name, entry)
    with pytest.raises(ValueError, match="^a launcher named 'recording' is registered already$"):
        registry.register_launcher(entry)
    assert isinstance(_RecordingLauncher(), Launcher)
    assert registry.launcher_help() == ("local: worker processes on this machine; slurm: a SLURM job array with one "
                                        "job per scene; recording: records what it launches.")
    data = make_scenes(tmp_path / "data", {"s0": 0})
    before = checksums(data)
    monkeypatch.setattr(_RecordingLauncher, "launches", [])
    out = tmp_path / "out"
    command = tyro.cli(Commands, args=["benchmark", "--data", str(data), "--output", str(out), "--launcher",
                                        "recording", "--no-wait", "--workers", "3", "--slurm.partition", "gpu"])
    assert command._launcher() == _RecordingLauncher(_NoteOptions())  # its options: no group of its own here
    command.main()
    assert _RecordingLauncher.launches == [(["s0"], "from the registry's defaults", False, out.resolve())]
    assert "Submitted. Gather the tables later with: nvsmask3d benchmark --collect" in capsys.readouterr().out
    assert checksums(data) == before
    # The built-in launchers take the options of their groups.
    command.launcher = "local"
    assert command._launcher() == LocalLauncher(LocalOptions(workers=3))
    command.launcher = "slurm"
    assert command._launcher() == SlurmLauncher(SlurmOptions(partition="gpu"))
