"""Options outside the range a user reaches only on purpose, and texts CLIP cannot read, are one line each."""

from __future__ import annotations

from pathlib import Path

import pytest

from nvsmask3d.console import UserInputError

LONG_TEXT = " ".join(["chair"] * 80)  # 80 words: 82 tokens with the start and end tokens


@pytest.fixture(scope="module")
def two_step_run(tiny_demo_root: Path, tmp_path_factory) -> Path:
    """A 2-step nvsmask3d run on the tiny demo scene; its config.yml."""
    from nvsmask3d.train_run import build_trainer_config, train

    config = build_trainer_config(tiny_demo_root, "demo", tmp_path_factory.mktemp("run"), steps=2, rasterizer="torch",
                                  device_type="cpu", timestamp="t")
    train(config)
    return config.get_base_dir() / "config.yml"


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--n-interp", "-1"], "error: --n-interp must be in [0, 32], got -1"),
        (["--top-k", "0"], "error: --top-k must be in [1, 100], got 0"),
        (["--alpha", "1.5"], "error: --alpha must be in (0, 1], got 1.5"),
        (["--min-mask-pixels", "0"], "error: --min-mask-pixels must be in [1, 10000000], got 0"),
        (["--depth-threshold", "0"], "error: --depth-threshold must be in (0, 10], got 0.0"),
    ],
)
def test_eval_options_out_of_range(cli, tmp_path: Path, flags, message) -> None:
    out = tmp_path / "out" / "results.json"
    result = cli("eval", "--load-config", tmp_path / "config.yml", "--output", out, *flags)
    assert (result.code, result.lines) == (2, [message])
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--top", "0"], "error: --top must be in [1, 100000], got 0"),
        (["--highlight", "0"], "error: --highlight must be in [1, 100000], got 0"),
        (["--negatives", "object", " "], "error: --negatives: ' ' is empty; pass phrases, or none at all"),
        ([], "error: --text is empty; pass a description, e.g. --text 'a red chair'"),
    ],
)
def test_query_options_out_of_range(cli, tmp_path: Path, flags, message) -> None:
    text = "" if not flags else "a chair"
    result = cli("query", "--load-config", tmp_path / "config.yml", "--text", text, "--output", tmp_path / "o" / "q.ply",
                 *flags)
    assert (result.code, result.lines) == (2, [message])
    assert not (tmp_path / "o").exists()


def test_model_init_opacity_out_of_range_stops_training(tiny_demo_root: Path, tmp_path: Path, capsys) -> None:
    from nvsmask3d.train_run import build_trainer_config, train

    config = build_trainer_config(tiny_demo_root, "demo", tmp_path / "out", steps=2, rasterizer="torch",
                                  device_type="cpu", timestamp="t")
    config.pipeline.model.init_opacity = 1.0
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        train(config)
    assert exc.value.code == 2
    assert capsys.readouterr().out.strip() == "error: --pipeline.model.init-opacity must be in (0, 1), got 1.0"
    assert not (tmp_path / "out").exists()


def test_clip_text_too_long_or_empty_is_named(tiny_clip_args) -> None:
    import open_clip

    from nvsmask3d.features.clip import TINY_TEST_MODEL, check_clip_text

    tokenizer = open_clip.get_tokenizer(TINY_TEST_MODEL)
    check_clip_text(" ".join(["chair"] * 75), tokenizer)  # 77 tokens: what CLIP reads
    with pytest.raises(UserInputError) as exc:
        check_clip_text(" ".join(["chair"] * 76), tokenizer)
    assert str(exc.value) == ("CLIP text 'chair chair chair chair chair chair chair chair chair cha...' is 78 tokens, more "
                              "than the 77 CLIP reads; shorten it")
    with pytest.raises(UserInputError) as exc:
        check_clip_text("  ", tokenizer)
    assert str(exc.value) == "CLIP text '  ' is empty; pass a word or phrase (class names, template, query)"


def test_query_text_too_long_for_clip_is_one_line_before_the_scene_loads(cli, two_step_run: Path, tiny_clip_args,
                                                                         tmp_path: Path) -> None:
    out = tmp_path / "o" / "q.ply"
    result = cli("query", "--load-config", two_step_run, "--text", LONG_TEXT, "--output", out, *tiny_clip_args)
    assert result.code == 2
    assert result.lines == ["error: CLIP text 'chair chair chair chair chair chair chair chair chair cha...' is 82 "
                            "tokens, more than the 77 CLIP reads; shorten it"]
    assert not (tmp_path / "o").exists()


def test_eval_template_too_long_for_clip_is_one_line_before_labelling(cli, two_step_run: Path, tiny_clip_args,
                                                                     tmp_path: Path) -> None:
    out = tmp_path / "o" / "results.json"
    template = LONG_TEXT + " {}."
    result = cli("eval", "--load-config", two_step_run, "--template", template, "--output", out, *tiny_clip_args)
    assert result.code == 2
    assert len(result.lines) == 1 and result.lines[0].startswith("error: CLIP text 'chair chair")
    assert "tokens, more than the 77 CLIP reads; shorten it" in result.lines[0]
    assert not (tmp_path / "o").exists()
    cache = list(two_step_run.parent.rglob("features_*.pt"))
    assert cache == []  # nothing labelled, nothing cached
