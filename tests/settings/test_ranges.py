"""Every numeric option has a range in one table (nvsmask3d/settings/ranges.py), checked before any work.

A value out of range is one line naming the option, its value and the range, with exit status 2 and nothing
written: ``--n-interp 100000`` (which ran for minutes), ``--intrinsics-size 0 0`` (a ZeroDivisionError in the
ScanNet dataparser), ``demo-scene --width 100000`` (a 75 GB allocation). The table covers every numeric field of
every command's options and of the dataparsers' configurations: a new option without a range fails here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
import typing
from pathlib import Path
from typing import Dict, Iterator, Tuple

import pytest

from nvsmask3d.settings.ranges import RANGES, check_options, flag_name


def checksums(folder: Path) -> Dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _numeric(annotation) -> bool:
    """Whether a resolved annotation is a number, an optional number or a tuple of numbers (bool excluded)."""
    if annotation in (int, float):
        return True
    args = [a for a in typing.get_args(annotation) if a is not type(None) and a is not Ellipsis]
    return bool(args) and all(_numeric(a) for a in args)


def numeric_flags(cls, prefix: str = "--") -> Iterator[Tuple[str, str]]:
    """(flag, Class.field) of every numeric field of an options dataclass and of those nested in it (as
    :func:`check_options` names them)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        if f.name.startswith("_"):
            continue
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            inner = prefix if "OmitArgPrefixes" in str(f.type) else f"{flag_name(f.name, prefix)}."
            yield from numeric_flags(type(default), inner)
        elif _numeric(typing.get_args(hints[f.name])[0] if typing.get_origin(hints[f.name]) is typing.Annotated
                      else hints[f.name]):
            yield flag_name(f.name, prefix), f"{cls.__name__}.{f.name}"


def _options_classes():
    from nvsmask3d.datasets.capture.dataparser import CaptureDataParserConfig
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig
    from nvsmask3d.datasets.scannetpp.dataparser import ScanNetppDataParserConfig
    from nvsmask3d.scripts.cli import AP, Benchmark, Demo, DemoSceneConfig, Eval, Export, Prompts, Query

    return [DemoSceneConfig, Demo, Eval, Export, Query, Prompts, Benchmark, AP, ReplicaDataParserConfig,
            ScanNetDataParserConfig, ScanNetppDataParserConfig, CaptureDataParserConfig]


def test_every_numeric_option_of_every_command_and_dataparser_has_a_range() -> None:
    flags = {flag: where for cls in _options_classes() for flag, where in numeric_flags(cls)}
    assert len(flags) > 40  # the walk found the options (evaluation, CLIP, SLURM, demo, dataparsers)
    unranged = sorted(f"{where} ({flag})" for flag, where in flags.items() if flag not in RANGES)
    assert unranged == []
    assert sorted(set(RANGES) - set(flags)) == []  # and the table names no option that is gone


def test_every_default_is_in_its_range() -> None:
    for cls in _options_classes():
        required = {f.name: Path("x") for f in dataclasses.fields(cls)
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
        if cls.__name__ == "Query":
            required["text"] = "a chair"
        check_options(cls(**required))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["eval", "--load-config", "{run}", "--n-interp", "100000"], "--n-interp must be in [0, 32], got 100000"),
        (["eval", "--load-config", "{run}", "--top-k", "5000"], "--top-k must be in [1, 100], got 5000"),
        (["eval", "--load-config", "{run}", "--clip.batch-size", "1000000"],
         "--clip.batch-size must be in [1, 4096], got 1000000"),
        (["eval", "--load-config", "{run}", "--depth-threshold", "inf"], "--depth-threshold must be in (0, 10], got inf"),
        (["eval", "--load-config", "{run}", "--depth-threshold", "nan"], "--depth-threshold must be in (0, 10], got nan"),
        (["query", "--load-config", "{run}", "--text", "a chair", "--sam-rounds", "1000"],
         "--sam-rounds must be in [1, 100], got 1000"),
        (["prompts", "--load-config", "{run}", "--save-prompts", "{out}", "--max-proposals", "0"],
         "--max-proposals must be in [1, 1000000], got 0"),
        (["demo-scene", "--output", "{out}", "--width", "100000", "--height", "100000"],
         "--width must be in [16, 4096], got 100000"),
        (["demo-scene", "--output", "{out}", "--num-frames", "10000000"],
         "--num-frames must be in [2, 10000], got 10000000"),
        (["benchmark", "--data", "{data}", "--output", "{out}", "--steps", "1000000000"],
         "--steps must be in [1, 1000000], got 1000000000"),
        (["benchmark", "--data", "{data}", "--output", "{out}", "--slurm.mem-gb", "0"],
         "--slurm.mem-gb must be in (0, 16384], got 0.0"),
    ],
)
def test_an_option_out_of_range_is_one_line_before_any_work(cli, tiny_demo_root: Path, tmp_path: Path, args,
                                                            message) -> None:
    run = tmp_path / "config.yml"  # never read: the option is refused first
    out = tmp_path / "out"
    before = checksums(tiny_demo_root)
    result = cli(*(a.format(run=run, out=out, data=tiny_demo_root) for a in args))
    assert (result.code, result.lines) == (2, [f"error: {message}"])
    assert not out.exists() and checksums(tiny_demo_root) == before


def test_ns_train_refuses_intrinsics_size_zero_before_writing_the_run(capsys, tiny_demo_root: Path,
                                                                      tmp_path: Path) -> None:
    """``--intrinsics-size 0 0`` divided by zero in the ScanNet dataparser; now it is refused with the other
    options, before config.yml is written."""
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion
    from nerfstudio.scripts.train import main

    data = tmp_path / "scannet"
    shutil.copytree(tiny_demo_root, data)
    before = checksums(data)
    config = tyro.cli(AnnotatedBaseConfigUnion, args=[
        "nvsmask3d", "--output-dir", str(tmp_path / "out"), "--vis", "tensorboard", "--machine.device-type", "cpu",
        "nvsmask3d-scannet", "--data", str(data), "--sequence", "demo", "--intrinsics-size", "0", "0"])
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(config)
    assert exit_.value.code == 2
    errors = [line for line in capsys.readouterr().out.splitlines() if line.startswith("error:")]
    assert errors == ["error: --intrinsics-size must be in [1, 65536], got 0 0"]
    assert not (tmp_path / "out").exists() and checksums(data) == before


def test_a_dataparser_built_from_a_config_checks_its_options_before_reading(tiny_demo_root: Path) -> None:
    from nvsmask3d.console import UserInputError
    from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig

    config = ScanNetDataParserConfig(data=tiny_demo_root, sequence="demo", intrinsics_size=(1296, 0))
    with pytest.raises(UserInputError) as err:
        config.setup()
    assert str(err.value) == f"{tiny_demo_root}: --intrinsics-size must be in [1, 65536], got 1296 0"


def test_the_message_names_the_option_its_value_and_the_range() -> None:
    from nvsmask3d.console import UserInputError
    from nvsmask3d.settings.ranges import Range, check_option

    assert str(Range(0, 1, low_open=True)) == "(0, 1]" and str(Range(0.002, 0.5)) == "[0.002, 0.5]"
    check_option("--n-interp", 32)
    check_option("--n-interp", None)  # unset: the dataset's default
    check_option("--not-an-option", -5)  # no range: not checked
    for value, shown in ((33, "33"), (-1, "-1"), (True, "True"), ("3", "3")):
        with pytest.raises(UserInputError) as err:
            check_option("--n-interp", value)
        kind = "a number in" if isinstance(value, (bool, str)) else "in"
        assert str(err.value) == f"--n-interp must be {kind} [0, 32], got {shown}"
