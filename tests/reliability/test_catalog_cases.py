"""Bad and unusual inputs run through the real commands on the demo scene, end to end: the exit status, the one
line the user sees, and what is (and is not) on disk afterwards."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Tuple

import numpy as np
import pytest
import torch
from helpers.runs import run_copy

CACHE = "nvsmask3d_cache"


def _scene_copy(demo_root: Path, config_path: Path, dest: Path, name: str = "demo") -> Tuple[Path, Path]:
    """A copy of the demo dataset (its scene folder named ``name``) and a config.yml of the trained run that reads
    it: returns (the scene's dataset root, the config.yml)."""
    import yaml

    from nvsmask3d.scene import read_run_config

    root = dest / "root"
    shutil.copytree(demo_root, root)
    if name != "demo":
        (root / "demo").rename(root / name)
        (root / name / "demo_mesh.ply").rename(root / name / f"{name}_mesh.ply")
        (root / "ground_truth" / "demo.txt").rename(root / "ground_truth" / f"{name}.txt")
        (root / "replica_masks" / "demo.pt").rename(root / "replica_masks" / f"{name}.pt")
    config = read_run_config(config_path)
    config.pipeline.datamanager.dataparser.data = root
    config.pipeline.datamanager.dataparser.sequence = name
    copy = dest / "run" / "config.yml"
    copy.parent.mkdir(parents=True)
    copy.write_text(yaml.dump(config))
    return root, copy


def _scene_report(path: Path) -> dict:
    """results.json without the timings and the cache-related fields (what must not depend on the cache)."""
    report = json.loads(path.read_text())
    report.pop("total_time_s")
    report.pop("labels_csv")  # beside each report, named after it
    report["config"].pop("use_cache")
    for scene in report["scenes"].values():
        scene.pop("timings_s")
        scene.pop("cached_features")
        scene["settings"].pop("use_cache")  # the scene's record of the same option
    return report


def _cached(path: Path, scene: str = "demo") -> bool:
    return json.loads(path.read_text())["scenes"][scene]["cached_features"]


def _no_traceback(result) -> None:
    assert not any("Traceback" in line for line in result.lines), result.text


@pytest.fixture
def encoder_builds(monkeypatch):
    """Records the CLIP encoders built (``ClipEncoder.__init__``, by model name), still building them."""
    from nvsmask3d.features import clip

    calls = []
    real = clip.ClipEncoder.__init__

    def recording(self, config=None):
        calls.append(config.model if config is not None else None)
        real(self, config)

    monkeypatch.setattr(clip.ClipEncoder, "__init__", recording)
    return calls


# ----------------------------------------------------------------------------------------- the feature cache


def test_changed_depth_and_colours_are_not_served_from_the_cache(cli, tiny_demo_root, tiny_trained_demo,
                                                                  tiny_clip_args, tmp_path: Path) -> None:
    from PIL import Image, ImageOps

    _, config_path = tiny_trained_demo
    root, config = _scene_copy(tiny_demo_root, config_path, tmp_path)
    common = ["eval", "--load-config", config, "--top-k", "4", *tiny_clip_args]
    r = cli(*common, "--output", tmp_path / "before.json")
    assert r.code == 0, r.text
    assert not _cached(tmp_path / "before.json")
    # The edit: every depth map divided by 4 and every colour inverted.
    for png in sorted((root / "demo" / "depth").glob("*.png")):
        depth = np.asarray(Image.open(png)).astype(np.uint16)
        Image.fromarray((depth // 4).astype(np.uint16)).save(png)
    for jpg in sorted((root / "demo" / "color").glob("*.jpg")):
        ImageOps.invert(Image.open(jpg).convert("RGB")).save(jpg, quality=95)
    r = cli(*common, "--output", tmp_path / "after.json")
    assert r.code == 0, r.text
    assert not _cached(tmp_path / "after.json")
    assert not any("prompt features from the cache" in line for line in r.lines)
    r = cli(*common, "--no-use-cache", "--output", tmp_path / "uncached.json")
    assert r.code == 0, r.text
    assert _scene_report(tmp_path / "after.json") == _scene_report(tmp_path / "uncached.json")
    # The entry of the edited inputs is served from now on, and it gives the uncached results.
    r = cli(*common, "--output", tmp_path / "again.json")
    assert r.code == 0 and _cached(tmp_path / "again.json")
    assert _scene_report(tmp_path / "again.json") == _scene_report(tmp_path / "uncached.json")
    assert len(list((config.parent / CACHE).glob("features_*.pt"))) == 2


def test_rendered_depth_neither_reads_nor_overwrites_the_sensor_features(cli, tiny_trained_demo, tiny_clip_args,
                                                                         tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    common = ["eval", "--load-config", config, "--top-k", "4", *tiny_clip_args]
    r = cli(*common, "--output", tmp_path / "sensor.json")
    assert r.code == 0 and not _cached(tmp_path / "sensor.json")
    r = cli(*common, "--depth-source", "rendered", "--output", tmp_path / "rendered.json")
    assert r.code == 0, r.text
    assert not any("prompt features from the cache" in line for line in r.lines)
    rendered = json.loads((tmp_path / "rendered.json").read_text())
    assert rendered["config"]["depth_source"] == "rendered" and rendered["scenes"]["demo"]["cached_features"] is False
    assert len(list((config.parent / CACHE).glob("features_*.pt"))) == 2
    r = cli(*common, "--output", tmp_path / "sensor2.json")
    assert r.code == 0 and _cached(tmp_path / "sensor2.json")
    assert _scene_report(tmp_path / "sensor2.json") == _scene_report(tmp_path / "sensor.json")


def test_truncated_cache_entry_is_one_line_and_the_rerun_recomputes_it(cli, tiny_trained_demo, tiny_clip_args,
                                                                       tmp_path: Path) -> None:
    from nvsmask3d.eval import feature_cache

    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    common = ["eval", "--load-config", config, "--top-k", "4", *tiny_clip_args]
    assert cli(*common, "--output", tmp_path / "first.json").code == 0
    (entry,) = (config.parent / CACHE).glob("features_*.pt")
    data = entry.read_bytes()
    entry.write_bytes(data[: len(data) // 2])
    r = cli(*common, "--output", tmp_path / "second.json")
    assert r.code == 0, r.text
    _no_traceback(r)
    reported = [line for line in r.lines if "unreadable feature cache entry" in line]
    assert len(reported) == 1
    assert reported[0].startswith(f"{entry}: unreadable feature cache entry (")
    assert reported[0].endswith("); discarded, recomputing")
    assert not _cached(tmp_path / "second.json")
    assert _scene_report(tmp_path / "second.json") == _scene_report(tmp_path / "first.json")
    # Rewritten whole: it loads, and the next run is served from it.
    # (beside it, the labels eval caches for the export: one entry of these settings)
    assert sorted(p.name for p in entry.parent.iterdir() if not p.name.startswith("labels_")) == [entry.name]
    assert len(list(entry.parent.glob("labels_*.json"))) == 1
    assert feature_cache.load_entry(entry) is not None
    r = cli(*common, "--output", tmp_path / "third.json")
    assert r.code == 0 and _cached(tmp_path / "third.json")


# ------------------------------------------------------------------------------------------ offline, random CLIP


def _query_rows(result) -> list:
    return [line for line in result.lines if line.startswith("│")]


def test_query_with_random_weights_is_reproducible_and_keyed_by_its_seed(cli, tiny_trained_demo, tiny_clip_args,
                                                                         encoder_builds, tmp_path: Path) -> None:
    from nvsmask3d.features.clip import TINY_TEST_MODEL

    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    common = ["query", "--load-config", config, "--text", "a chair", "--highlight", "2", *tiny_clip_args]
    first = cli(*common, "--output", tmp_path / "a.ply")
    assert first.code == 0, first.text
    assert encoder_builds == [TINY_TEST_MODEL]  # one encoder per command (and the spy sees it)
    assert first.lines[-1] == f"Wrote {tmp_path / 'a.ply'} (best 2 match(es) in red)"
    assert len(_query_rows(first)) == 5
    # Another seed is another model: it must not read the seed-0 image features.
    other = cli(*common, "--clip.seed", "1", "--output", tmp_path / "b.ply")
    assert other.code == 0, other.text
    assert not any("prompt features from the cache" in line for line in other.lines)
    assert len(list((config.parent / CACHE).glob("features_*.pt"))) == 2
    again = cli(*common, "--output", tmp_path / "c.ply")
    assert again.code == 0, again.text
    assert sum("prompt features from the cache" in line for line in again.lines) == 1
    assert _query_rows(again) == _query_rows(first)
    assert (tmp_path / "c.ply").read_bytes() == (tmp_path / "a.ply").read_bytes()
    # And without the cache too.
    uncached = cli(*common, "--no-use-cache", "--output", tmp_path / "d.ply")
    assert uncached.code == 0 and _query_rows(uncached) == _query_rows(first)
    assert (tmp_path / "d.ply").read_bytes() == (tmp_path / "a.ply").read_bytes()


OFFLINE_LINE = (
    "error: CLIP weights ViT-L-14-336/openai are not in the local cache and the hub cannot be reached (offline): "
    "download them on a connected machine (open_clip caches them under ~/.cache/huggingface) or pass "
    "--clip.checkpoint FILE"
)


@pytest.mark.parametrize("command", ["eval", "query"])
def test_offline_default_clip_is_one_line_at_once(cli, tiny_trained_demo, tmp_path: Path, monkeypatch,
                                                  command: str) -> None:
    import open_clip

    from nvsmask3d.features import clip

    def no_download(*_a, **_k):
        raise AssertionError("open_clip must not be asked to load weights the cache does not hold, offline")

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(clip, "_OFFLINE", {})
    monkeypatch.setattr(open_clip, "create_model", no_download)
    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    extra = ["--text", "a chair", "--output", tmp_path / "q.ply"] if command == "query" else [
        "--output", tmp_path / "r.json"]
    t0 = time.perf_counter()
    r = cli(command, "--load-config", config, "--clip.cache-dir", tmp_path / "hub", *extra)
    assert time.perf_counter() - t0 < 5.0
    assert r.code == 2 and r.lines == [OFFLINE_LINE]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert sorted(p.name for p in config.parent.iterdir()) == ["config.yml"]


# -------------------------------------------------------------------------------------------------- query options


def test_query_highlight_above_the_proposal_count(cli, tiny_trained_demo, tiny_clip_args, encoder_builds,
                                                  tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    out = tmp_path / "q.ply"
    r = cli("query", "--load-config", config, "--text", "a chair", "--highlight", "24", "--output", out,
            *tiny_clip_args)
    assert r.code == 2
    assert r.lines[-1] == "error: --highlight 24: the scene has only 23 proposals"
    assert sum(line.startswith("error:") for line in r.lines) == 1
    _no_traceback(r)
    assert not out.exists() and not (config.parent / CACHE).exists()  # refused before any view or CLIP work
    assert encoder_builds == []  # and before the CLIP encoder was built


def test_query_top_above_the_proposal_count(cli, tiny_trained_demo, tiny_clip_args, encoder_builds,
                                            tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    out = tmp_path / "q.ply"
    r = cli("query", "--load-config", config, "--text", "a chair", "--top", "24", "--output", out, *tiny_clip_args)
    assert r.code == 2
    assert r.lines[-1] == "error: --top 24: the scene has only 23 proposals"
    assert sum(line.startswith("error:") for line in r.lines) == 1
    _no_traceback(r)
    assert not out.exists() and not (config.parent / CACHE).exists() and encoder_builds == []
    # At the count itself every proposal is ranked.
    r = cli("query", "--load-config", config, "--text", "a chair", "--top", "23", *tiny_clip_args)
    assert r.code == 0, r.text
    assert len(_query_rows(r)) == 23


def test_refused_query_leaves_no_output_folder(cli, tiny_trained_demo, tiny_clip_args, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    config = run_copy(config_path, tmp_path)
    (tmp_path / "kept").mkdir()
    for out in (tmp_path / "new" / "deeper" / "q.ply", tmp_path / "kept" / "new" / "q.ply"):
        r = cli("query", "--load-config", config, "--text", "a chair", "--highlight", "24", "--output", out,
                *tiny_clip_args)
        assert r.code == 2 and r.lines[-1] == "error: --highlight 24: the scene has only 23 proposals"
    # The folders the output check made are gone again; the one that was there before stays.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept", "run"]
    assert list((tmp_path / "kept").iterdir()) == []


# --------------------------------------------------------------------------------- scene checks before labelling


def test_export_of_a_scene_name_with_a_space_is_refused_before_labelling(cli, tiny_demo_root, tiny_trained_demo,
                                                                         tiny_clip_args, labelling_calls,
                                                                         tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    _, config = _scene_copy(tiny_demo_root, config_path, tmp_path, name="living room")
    out, export = tmp_path / "r.json", tmp_path / "pred"
    r = cli("eval", "--load-config", config, "--output", out, "--export-predictions", export, *tiny_clip_args)
    assert r.code == 2
    assert r.lines[-1] == (
        f"error: {config}: scene name 'living room' cannot be exported (the benchmark files need a name without "
        "spaces or path separators); rename the scene folder, or drop --export-predictions"
    )
    assert sum(line.startswith("error:") for line in r.lines) == 1
    _no_traceback(r)
    assert labelling_calls == []
    assert not out.exists() and not any(export.rglob("*")) and not (config.parent / CACHE).exists()
    assert not export.exists()  # the folder the export check made is removed again


def test_refused_eval_leaves_no_folder_it_made(cli, tiny_demo_root, tiny_trained_demo, tiny_clip_args,
                                               encoder_builds, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    _, config = _scene_copy(tiny_demo_root, config_path, tmp_path, name="living room")
    (tmp_path / "kept").mkdir()
    out, export = tmp_path / "results" / "run1" / "r.json", tmp_path / "kept" / "pred" / "scannet"
    r = cli("eval", "--load-config", config, "--output", out, "--export-predictions", export, *tiny_clip_args)
    assert r.code == 2 and r.lines[-1].startswith(f"error: {config}: scene name 'living room' cannot be exported")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept", "root", "run"]
    assert list((tmp_path / "kept").iterdir()) == [] and encoder_builds == []


def test_short_ground_truth_is_refused_before_labelling(cli, tiny_demo_root, tiny_trained_demo, tiny_clip_args,
                                                        labelling_calls, encoder_builds, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    root, config = _scene_copy(tiny_demo_root, config_path, tmp_path)
    gt = root / "ground_truth" / "demo.txt"
    lines = gt.read_text().splitlines(keepends=True)
    gt.write_text("".join(lines[:-5]))
    out = tmp_path / "r.json"
    r = cli("eval", "--load-config", config, "--output", out, *tiny_clip_args)
    assert r.code == 2
    assert r.lines[-1] == f"error: {gt}: {len(lines) - 5} lines, expected {len(lines)} (one per point)"
    assert sum(line.startswith("error:") for line in r.lines) == 1
    _no_traceback(r)
    assert labelling_calls == []
    assert not out.exists() and not (config.parent / CACHE).exists()
    assert encoder_builds == []  # the CLIP encoder is built only once every scene passed its checks


@pytest.mark.parametrize("problem", ["short ground truth", "scene name taken"])
def test_second_scene_is_checked_before_the_first_is_labelled(cli, tiny_demo_root, tiny_trained_demo,
                                                              tiny_clip_args, labelling_calls, tmp_path: Path,
                                                              problem: str) -> None:
    _, config_path = tiny_trained_demo
    good = run_copy(config_path, tmp_path / "a")
    if problem == "short ground truth":
        root, bad = _scene_copy(tiny_demo_root, config_path, tmp_path / "b", name="demo2")
        gt = root / "ground_truth" / "demo2.txt"
        lines = gt.read_text().splitlines(keepends=True)
        gt.write_text("".join(lines[:-5]))
        expected = f"error: {gt}: {len(lines) - 5} lines, expected {len(lines)} (one per point)"
    else:  # another dataset folder with a scene of the same name: the results are keyed by scene name
        _, bad = _scene_copy(tiny_demo_root, config_path, tmp_path / "b")
        expected = f"error: {bad}: scene demo is also the scene of {good}; pass each scene once"
    r = cli("eval", "--load-config", good, bad, "--output", tmp_path / "r.json", *tiny_clip_args)
    assert r.code == 2
    assert r.lines[-1] == expected
    assert labelling_calls == []


def test_nan_proposal_score_is_refused_before_labelling(cli, tiny_demo_root, tiny_trained_demo, tiny_clip_args,
                                                        tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    root, config = _scene_copy(tiny_demo_root, config_path, tmp_path)
    proposals = root / "replica_masks" / "demo.pt"
    masks, scores = torch.load(proposals)
    scores = scores.clone().float()
    scores[1] = float("nan")
    torch.save((masks, scores), proposals)
    out = tmp_path / "r.json"
    r = cli("eval", "--load-config", config, "--output", out, *tiny_clip_args)
    assert r.code == 2
    assert r.lines[-1] == f"error: {proposals}: proposal scores must be finite and >= 0; proposal 1 has nan"
    assert sum(line.startswith("error:") for line in r.lines) == 1
    _no_traceback(r)
    assert not out.exists() and not (config.parent / CACHE).exists()


def test_other_methods_run_config_is_one_line(cli, tiny_trained_demo, tmp_path: Path) -> None:
    import yaml

    from nvsmask3d.scene import read_run_config

    _, config_path = tiny_trained_demo
    foreign = read_run_config(config_path)
    foreign.method_name = "splatfacto"
    config = tmp_path / "config.yml"
    config.write_text(yaml.dump(foreign))
    out = tmp_path / "r.json"
    r = cli("eval", "--load-config", config, "--output", out)
    assert r.code == 2 and r.lines == [
        f"error: {config}: a 'splatfacto' run, not an nvsmask3d one (pass the config.yml that ns-train nvsmask3d "
        "wrote in the run's folder)"
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.yml"]


# ------------------------------------------------------------------------------------------------ poses, images


def test_scaled_and_sheared_poses_are_refused_by_name(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.console import UserInputError
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    root = tmp_path / "root"
    shutil.copytree(tiny_demo_root, root)
    bad = list(range(0, 60, 3))  # 20 of the 60 frames
    for i in bad:
        path = root / "demo" / "poses" / f"{i}.txt"
        c2w = np.loadtxt(path)
        if i % 2:
            c2w[:3, :3] *= 1.05  # scaled
        else:
            c2w[:3, :3] = c2w[:3, :3] @ np.array([[1.0, 0.05, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # sheared
        np.savetxt(path, c2w)
    with pytest.raises(UserInputError) as exc:
        ReplicaDataParserConfig(data=root, sequence="demo").setup().get_dataparser_outputs("train")
    assert str(exc.value) == (f"{root / 'demo'}: poses/0.txt: rotation has shear (singular values 1.025, 1.000, "
                              "0.975) (not a rigid pose) (and 19 more frame(s)); fix the pose or remove the frame")


@pytest.fixture(scope="module")
def ns_train_on_truncated_jpeg(tiny_demo_root: Path, tmp_path_factory):
    """``ns-train nvsmask3d`` (a real process) on a copy of the demo scene whose frame 7 is cut in half."""
    base = tmp_path_factory.mktemp("truncated_jpeg")
    root = base / "root"
    shutil.copytree(tiny_demo_root, root)
    jpg = root / "demo" / "color" / "7.jpg"
    data = jpg.read_bytes()
    jpg.write_bytes(data[: len(data) // 2])
    ns_train = Path(sys.executable).with_name("ns-train")
    env = {**os.environ, "HF_HUB_OFFLINE": "1",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        [str(ns_train), "nvsmask3d", "--data", str(root / "demo"), "--machine.device-type", "cpu", "--vis",
         "tensorboard", "--output-dir", str(base / "out"), "--max-num-iterations", "5"],
        capture_output=True, text=True, env=env, timeout=300, cwd=base,
    )
    return proc, jpg, len(data) // 2, base / "out"


def test_ns_train_names_the_truncated_jpeg_in_one_line(ns_train_on_truncated_jpeg) -> None:
    proc, jpg, size, out = ns_train_on_truncated_jpeg
    assert proc.returncode != 0
    assert "Traceback" not in proc.stdout + proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.strip()]  # the package's console is stdout
    assert lines[-1] == f"error: {jpg}: truncated JPEG image ({size} bytes, no end marker); restore the file from the dataset"
    assert sum(line.startswith("error:") for line in (proc.stdout + proc.stderr).splitlines()) == 1
    assert list(out.rglob("*.ckpt")) == []  # failed at the dataparser, before any training step


def test_ns_train_exits_2_on_a_user_error(ns_train_on_truncated_jpeg) -> None:
    proc, _, _, _ = ns_train_on_truncated_jpeg
    assert proc.returncode == 2


# ---------------------------------------------------------------------------------------------- outputs, options


@pytest.mark.parametrize("command", ["eval", "query", "ap", "demo-scene"])
def test_unwritable_output_folder_is_one_line(cli, tiny_trained_demo, tmp_path: Path, monkeypatch,
                                              command: str) -> None:
    from nvsmask3d.scripts import checks

    _, config_path = tiny_trained_demo
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    # The tests run as root, who may write anywhere: the folder is made unwritable by the check's own eyes.
    monkeypatch.setattr(checks.os, "access", lambda p, mode: False if Path(p) == locked else real_access(p, mode))
    (tmp_path / "gt").mkdir()
    target = {"eval": locked / "new" / "r.json", "query": locked / "q.ply", "ap": locked / "r.json",
              "demo-scene": locked / "scene"}[command]
    args = {
        "eval": ["eval", "--load-config", config_path, "--output", target],
        "query": ["query", "--load-config", config_path, "--text", "a chair", "--output", target],
        "ap": ["ap", "--pred-path", tmp_path / "pred", "--gt-path", tmp_path / "gt", "--output", target],
        "demo-scene": ["demo-scene", "--output", target],
    }[command]
    r = cli(*args)
    assert r.code == 2 and r.lines == [
        f"error: --output {target}: {locked} is not writable; pass a path in a writable folder"
    ]
    assert list(locked.iterdir()) == []


def test_output_below_a_missing_mount_is_one_line(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    target = Path("/proc/nvsmask3d/results.json")  # /proc takes no new folders, even from root
    r = cli("eval", "--load-config", config_path, "--output", target)
    assert r.code == 2 and r.lines == [
        f"error: --output {target}: cannot create {target.parent} (No such file or directory); pass another path"
    ]


def test_prompts_max_proposals_leaves_no_folder(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    sheets = tmp_path / "sheets"
    r = cli("prompts", "--load-config", config_path, "--max-proposals", "-2", "--save-prompts", sheets)
    assert r.code == 2 and r.lines == ["error: --max-proposals must be in [1, 1000000], got -2"]
    assert list(tmp_path.iterdir()) == []


def test_prompts_min_mask_pixels_leaves_no_folder(cli, tiny_trained_demo, tmp_path: Path) -> None:
    _, config_path = tiny_trained_demo
    sheets = tmp_path / "sheets"
    r = cli("prompts", "--load-config", config_path, "--min-mask-pixels", "0", "--save-prompts", sheets)
    assert r.code == 2 and r.lines == ["error: --min-mask-pixels must be in [1, 10000000], got 0"]
    assert list(tmp_path.iterdir()) == []


def test_viewer_panel_prints_error_text_as_is(capsys) -> None:
    from types import SimpleNamespace

    from nvsmask3d.console import UserInputError
    from nvsmask3d.viewer.panel import NVSMask3DPanel

    def broken():
        raise UserInputError("masks.pt: shape (5, 7) (it looks transposed: [masks, points]); pass [points, masks]")

    panel = SimpleNamespace(status=SimpleNamespace(content=""))
    capsys.readouterr()
    assert NVSMask3DPanel._guarded(panel, broken)() is None
    assert capsys.readouterr().out == ("nvsmask3d viewer: UserInputError: masks.pt: shape (5, 7) (it looks transposed: "
                                       "[masks, points]); pass [points, masks]\n")
    assert panel.status.content == ("**Error:** masks.pt: shape (5, 7) (it looks transposed: [masks, points]); pass "
                                    "[points, masks]")
