"""Every ``--option`` a message, a help text or a page of the docs names is a real option: it parses on an
``nvsmask3d`` subcommand, on ``ns-train nvsmask3d`` (with its nvsmask3d dataparsers), or, on a docs paragraph that
names one of the repository's scripts (``benchmarks/*.py``, ``tools/*.py``), on that script. Other programs'
options are listed in :data:`OTHER_PROGRAMS`, each with its program."""

from __future__ import annotations

import argparse
import ast
import importlib.util
import re
import sys
import warnings
from pathlib import Path
from typing import Dict, Iterable, List, Set

import pytest

REPO = Path(__file__).resolve().parents[2]

TOKEN = re.compile(r"(?<![\w./<-])--[a-z][a-z0-9_]*(?:[.-][a-z0-9_]+)*(?:\.\*)?")
"""An option as text names it: ``--top-k``, ``--clip.checkpoint``, ``--generator.*`` (any option under it)."""

SCRIPT = re.compile(r"\b(benchmarks|tools)/(\w+)\.py\b")

OTHER_PROGRAMS: Dict[str, Set[str]] = {
    # capture/transforms.py tells users to run ns-process-data again with it; docs/capture.md too
    "ns-process-data": {"--camera-type"},
    # the SLURM launcher's docstrings say which sbatch options its settings become
    "sbatch": {"--array", "--partition"},
    # the switches testing/browser.py starts Chromium with (the screenshot tests and tools/viewer_screenshot.py)
    "chromium": {"--headless", "--no-sandbox", "--use-angle", "--enable-unsafe-swiftshader", "--hide-scrollbars",
                 "--no-first-run", "--disable-extensions", "--mute-audio", "--remote-debugging-port",
                 "--user-data-dir", "--window-size"},
    # the README's reinstall line
    "pip": {"--force-reinstall", "--no-deps"},
    # benchmark/provenance.py asks git for the commit and whether tracked files changed
    "git": {"--porcelain", "--untracked-files"},
    # docs/protocols.md cites the option of OpenMask3D's evaluation script a protocol value comes from
    "OpenMask3D's run_eval_close_vocab_inst_seg.py": {"--sentence_structure"},
}
"""Options of other programs that the package or the docs name, by program."""


def option_strings(parser: argparse.ArgumentParser, out: Set[str]) -> Set[str]:
    """Every ``--option`` of ``parser`` and of its subcommands' parsers (tyro builds argparse parsers)."""
    for action in parser._actions:
        out.update(s for s in action.option_strings if s.startswith("--"))
        choices = getattr(action, "choices", None)
        if isinstance(choices, dict):
            for sub in choices.values():
                if isinstance(sub, argparse.ArgumentParser):
                    option_strings(sub, out)
    return out


def tyro_parser(kind) -> argparse.ArgumentParser:
    import tyro

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # get_parser is deprecated (and the one way to list)
        return tyro.extras.get_parser(kind)


@pytest.fixture(scope="module")
def command_options() -> Set[str]:
    """The options of every ``nvsmask3d`` subcommand and of ``ns-train nvsmask3d`` (its dataparser subcommands'
    own options as ns-train parses them: ``nvsmask3d-capture --proposals-path``)."""
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion

    from nvsmask3d.scripts.cli import Commands

    options = option_strings(tyro_parser(Commands), set())
    ns_train = tyro_parser(AnnotatedBaseConfigUnion)
    methods = next(a.choices for a in ns_train._actions if isinstance(getattr(a, "choices", None), dict))
    return option_strings(methods["nvsmask3d"], options)


def script_options(folder: str, name: str) -> Set[str]:
    """The options of ``<folder>/<name>.py``: its argparse ``add_argument`` names (``--no-x`` too for a
    BooleanOptionalAction), or, for a tyro script, its parser's."""
    path = REPO / folder / f"{name}.py"
    tree = ast.parse(path.read_text())
    options: Set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            names = [a.value for a in node.args if isinstance(a, ast.Constant) and str(a.value).startswith("--")]
            options.update(names)
            if any(isinstance(k.value, ast.Attribute) and k.value.attr == "BooleanOptionalAction"
                   for k in node.keywords):
                options.update(f"--no-{n[2:]}" for n in names)
    cli = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "attr", None) == "cli"]
    if cli:
        spec = importlib.util.spec_from_file_location(f"_options_of_{name}", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses and type hints look their module up
        try:
            spec.loader.exec_module(module)
            options |= option_strings(tyro_parser(getattr(module, cli[0].args[0].id)), set())
        finally:
            del sys.modules[spec.name]
    return options


def package_tokens() -> Dict[str, List[str]]:
    """``--option`` tokens of every string literal of the package (messages, f-string parts, docstrings that
    --help shows) → where each appears."""
    found: Dict[str, List[str]] = {}
    for path in sorted((REPO / "nvsmask3d").rglob("*.py")):
        tree = ast.parse(path.read_text())
        parts = {id(v) for n in ast.walk(tree) if isinstance(n, ast.JoinedStr) for v in n.values}
        for node in ast.walk(tree):
            if isinstance(node, ast.JoinedStr):  # f"--clip.{name}" reads as --clip.* (an option under --clip.)
                text = "".join(v.value if isinstance(v, ast.Constant) else "*" for v in node.values)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in parts:
                text = node.value
            else:
                continue
            for token in TOKEN.findall(text):
                found.setdefault(token, []).append(f"{path.relative_to(REPO)}:{node.lineno}")
    return found


def docs_paragraphs() -> Iterable[tuple]:
    """(where, paragraph text) of the README and every page under docs/ (paragraphs split at blank lines)."""
    for path in [REPO / "README.md", REPO / "ARCHITECTURE.md", *sorted((REPO / "docs").rglob("*.md"))]:
        line = 1
        for paragraph in re.split(r"\n\s*\n", path.read_text()):
            yield f"{path.relative_to(REPO)}:{line}", paragraph
            line += paragraph.count("\n") + 2


def known(token: str, options: Set[str]) -> bool:
    if token.endswith(".*"):
        prefix = token[:-1]
        return any(o.startswith(prefix) for o in options)
    return token in options


OTHERS = set().union(*OTHER_PROGRAMS.values())


def test_every_option_a_message_or_help_text_names_parses(command_options) -> None:
    wrong = {token: where for token, where in package_tokens().items()
             if not known(token, command_options) and token not in OTHERS}
    assert wrong == {}


def test_every_option_the_docs_name_parses(command_options) -> None:
    scripts: Dict[tuple, Set[str]] = {}
    wrong: Dict[str, List[str]] = {}
    for where, paragraph in docs_paragraphs():
        options = set(command_options)
        for script in set(SCRIPT.findall(paragraph)):
            if script not in scripts:
                scripts[script] = script_options(*script)
            options |= scripts[script]
        for token in TOKEN.findall(paragraph):
            if not known(token, options) and token not in OTHERS:
                wrong.setdefault(token, []).append(where)
    assert wrong == {}


def test_the_token_pattern_finds_options_and_leaves_the_rest() -> None:
    text = ("pass --clip.checkpoint FILE (or --top-k=3, --generator.*); not a-b--c, not --<option>, "
            "not x--y, end of a sentence: --load-dir.")
    assert TOKEN.findall(text) == ["--clip.checkpoint", "--top-k", "--generator.*", "--load-dir"]
    assert known("--generator.*", {"--generator.seed"}) and not known("--generator.*", {"--generators"})
    assert known("--clip.checkpoint", {"--clip.checkpoint"}) and not known("--clip-checkpoint", {"--clip.checkpoint"})
