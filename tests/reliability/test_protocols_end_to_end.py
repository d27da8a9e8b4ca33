"""Every named protocol runs ``nvsmask3d eval`` end to end on the trained demo scene, and results.json records what
it ran: the protocol, every resolved value and whether it came from the protocol, an option or the dataset."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nvsmask3d.settings.protocols import DATASET, PAPER_VALUES, PROTOCOL_FIELDS, PROTOCOLS

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", ["authors", "openmask3d", "openyolo3d"])
def test_a_protocol_runs_eval_on_the_demo_and_records_its_settings(name, cli, tiny_trained_demo, tiny_clip_args,
                                                                   tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    out = tmp_path / "results.json"
    # SAM's weights cannot be had here: openmask3d runs without SAM, which the record shows as an option
    extra = ["--sam", "False"] if PROTOCOLS[name].values.get("sam") else []
    r = cli("eval", "--load-config", config_path, "--protocol", name, *extra, *tiny_clip_args, "--output", out)
    assert r.code == 0, r.text
    report = json.loads(out.read_text())
    settings = report["scenes"]["demo"]["settings"]
    values = {**PAPER_VALUES, **PROTOCOLS[name].values}
    assert settings["protocol"] == name
    for field in PROTOCOL_FIELDS:
        source = settings["sources"][field]
        if field == "sam" and extra:
            assert (settings["sam"], source) == (False, "option")
        elif values[field] == DATASET:
            assert source == "dataset", field
        else:
            assert (settings[field], source) == (values[field], "protocol"), field
    assert report["results"] is not None and 0.0 <= report["results"]["AP"] <= 1.0
