"""--configs: grids, the paper's table presets, ids, deduplication and one-line errors."""

from __future__ import annotations

import pytest

from nvsmask3d.benchmark.grid import config_id, parse_configs, settings_hash, table_names, validate_configs
from nvsmask3d.console import UserInputError
from nvsmask3d.settings.eval_options import EvalConfig


def test_grid_is_the_product_of_the_keys_in_order() -> None:
    configs = parse_configs(["prompt=crop,segmented-gaussian", "n_interp=0,1,2,3"])
    assert [c.id for c in configs] == [
        "crop_n0", "crop_n1", "crop_n2", "crop_n3",
        "segmented-gaussian_n0", "segmented-gaussian_n1", "segmented-gaussian_n2", "segmented-gaussian_n3",
    ]
    assert configs[5].overrides == {"prompt": "segmented-gaussian", "n_interp": 1}
    assert configs[5].rows[0].cells == (("prompt", "segmented-gaussian"), ("n_interp", "1"))
    # One token with spaces (as a shell passes a quoted string) parses the same.
    assert [c.id for c in parse_configs(["prompt=crop,segmented-gaussian n_interp=0,1,2,3"])] == [c.id for c in configs]


def test_values_are_typed_and_dashes_work() -> None:
    (c,) = parse_configs(["--top-k=3", "alpha=0.25", "sam=false", "depth_threshold=None"])
    assert c.overrides == {"top_k": 3, "alpha": 0.25, "sam": False, "depth_threshold": None}
    s = c.settings(EvalConfig(n_interp=2))
    assert (s.top_k, s.alpha, s.sam, s.depth_threshold, s.n_interp) == (3, 0.25, False, None, 2)


def test_no_configs_is_one_default_configuration() -> None:
    (c,) = parse_configs([])
    assert c.id == "default" and c.overrides == {}


def test_table_presets_have_the_paper_rows() -> None:
    t2 = parse_configs(["table2"])
    assert [c.id for c in t2] == ["crop_n0_wfb_a0.5_no-sam", "crop_n1_wfb_a0.5_no-sam", "blur_n1_wfb_a0.5_no-sam",
                                  "segmented-gaussian_n1_wfb_a0.5_no-sam"]
    assert [dict(c.rows[0].cells)["Visual prompt"] for c in t2] == [
        "Cropping", "Cropping", "Blur Reverse Mask", "Segmented Gaussian"]
    t3 = parse_configs(["table3"])
    assert len(t3) == 10
    assert [(c.overrides["fusion"], c.overrides["alpha"], c.overrides["n_interp"]) for c in t3] == [
        ("average", 1.0, 0), ("average", 1.0, 1), ("average", 1.0, 2), ("average", 1.0, 3),
        ("wfb", 1.0, 1), ("wfb", 1.0, 2), ("wfb", 1.0, 3), ("wfb", 0.5, 1), ("wfb", 0.5, 2), ("wfb", 0.5, 3)]
    t1 = parse_configs(["table1"])
    assert [dict(c.rows[0].cells)["Method"] for c in t1] == [
        "OpenMask3D†", "NVSMask3D", "OpenMask3D", "NVSMask3D + SAM"]
    assert [c.overrides["sam"] for c in t1] == [False, False, True, True]
    assert len(parse_configs(["table1-3d"])) == 2


def test_shared_rows_are_evaluated_once_and_shown_in_every_table() -> None:
    configs = parse_configs(["table1-3d", "table2", "table3"])
    ids = [c.id for c in configs]
    # table2 adds crop/n1 and blur/n1 (its crop/n0 and segmented-Gaussian/n1 are table1's rows); table3 shares
    # crop/n1 WFB 0.5 with table2.
    assert len(ids) == len(set(ids)) == 2 + 2 + 9
    shared = {c.id: [r.table for r in c.rows] for c in configs}
    assert shared["crop_n0_wfb_a0.5_no-sam"] == ["table1", "table2"]
    assert shared["segmented-gaussian_n1_wfb_a0.5_no-sam"] == ["table1", "table2"]
    assert shared["crop_n1_wfb_a0.5_no-sam"] == ["table2", "table3"]
    assert table_names(configs) == ["table1", "table2", "table3"]


def test_plus_separates_grids_and_a_preset_mixes_in() -> None:
    configs = parse_configs(["prompt=crop n_interp=0", "+", "prompt=blur n_interp=1,2", "table2"])
    assert [c.id for c in configs][:3] == ["crop_n0", "blur_n1", "blur_n2"]
    assert len(configs) == 3 + 4


@pytest.mark.parametrize(
    "tokens, message",
    [
        (["colour=red"], "unknown setting 'colour'"),
        (["prompt=sketch"], "prompt is one of crop, blur, segmented-gaussian"),
        (["n_interp=two"], "n_interp is a number (int)"),
        (["prompt=crop", "prompt=blur"], "prompt given twice"),
        (["table9"], "expected KEY=V1,V2 or a preset"),
        (["prompt="], "no values"),
    ],
)
def test_mistakes_are_one_line_errors(tokens, message) -> None:
    with pytest.raises(UserInputError) as err:
        parse_configs(tokens)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_validation_names_the_configuration_and_asks_for_sam_weights() -> None:
    with pytest.raises(UserInputError, match=r"configuration alpha-0|configuration a0: --alpha must be in \(0, 1\]"):
        validate_configs(parse_configs(["alpha=0"]), EvalConfig())
    with pytest.raises(UserInputError, match="run SAM: pass --sam-checkpoint"):
        validate_configs(parse_configs(["table1"]), EvalConfig())
    validate_configs(parse_configs(["table1-3d"]), EvalConfig())


def test_ids_and_hashes() -> None:
    assert config_id({"n_interp": 2, "prompt": "blur"}) == "blur_n2"  # canonical order, not the given one
    assert config_id({"top_k": 5, "multi_level": True}) == "top-k-5_multi-level"
    a = settings_hash(EvalConfig(), {"x": 1})
    assert a == settings_hash(EvalConfig(), {"x": 1})
    assert a != settings_hash(EvalConfig(top_k=3), {"x": 1}) and a != settings_hash(EvalConfig(), {"x": 2})
