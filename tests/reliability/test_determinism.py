"""``nvsmask3d eval --clip.pretrained None`` is reproducible: seeded random weights, the same results.json twice
without the cache and twice with it (apart from timings)."""

from __future__ import annotations

import json
from pathlib import Path

import torch


def _without_timings(path: Path) -> dict:
    report = json.loads(path.read_text())
    report.pop("total_time_s")
    report.pop("labels_csv")  # beside each report, named after it
    report["config"].pop("use_cache")  # the one option the two invocations differ by
    for scene in report["scenes"].values():
        scene.pop("timings_s")
        scene.pop("cached_features")
        scene["settings"].pop("use_cache")  # the scene's record of the same option
    return report


def test_random_weights_are_seeded() -> None:
    from nvsmask3d.features.clip import TINY_TEST_MODEL, ClipEncoder, register_tiny_test_model
    from nvsmask3d.settings.clip_options import ClipConfig

    register_tiny_test_model()
    state = torch.random.get_rng_state()
    a, b, c = (ClipEncoder(ClipConfig(model=TINY_TEST_MODEL, pretrained=None, device="cpu", seed=s)) for s in (0, 0, 7))
    assert torch.equal(torch.random.get_rng_state(), state)  # the caller's RNG is left alone
    sa, sb, sc = a.model.state_dict(), b.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa if sa[k].is_floating_point())


def test_eval_twice_without_and_with_cache_is_identical(cli, tiny_trained_demo, tiny_clip_args, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    common = ["eval", "--load-config", config_path, "--top-k", "4", *tiny_clip_args]
    outs = [tmp_path / f"r{i}.json" for i in range(4)]
    for out in outs[:2]:
        r = cli(*common, "--no-use-cache", "--output", out)
        assert r.code == 0, r.text
    for out in outs[2:]:
        r = cli(*common, "--output", out)
        assert r.code == 0, r.text
    assert json.loads(outs[3].read_text())["scenes"]["demo"]["cached_features"] is True
    reports = [_without_timings(out) for out in outs]
    assert reports[0] == reports[1] == reports[2] == reports[3]
    assert reports[0]["config"]["clip_pretrained"] is None and reports[0]["config"]["clip_seed"] == 0
