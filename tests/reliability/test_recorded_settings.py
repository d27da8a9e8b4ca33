"""results.json records what ran: the dataset's top-k and δ resolved (never null), and an option as an option."""

from __future__ import annotations

import json
from pathlib import Path

from helpers.runs import run_copy


def test_results_json_records_the_resolved_top_k_and_depth_threshold(cli, tiny_trained_demo, tiny_clip_args,
                                                                      tmp_path: Path) -> None:
    from nvsmask3d.datasets.registry import get_profile

    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    replica = get_profile("replica").defaults
    for extra, k, source in (([], replica.top_k, "dataset"), (["--top-k", "7"], 7, "option")):
        out = tmp_path / f"results_{k}.json"
        result = cli("eval", "--load-config", config, "--output", out, *tiny_clip_args, *extra)
        assert result.code == 0, result.text
        report = json.loads(out.read_text())
        assert report["config"]["top_k"] == k and report["config"]["depth_threshold"] == replica.depth_tolerance
        sources = report["config"]["sources"]
        assert {k: sources[k] for k in ("top_k", "depth_threshold", "depth_source", "class_list")} == {
            "top_k": source, "depth_threshold": "dataset", "depth_source": "dataset", "class_list": "dataset"}
        assert {v for k, v in sources.items() if k != "top_k"} <= {"dataset", "protocol"}  # the paper's protocol
        (scene,) = report["scenes"].values()
        assert scene["settings"]["top_k"] == k and scene["settings"]["depth_threshold"] == replica.depth_tolerance
        assert None not in (scene["settings"]["top_k"], scene["settings"]["depth_threshold"])
        whence = "δ from the replica defaults" if extra else "top-k and δ from the replica defaults"
        assert f"settings: top-k {k}, δ {replica.depth_tolerance} ({whence})" in result.lines


def test_the_proposal_filters_reach_the_labelling_and_are_recorded(cli, tiny_trained_demo, tiny_clip_args,
                                                                  tmp_path: Path) -> None:
    from nvsmask3d.scene import load_scene_proposals, load_trained_scene

    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    sizes = load_scene_proposals(load_trained_scene(config)).masks.sum(dim=1)  # [M] points per proposal
    threshold = int(sizes.sort().values[len(sizes) // 2])  # about half of the proposals have fewer points
    total, kept = len(sizes), int((sizes >= threshold).sum())
    assert 0 < kept < total
    out = tmp_path / "filtered.json"
    result = cli("eval", "--load-config", config, "--output", out, "--top-k", "2",
                 "--proposal-min-points", str(threshold), *tiny_clip_args)
    assert result.code == 0, result.text
    assert f"Proposal filters dropped {total - kept} (fewer than {threshold} points); {kept} of {total} remain" in (
        result.lines)
    report = json.loads(out.read_text())
    (scene,) = report["scenes"].values()
    assert scene["proposals"] == kept
    assert scene["settings"]["proposal_min_points"] == threshold and report["config"]["proposal_min_points"] == threshold
