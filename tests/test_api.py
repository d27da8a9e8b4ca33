"""The Python API (docs/python.md): the doc's example runs as written on a trained run, and its labels are
``nvsmask3d eval``'s; mistakes are one-line UserInputErrors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from nvsmask3d.console import UserInputError

DOC = Path(__file__).resolve().parents[1] / "docs" / "python.md"
VOCABULARY = "chair, table, lamp, sofa"  # the example's names


def example_code() -> str:
    """The python block under '## Example' of docs/python.md."""
    text = DOC.read_text()
    section = text[text.index("## Example"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def runnable(code: str, config: Path) -> str:
    """The example with its two placeholders (the run, the CLIP weights) pointed at the test's run and tiny CLIP."""
    from nvsmask3d.features.clip import TINY_TEST_MODEL

    lines = code.splitlines()
    starts = {"config = ": f"config = Path({str(config)!r})",
              "clip = ": f"clip = ClipConfig(model={TINY_TEST_MODEL!r}, pretrained=None, device='cpu')"}
    for prefix, replacement in starts.items():
        found = [i for i, line in enumerate(lines) if line.startswith(prefix)]
        assert len(found) == 1, f"the example must set {prefix.strip()} once"
        lines[found[0]] = replacement
    return "\n".join(lines)


def test_the_docs_example_runs_and_labels_as_nvsmask3d_eval(tiny_trained_demo, tiny_clip_args, cli, tmp_path,
                                                            monkeypatch, capsys):
    _, config = tiny_trained_demo
    code = example_code()
    assert f'run.label([{", ".join(repr(n) for n in VOCABULARY.split(", "))}])'.replace("'", '"') in code
    # the command first, without any cache: its labels are computed afresh
    results = tmp_path / "results.json"
    r = cli("eval", "--load-config", config, "--vocabulary", VOCABULARY, "--top-k", "5", "--no-use-cache",
            "--output", results, *tiny_clip_args)
    assert r.code == 0, r.text
    expected = {i["id"]: i for i in json.loads(results.read_text())["scenes"]["demo"]["instances"]}

    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(runnable(code, config), str(DOC), "exec"), namespace)
    out = capsys.readouterr().out
    labels = namespace["labels"]
    assert len(labels) == len(expected) > 0
    for p in labels:
        e = expected[p.id]
        assert (p.class_name, p.label_id) == (e["label"], e["label_id"])
        assert p.score == pytest.approx(e["score"], abs=1e-6)
        assert p.points.dtype.kind == "i" and p.points.size > 0
    assert labels.settings.top_k == 5
    assert f"demo: {len(expected)} labelled proposals" in out
    assert out.count("query: ") == 3
    folder = tmp_path / "exports" / "demo"
    assert namespace["folder"].resolve() == folder
    assert {p.name for p in folder.iterdir() if not p.name.startswith(".")} == {
        "demo_instances.ply", "demo_classes.ply", "demo_legend.png", "demo_splat.ply"}


def test_query_ranks_as_nvsmask3d_query(tiny_trained_demo, tiny_clip_args, cli):
    from nvsmask3d.api import ClipConfig, open_run
    from nvsmask3d.features.clip import TINY_TEST_MODEL

    _, config = tiny_trained_demo
    r = cli("query", "--load-config", config, "--text", "a soft sofa", "--top", "3", *tiny_clip_args)
    assert r.code == 0, r.text
    rows = [line.split("│")[1:-1] for line in r.lines if re.match(r"^│\s+\d+\s+│", line)]
    shown = [(int(c[1]), float(c[3])) for c in rows]
    with open_run(config, clip=ClipConfig(model=TINY_TEST_MODEL, pretrained=None, device="cpu")) as run:
        matches = run.query("a soft sofa", top=3)
    assert [(m.id, round(m.score, 3)) for m in matches] == shown


def test_mistakes_are_one_line_errors(tiny_trained_demo, tmp_path):
    from nvsmask3d.api import open_run

    _, config = tiny_trained_demo
    with pytest.raises(UserInputError, match="'topk' is no evaluation setting"):
        open_run(config, topk=5)
    with pytest.raises(UserInputError, match="--top-k"):
        open_run(config, top_k=0)
    with pytest.raises(UserInputError, match="config.yml"):
        open_run(tmp_path / "config.yml")
    run = open_run(config)
    with pytest.raises(UserInputError, match="holds a comma"):
        run.label(["chair, red"])
    with pytest.raises(UserInputError, match="the text is empty"):
        run.query("  ")
