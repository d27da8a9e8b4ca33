"""Bad options and outputs: one ``error:`` line, exit status 2, before any scene is loaded, and nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest


def _one_error(result, *fragments: str) -> str:
    assert result.code == 2, result.text
    assert len(result.lines) == 1, result.text
    line = result.lines[0]
    assert line.startswith("error: ") and "Traceback" not in line
    for fragment in fragments:
        assert fragment in line, line
    return line


def test_eval_negative_depth_threshold(cli, tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    r = cli("eval", "--load-config", tmp_path / "config.yml", "--depth-threshold", "-1", "--output", out)
    assert _one_error(r) == "error: --depth-threshold must be in (0, 10], got -1.0"
    assert not out.exists()


def test_eval_template_without_placeholder(cli, tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    r = cli("eval", "--load-config", tmp_path / "config.yml", "--template", "a photo of a", "--output", out)
    _one_error(r, "exactly one {}", "'a photo of a'")
    assert not out.exists()


def test_query_negative_highlight(cli, tmp_path: Path) -> None:
    out = tmp_path / "q.ply"
    r = cli("query", "--load-config", tmp_path / "config.yml", "--text", "a chair", "--highlight", "-1",
            "--output", out)
    assert _one_error(r) == "error: --highlight must be in [1, 100000], got -1"
    assert not out.exists()


def test_query_zero_top(cli, tmp_path: Path) -> None:
    r = cli("query", "--load-config", tmp_path / "config.yml", "--text", "a chair", "--top", "0")
    assert _one_error(r) == "error: --top must be in [1, 100000], got 0"


def test_query_empty_text(cli, tmp_path: Path) -> None:
    r = cli("query", "--load-config", tmp_path / "config.yml", "--text", "  ")
    _one_error(r, "--text is empty")


def test_prompts_zero_top_k(cli, tmp_path: Path) -> None:
    sheets = tmp_path / "sheets"
    r = cli("prompts", "--load-config", tmp_path / "config.yml", "--top-k", "0", "--save-prompts", sheets)
    assert _one_error(r) == "error: --top-k must be in [1, 100], got 0"
    assert not sheets.exists()


def test_prompts_negative_max_proposals(cli, tmp_path: Path) -> None:
    r = cli("prompts", "--load-config", tmp_path / "config.yml", "--max-proposals", "-2")
    assert _one_error(r) == "error: --max-proposals must be in [1, 1000000], got -2"


def test_prompts_save_prompts_is_a_file(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    target = tmp_path / "sheets.png"
    target.write_bytes(b"x")
    r = cli("prompts", "--load-config", config_path, "--save-prompts", target)
    assert _one_error(r) == f"error: --save-prompts {target}: is a file; pass a folder"
    assert target.read_bytes() == b"x"


def test_eval_output_is_a_folder(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    r = cli("eval", "--load-config", config_path, "--output", tmp_path)
    _one_error(r, f"--output {tmp_path}: is a folder")
    assert list(tmp_path.iterdir()) == []


def test_eval_output_below_a_file(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = cli("eval", "--load-config", config_path, "--output", blocker / "sub" / "results.json")
    _one_error(r, f"{blocker} is a file, not a folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_eval_export_predictions_is_a_file(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    target = tmp_path / "pred"
    target.write_text("x")
    r = cli("eval", "--load-config", config_path, "--output", tmp_path / "r.json", "--export-predictions", target)
    assert _one_error(r) == f"error: --export-predictions {target}: is a file; pass a folder"
    assert not (tmp_path / "r.json").exists()


def test_eval_same_config_twice(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    out = tmp_path / "r.json"
    r = cli("eval", "--load-config", config_path, config_path, "--output", out)
    assert _one_error(r) == f"error: --load-config {config_path}: given twice; pass each scene once"
    assert not out.exists()


def test_eval_two_runs_of_one_scene(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    copy = tmp_path / "run2" / "config.yml"
    copy.parent.mkdir()
    copy.write_text(config_path.read_text())
    out = tmp_path / "r.json"
    r = cli("eval", "--load-config", config_path, copy, "--output", out)
    assert _one_error(r) == (f"error: --load-config {copy}: scene demo is also the scene of {config_path}; "
                             "pass each scene once")
    assert not out.exists()


def test_query_output_below_a_file(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = cli("query", "--load-config", config_path, "--text", "a chair", "--output", blocker / "q.ply")
    _one_error(r, "--output", f"{blocker} is a file, not a folder")


def test_demo_scene_output_is_a_file(cli, tmp_path: Path) -> None:
    target = tmp_path / "demo"
    target.write_text("x")
    r = cli("demo-scene", "--output", target)
    assert _one_error(r) == f"error: --output {target}: is a file; pass a folder"
    assert target.read_text() == "x"


def test_ap_output_is_a_folder(cli, tmp_path: Path) -> None:
    (tmp_path / "gt").mkdir()
    r = cli("ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt", "--output", tmp_path)
    _one_error(r, f"--output {tmp_path}: is a folder")


@pytest.mark.parametrize("content, fragment", [
    (b"", "empty"),
    (b"\0" * 64, "not a text file (it holds NUL bytes"),
    (b"a: 1\nb: [2, 3]\n", "not a nerfstudio run config (found dict"),
    (b"!!python/object:nerfstudio.no.such.Thing {}\n", "not a readable nerfstudio config.yml"),
])
def test_eval_unreadable_config(cli, tmp_path: Path, content: bytes, fragment: str) -> None:
    config = tmp_path / "config.yml"
    config.write_bytes(content)
    out = tmp_path / "r.json"
    r = cli("eval", "--load-config", config, "--output", out)
    _one_error(r, str(config), fragment, "pass the config.yml that ns-train nvsmask3d wrote")
    assert not out.exists()


def test_eval_truncated_config(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    text = config_path.read_text()
    config = tmp_path / "config.yml"
    config.write_text(text[: len(text) // 3])
    r = cli("eval", "--load-config", config, "--output", tmp_path / "r.json")
    _one_error(r, str(config), "pass the config.yml that ns-train nvsmask3d wrote")
    assert not (tmp_path / "r.json").exists()


def test_config_cut_anywhere_is_one_line_and_the_whole_file_loads(tiny_trained_demo, tmp_path: Path) -> None:
    from nvsmask3d.console import UserInputError
    from nvsmask3d.scene import read_run_config

    _, config_path = tiny_trained_demo
    text = config_path.read_text()
    config = tmp_path / "config.yml"
    for tenth in range(1, 10):
        config.write_text(text[: len(text) * tenth // 10])
        with pytest.raises(UserInputError) as exc:
            read_run_config(config)
        assert str(exc.value).startswith(f"{config}: ") and "\n" not in str(exc.value)
    assert read_run_config(config_path).method_name == "nvsmask3d"
    # A run written before a field with a default existed (here: the CLIP seed) still loads.
    older = "".join(line for line in text.splitlines(keepends=True) if line.strip() != "seed: 0")
    assert older != text
    config.write_text(older)
    assert read_run_config(config).pipeline.clip.seed == 0


def test_prompts_takes_the_eval_options(cli) -> None:
    """nvsmask3d prompts declares none of the view options itself: they are EvalConfig's, checked in one place."""
    import dataclasses

    from nvsmask3d.scripts.prompts import Prompts
    from nvsmask3d.settings.eval_options import EvalConfig

    own = {f.name for f in dataclasses.fields(Prompts)}
    assert own == {"load_config", "save_prompts", "settings", "proposals_path", "max_proposals"}
    assert not own & {f.name for f in dataclasses.fields(EvalConfig)}
    r = cli("prompts", "--load-config", "nowhere/config.yml", "--alpha", "2")
    assert (r.code, r.lines) == (2, ["error: --alpha must be in (0, 1], got 2.0"])
