"""User text reaches the terminal as it is: paths with ``:x:`` (an emoji code) or ``[bold]`` (rich markup) are
printed character for character in error and warning lines, so they can be copied."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nvsmask3d.console import UserInputError, print_error, print_warning

ODD = "run:x:[bold]one:smile:[red]"
"""A folder name that rich would turn into emoji and bold text."""


def printed(capsys) -> list:
    return capsys.readouterr().out.splitlines()


def test_error_line_prints_the_path_as_it_is(tmp_path: Path, capsys) -> None:
    path = tmp_path / ODD / "proposals.pt"
    capsys.readouterr()
    print_error(UserInputError(f"{path}: proposals file not found"))
    assert printed(capsys) == [f"error: {path}: proposals file not found"]


def test_warning_line_prints_the_path_as_it_is(tmp_path: Path, capsys) -> None:
    path = tmp_path / ODD / "step-000000001.ckpt"
    capsys.readouterr()
    print_warning(f"{path}: unreadable (EOFError); removed, training resumes earlier")
    assert printed(capsys) == [f"{path}: unreadable (EOFError); removed, training resumes earlier"]


def test_a_proposals_warning_prints_the_file_name_as_it_is(tmp_path: Path, capsys) -> None:
    from nvsmask3d.data.proposals import load_proposals

    path = tmp_path / f"{ODD}.npy"
    np.save(path, np.array([[1, 0], [1, 0], [0, 0]], dtype=np.uint8))  # the second proposal is empty
    capsys.readouterr()
    load_proposals(path, num_points=3)
    assert printed(capsys) == [f"{ODD}.npy: dropped 1 of 2 empty proposals (no points)"]


def test_a_torn_benchmark_checkpoint_warning_prints_the_path_as_it_is(tmp_path: Path, capsys) -> None:
    from nvsmask3d.benchmark.training import usable_checkpoint

    folder = tmp_path / ODD
    folder.mkdir()
    (folder / "step-000000001.ckpt").write_bytes(b"")
    capsys.readouterr()
    assert usable_checkpoint(folder) is None
    assert printed(capsys) == [
        f"{folder / 'step-000000001.ckpt'}: unreadable (EOFError); removed, training resumes earlier"
    ]


def test_the_command_prints_an_error_path_as_it_is(tmp_path: Path, cli) -> None:
    config = tmp_path / ODD / "config.yml"
    config.parent.mkdir()
    config.write_text("")
    out = cli("eval", "--load-config", config)
    assert out.code == 2
    assert out.lines == [
        f"error: {config}: empty (pass the config.yml that ns-train nvsmask3d wrote in the run's folder)"
    ]


def test_a_table_prints_scene_names_as_they_are(capsys) -> None:
    from nvsmask3d.console import CONSOLE
    from nvsmask3d.eval.ap import print_ap_table

    scores = {"per_scene": {ODD: {"AP": 0.5}, "room0": {"AP": 0.25}}, "per_class": {"[red]chair": {"AP": 0.5}},
              "scene_mean": {"AP": 0.375, "num_scenes": 2}, "pooled": {"AP": 0.4}}
    capsys.readouterr()
    print_ap_table(scores, CONSOLE)
    text = capsys.readouterr().out
    assert ODD in text and "[red]chair" in text


@pytest.mark.parametrize("emoji", [":x:", ":smile:"])
def test_the_console_prints_emoji_codes_as_text(capsys, emoji: str) -> None:
    from nvsmask3d.console import CONSOLE

    capsys.readouterr()
    CONSOLE.print(f"a{emoji}b")
    assert printed(capsys) == [f"a{emoji}b"]
