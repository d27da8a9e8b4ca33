"""The named protocols: the table in docs/protocols.md is what runs, options beside a protocol win, and the
resolved settings say where each value came from."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Dict

import pytest

from nvsmask3d.console import UserInputError
from nvsmask3d.datasets.registry import get_profile
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.protocols import (
    DATASET,
    PAPER_TRAIN_STEPS,
    PAPER_VALUES,
    PROTOCOL_FIELDS,
    PROTOCOLS,
    get_protocol,
    with_protocol,
)
from nvsmask3d.settings.ranges import flag_name
from nvsmask3d.settings.run import resolve_run_settings

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocols.md"


def _cell_value(cell: str) -> Any:
    """The value of a table cell: its first `backticked` word, as the docs write it."""
    found = re.match(r"\s*`([^`]*)`", cell)
    assert found, f"cell without a value: {cell!r}"
    text = found.group(1)
    if text in ("none",):
        return None
    if text in ("true", "false"):
        return text == "true"
    if text == "dataset":
        return DATASET
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def doc_table() -> Dict[str, Dict[str, Any]]:
    """docs/protocols.md's table: protocol -> flag -> value."""
    text = DOC.read_text(encoding="utf-8")
    body = text.split("<!-- protocols-table -->")[1].split("<!-- /protocols-table -->")[0]
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in body.strip().splitlines()]
    header, rows = rows[0], [r for r in rows[2:]]
    table: Dict[str, Dict[str, Any]] = {name: {} for name in header[1:]}
    for row in rows:
        flag = re.match(r"`([^`]*)`", row[0]).group(1)
        for name, cell in zip(header[1:], row[1:]):
            table[name][flag] = _cell_value(cell)
    return table


def test_the_docs_table_is_the_protocols_table_entry_by_entry() -> None:
    table = doc_table()
    assert list(table) == list(PROTOCOLS)
    for name, protocol in PROTOCOLS.items():
        values = {**PAPER_VALUES, **protocol.values}
        expected = {flag_name(f): values[f] for f in PROTOCOL_FIELDS}
        expected["--steps"] = protocol.train_steps or PAPER_TRAIN_STEPS
        assert table[name] == expected, name


@pytest.mark.parametrize("name", list(PROTOCOLS))
def test_each_protocol_resolves_to_its_values_and_records_them_as_the_protocols(name: str) -> None:
    replica = get_profile("replica").defaults
    settings = resolve_run_settings(EvalConfig(protocol=name), replica, "replica", True)
    record = settings.record()
    values = {**PAPER_VALUES, **PROTOCOLS[name].values}
    assert record["protocol"] == name
    for field in PROTOCOL_FIELDS:
        if values[field] == DATASET:
            dataset_value = replica.top_k if field == "top_k" else replica.depth_tolerance
            assert (record[field], record["sources"][field]) == (dataset_value, "dataset"), field
        else:
            assert (record[field], record["sources"][field]) == (values[field], "protocol"), field


def test_an_option_beside_a_protocol_wins_and_is_recorded_as_an_option() -> None:
    replica = get_profile("replica").defaults
    options = EvalConfig(protocol="openmask3d", top_k=7, fusion="wfb", sam=False)
    settings = resolve_run_settings(options, replica, "replica", True)
    assert (settings.top_k, settings.fusion, settings.sam) == (7, "wfb", False)
    assert {k: settings.sources[k] for k in ("top_k", "fusion", "sam")} == dict.fromkeys(("top_k", "fusion", "sam"),
                                                                                         "option")
    assert (settings.depth_threshold, settings.sources["depth_threshold"]) == (0.2, "protocol")
    assert (settings.template, settings.n_interp) == ("a {} in a scene", 0)


def test_with_protocol_leaves_the_datasets_values_to_the_dataset() -> None:
    filled, sources = with_protocol(EvalConfig())
    assert (filled.top_k, filled.depth_threshold) == (None, None)
    assert (sources["top_k"], sources["depth_threshold"]) == ("dataset", "dataset")
    assert (filled.prompt, filled.n_interp, filled.fusion, filled.sam) == ("segmented-gaussian", 1, "wfb", False)


def test_an_unknown_protocol_is_one_line_naming_the_protocols() -> None:
    with pytest.raises(UserInputError) as e:
        EvalConfig(protocol="openmask").validate()
    assert str(e.value) == ("--protocol 'openmask' is not a protocol (protocols: paper, authors, openmask3d, "
                            "openyolo3d)")
    with pytest.raises(UserInputError):
        get_protocol("")


def test_the_command_refuses_an_unknown_protocol_and_sam_without_weights_in_one_line(cli, tmp_path: Path) -> None:
    config = tmp_path / "config.yml"
    config.write_text("x: 1\n")
    out = cli("eval", "--load-config", str(config), "--protocol", "nope")
    assert out.code != 0 and "--protocol 'nope' is not a protocol" in out.text and len(out.lines) == 1
    out = cli("eval", "--load-config", str(config), "--protocol", "openmask3d")
    assert out.code != 0 and len(out.lines) == 1
    assert "--protocol openmask3d refines the reference views with SAM" in out.text and "--sam False" in out.text


def test_the_benchmark_trains_the_protocols_steps_unless_steps_says_otherwise(tmp_path: Path, monkeypatch) -> None:
    from nvsmask3d.scripts.benchmark import Benchmark

    for sub in ("color", "depth", "poses"):
        (tmp_path / "data" / "s0" / sub).mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert Benchmark(data=Path("data")).spec().train.steps == PAPER_TRAIN_STEPS == 10000
    authors = EvalConfig(protocol="authors")
    spec = Benchmark(data=Path("data"), settings=authors).spec()
    assert spec.train.steps == 20000 and spec.to_json()["train"]["steps"] == 20000  # benchmark.json records it
    assert Benchmark(data=Path("data"), settings=authors, steps=300).spec().train.steps == 300
