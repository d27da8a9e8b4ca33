"""``--vocabulary`` and ``--template`` as users type them, through the real commands and the viewer's session on the
demo scene: a folder named as a vocabulary, one name in two Unicode forms and a template ``str.format`` cannot fill
with one name are one line before any work, with nothing written and the user's files untouched; a name in NFD
labels exactly as the same name in NFC."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List

import pytest
from helpers.file_checksums import checksums

from nvsmask3d.console import UserInputError

CACHE = "nvsmask3d_cache"
#: Oracle proposals and reference views only: labelling the demo on CPU takes seconds.
FAST = ["--proposals", "gt", "--top-k", "3", "--n-interp", "0"]
NFC = "caf\u00e9"
NFD = "cafe\u0301"


@pytest.fixture
def run_config(tiny_trained_demo, tmp_path: Path) -> Path:
    config = tmp_path / "run" / "config.yml"
    config.parent.mkdir()
    config.write_text(tiny_trained_demo[1].read_text())
    return config


@pytest.fixture(scope="module")
def pipeline(tiny_trained_demo):
    """The trained demo pipeline, as ``ns-viewer`` loads it for the panel."""
    from nerfstudio.utils.eval_utils import eval_setup

    return eval_setup(tiny_trained_demo[1], test_mode="inference")[1]


def _user_files(tiny_demo_root: Path, tiny_trained_demo, *more: Path) -> Dict[str, str]:
    return checksums(tiny_demo_root, tiny_trained_demo[1].parent, *more)


def _commands(config: Path, out: Path, clip: List[str]) -> Dict[str, List[str]]:
    """Every command that takes the evaluation settings, with its outputs under ``out`` (none may appear) and the
    CLIP options ``clip`` where it uses CLIP."""
    return {
        "eval": ["eval", "--load-config", str(config), "--output", str(out / "results.json"), *clip],
        "export": ["export", "--load-config", str(config), "--output", str(out / "exports"), *clip],
        "query": ["query", "--load-config", str(config), "--text", "a chair", "--output", str(out / "query.ply"),
                  *clip],
        "prompts": ["prompts", "--load-config", str(config), "--save-prompts", str(out / "prompts")],
    }


def _refused(result, line: str) -> None:
    assert result.code == 2, result.text
    assert result.lines == [line], result.text


# ------------------------------------------------------------------------------------------------- --vocabulary

FOLDER_LINE = ('--vocabulary vdir: a folder, not a file; pass a text file with one class name per line, or the '
               'names themselves ("chair, lamp")')


@pytest.mark.parametrize("command", ["eval", "export", "query"])
def test_a_folder_named_as_the_vocabulary_is_one_line(cli, run_config, tiny_demo_root, tiny_trained_demo,
                                                      tiny_clip_args, tmp_path: Path, monkeypatch,
                                                      command: str) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "vdir").mkdir()
    (tmp_path / "vdir" / "names.txt").write_text("chair\ntable\n")
    out = tmp_path / "out"
    before = _user_files(tiny_demo_root, tiny_trained_demo, run_config.parent, tmp_path / "vdir")
    r = cli(*_commands(run_config, out, tiny_clip_args)[command], "--vocabulary", "vdir")
    _refused(r, f"error: {FOLDER_LINE}")
    assert not out.exists()
    assert _user_files(tiny_demo_root, tiny_trained_demo, run_config.parent, tmp_path / "vdir") == before


def test_a_folder_typed_into_the_viewer_s_vocabulary_is_one_line(pipeline, tmp_path: Path, monkeypatch) -> None:
    from nvsmask3d.viewer.session import ViewerSession

    monkeypatch.chdir(tmp_path)
    (tmp_path / "vdir").mkdir()
    session = ViewerSession(pipeline, encoder_factory=lambda: pytest.fail("CLIP was loaded"))
    with pytest.raises(UserInputError) as err:
        session.set_vocabulary("vdir")
    assert str(err.value) == FOLDER_LINE
    assert session.config.features.vocabulary is None


TWICE_LINE = f"--vocabulary: {NFC!r} is given twice (as {NFC!r} before in another Unicode form); list each class once"


@pytest.mark.parametrize("command", ["eval", "export", "query"])
def test_one_name_in_nfc_and_in_nfd_is_a_repeated_name(cli, run_config, tiny_demo_root, tiny_trained_demo,
                                                       tiny_clip_args, tmp_path: Path, command: str) -> None:
    out = tmp_path / "out"
    before = _user_files(tiny_demo_root, tiny_trained_demo, run_config.parent)
    r = cli(*_commands(run_config, out, tiny_clip_args)[command], "--vocabulary", f"{NFC}, {NFD}")
    _refused(r, f"error: {TWICE_LINE}")
    assert not out.exists()
    assert _user_files(tiny_demo_root, tiny_trained_demo, run_config.parent) == before


def test_one_name_in_nfc_and_in_nfd_typed_into_the_viewer_is_a_repeated_name(pipeline) -> None:
    from nvsmask3d.viewer.session import ViewerSession

    session = ViewerSession(pipeline, encoder_factory=lambda: pytest.fail("CLIP was loaded"))
    with pytest.raises(UserInputError) as err:
        session.set_vocabulary(f"{NFC}, {NFD}")
    assert str(err.value) == TWICE_LINE


def _labels_report(path: Path) -> dict:
    """results.json without the timings, the cache flags, and the vocabulary and run as typed."""
    report = json.loads(path.read_text())
    report.pop("total_time_s")
    report.pop("labels_csv")  # beside each report, named after it
    for key in ("vocabulary", "use_cache", "scenes"):
        report["config"].pop(key)
    for scene in report["scenes"].values():
        scene.pop("timings_s")
        scene.pop("cached_features")
    return report


def test_a_name_in_nfd_labels_as_the_same_name_in_nfc(cli, run_config, tiny_demo_root, tiny_trained_demo,
                                                      tiny_clip_args, tmp_path: Path) -> None:
    before = _user_files(tiny_demo_root, tiny_trained_demo, run_config)
    results = {}
    for form, name in (("nfd", NFD), ("nfc", NFC)):  # the first labels without a cache, the second from its features
        results[form] = tmp_path / f"{form}.json"
        r = cli("eval", "--load-config", run_config, *FAST, "--vocabulary", f"{name}, chair",
                "--output", results[form], *tiny_clip_args)
        assert r.code == 0, r.text
        assert (f"No AP computed: {NFC!r} is not a class of the ground truth's replica list, so the ground truth "
                f"cannot score it; the labels and scores go to {results[form]} and "
                f"{results[form].with_name(form + '_labels.csv')}") in r.lines, r.text
    assert json.loads(results["nfd"].read_text())["scenes"]["demo"]["cached_features"] is False
    assert json.loads(results["nfc"].read_text())["scenes"]["demo"]["cached_features"] is True
    nfd = _labels_report(results["nfd"])
    assert nfd["scenes"]["demo"]["class_names"] == [NFC, "chair"]  # the composed form CLIP read
    assert nfd == _labels_report(results["nfc"])
    # one vocabulary: both runs wrote the one label entry of its names
    (entry,) = (run_config.parent / CACHE).glob("labels_*.json")
    assert json.loads(entry.read_text())["class_list"]["names"] == [NFC, "chair"]
    assert _user_files(tiny_demo_root, tiny_trained_demo, run_config) == before


# --------------------------------------------------------------------------------------------------- --template

#: Templates str.format cannot fill with one class name, and the reason their line gives.
BAD_TEMPLATES = {
    "a {} photo }{": "unbalanced braces (Single '}' encountered in format string; write {{ or }} for a literal brace)",
    "a photo of a {name}": "the field {name} takes no class name (the name fills a plain {})",
    "a {} next to a {}": "2 fields, but one class name fills it",
    "a photo of a thing": "no {} where the class name goes",
    "a {:d} photo": "str.format cannot fill it with a name (ValueError: Unknown format code 'd' for object of type "
                    "'str')",
}


def _template_line(template: str) -> str:
    return (f"--template {template!r}: {BAD_TEMPLATES[template]}; a template holds exactly one {{}} where the class "
            "name goes, e.g. 'a photo of a {}.'")


@pytest.mark.parametrize("template", list(BAD_TEMPLATES))
def test_a_template_format_cannot_fill_is_one_line_in_every_command(cli, run_config, tiny_demo_root,
                                                                    tiny_trained_demo, tiny_clip_args,
                                                                    tmp_path: Path, template: str) -> None:
    out = tmp_path / "out"
    commands = _commands(run_config, out, tiny_clip_args)
    commands["benchmark"] = ["benchmark", "--data", str(tiny_demo_root), "--dataset", "replica", "--output",
                             str(out / "benchmark"), *tiny_clip_args]
    before = _user_files(tiny_demo_root, tiny_trained_demo, run_config.parent)
    for name, args in commands.items():
        r = cli(*args, "--template", template)
        assert r.code == 2 and r.lines == [f"error: {_template_line(template)}"], (name, r.text)
    assert not out.exists()
    assert _user_files(tiny_demo_root, tiny_trained_demo, run_config.parent) == before


@pytest.mark.parametrize("template", list(BAD_TEMPLATES))
def test_a_template_format_cannot_fill_is_one_line_in_the_viewer(pipeline, template: str) -> None:
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.viewer.session import PanelConfig, ViewerSession

    with pytest.raises(UserInputError) as err:
        ViewerSession(pipeline, PanelConfig(features=EvalConfig(template=template)),
                      encoder_factory=lambda: pytest.fail("CLIP was loaded"))
    assert str(err.value) == _template_line(template)


def test_a_template_format_fills_with_one_name_is_accepted(cli, run_config, tiny_clip_args, tmp_path: Path) -> None:
    """Literal braces, a positional field and a format spec fill with one name: the evaluation runs with them."""
    for template in ("{{a}} photo of a {}.", "a photo of a {0}.", "a {:>12} photo"):
        r = cli("eval", "--load-config", run_config, *FAST, "--template", template, "--output",
                tmp_path / "r.json", *tiny_clip_args)
        assert r.code == 0, (template, r.text)
        assert json.loads((tmp_path / "r.json").read_text())["config"]["template"] == template
