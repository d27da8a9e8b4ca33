"""Nothing a user owns is written over (nvsmask3d/data/ownership.py): ``nvsmask3d export``, ``eval``, ``prompts`` and
``benchmark`` refuse, in one line and before any work, an output in the dataset a run reads, among runs or in a
run's checkpoint folder, and a folder that they did not write; the dataset and the runs stay byte-identical.
The folders they do write carry the marker, and an export killed mid-way leaves a staging folder that the next
export removes."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from helpers.ownership import checksums, kill, staging_of_child
from helpers.runs import run_copy

from nvsmask3d.data.ownership import MARKER

FAST = ["--proposals", "gt", "--top-k", "3", "--n-interp", "0"]


@pytest.fixture
def run_config(tiny_trained_demo, tmp_path: Path) -> Path:
    return run_copy(tiny_trained_demo[1], tmp_path)


@pytest.fixture
def runs(tiny_trained_demo, tmp_path: Path) -> Path:
    """ns-train's output folder holding a whole copy of the trained demo run: ``outputs/demo/nvsmask3d/t``."""
    source = tiny_trained_demo[1].parent
    run = tmp_path / "outputs" / "demo" / "nvsmask3d" / "t"
    shutil.copytree(source, run, ignore=shutil.ignore_patterns("nvsmask3d_cache", "events.*"))
    return tmp_path / "outputs"


def _real(path: Path) -> Path:
    return Path(os.path.realpath(path))


def test_export_into_the_dataset_is_refused_and_the_dataset_is_untouched(cli, run_config, tiny_demo_root,
                                                                           tiny_clip_args, tmp_path: Path) -> None:
    dataset, run = checksums(tiny_demo_root), checksums(run_config.parent)
    for output in (tiny_demo_root, tiny_demo_root / "demo", tiny_demo_root / "exports"):
        r = cli("export", "--load-config", run_config, *FAST, "--output", output, *tiny_clip_args)
        assert (r.code, r.lines) == (2, [
            f"error: --output {output}: inside the dataset folder {tiny_demo_root} that the run reads, whose files "
            "are not written over; pass a path outside it"])
    assert checksums(tiny_demo_root) == dataset and checksums(run_config.parent) == run


def test_export_among_runs_or_into_a_checkpoint_folder_is_refused(cli, runs, tiny_demo_root, tiny_clip_args) -> None:
    run = runs / "demo" / "nvsmask3d" / "t"
    before, dataset = checksums(runs), checksums(tiny_demo_root)
    cases = {
        runs: f"error: --output {runs}: holds the run {run} (its config.yml), which an output must not mix with; "
              "pass a folder of its own",
        run: f"error: --output {run}: holds the run {run} (its config.yml), which an output must not mix with; "
             "pass a folder of its own",
        run / "nerfstudio_models": f"error: --output {run / 'nerfstudio_models'}: inside the checkpoint folder "
                                   f"{_real(run / 'nerfstudio_models')} of a run (nerfstudio reads every file there "
                                   "as a checkpoint); pass a path outside it",
    }
    for output, line in cases.items():
        r = cli("export", "--load-config", run / "config.yml", *FAST, "--output", output, *tiny_clip_args)
        assert (r.code, r.lines) == (2, [line])
    assert checksums(runs) == before and checksums(tiny_demo_root) == dataset


def test_export_replaces_only_its_own_scene_folders(cli, run_config, tiny_demo_root, tiny_clip_args,
                                                    tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    (mine / "demo").mkdir(parents=True)
    (mine / "demo" / "notes.txt").write_text("my notes on the demo room\n")
    dataset, run, users = checksums(tiny_demo_root), checksums(run_config.parent), checksums(mine)
    r = cli("export", "--load-config", run_config, *FAST, "--output", mine, *tiny_clip_args)
    assert (r.code, r.lines) == (2, [
        f"error: --output {mine}: {mine / 'demo'} was not written by nvsmask3d export (it has no {MARKER}), so it is "
        "not written over; pass another --output, or move it away"])
    assert checksums(mine) == users and checksums(tiny_demo_root) == dataset and checksums(run_config.parent) == run

    out = tmp_path / "exports"
    for _ in range(2):  # the second replaces the first: its own folder
        r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
        assert r.code == 0, r.text
        assert sorted(p.name for p in (out / "demo").iterdir()) == [
            MARKER, "demo_classes.ply", "demo_instances.ply", "demo_legend.png", "demo_splat.ply"]
        marker = json.loads((out / "demo" / MARKER).read_text())
        assert (marker["kind"], marker["command"], marker["pid"]) == ("export", "nvsmask3d export", os.getpid())
        assert sorted(p.name for p in out.iterdir()) == ["demo"]  # no staging folder left

    (out / "demo" / "notes.txt").write_text("added by hand\n")
    exported = checksums(out)
    r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
    assert (r.code, r.lines) == (2, [
        f"error: --output {out}: {out / 'demo'} holds notes.txt, which nvsmask3d export did not write, so it is not "
        "replaced; pass another --output, or move it away"])
    assert checksums(out) == exported and checksums(tiny_demo_root) == dataset


def test_a_killed_export_s_staging_folder_is_removed_by_the_next_export(cli, run_config, tiny_clip_args,
                                                                        tmp_path: Path) -> None:
    out = tmp_path / "exports"
    out.mkdir()
    killed, live = (staging_of_child(out, ".exporting-demo.", "demo/demo_instances.ply") for _ in range(2))
    try:
        kill(killed)  # what SIGKILL during an export leaves: its staging folder with a partial PLY
        stagings = sorted(p.name for p in out.iterdir())
        assert len(stagings) == 2 and all(name.startswith(".exporting-demo.") for name in stagings)
        unmarked = out / ".exporting-demo.notours1"  # named like ours, but nothing says nvsmask3d made it
        unmarked.mkdir()
        (unmarked / "keep.txt").write_text("x")
        by_pid = {json.loads((out / n / MARKER).read_text())["pid"]: n for n in stagings}
        r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
        assert r.code == 0, r.text
        # the killed export's folder is gone; the one another export still builds in, and the unmarked one, stay
        assert sorted(p.name for p in out.iterdir()) == sorted([by_pid[live.pid], unmarked.name, "demo"])
        assert (unmarked / "keep.txt").read_text() == "x"
    finally:
        kill(live)


def test_eval_outputs_stay_out_of_the_dataset_the_runs_and_the_user_s_folders(cli, run_config, tiny_demo_root,
                                                                             tiny_clip_args, tmp_path: Path) -> None:
    folder = tmp_path / "predictions"
    folder.mkdir()
    (folder / "demo.txt").write_text("my own list\n")
    run = run_config.parent
    before = {p: checksums(p) for p in (tiny_demo_root, run, folder)}
    ckpt_dir = tmp_path / "outputs" / "demo" / "nvsmask3d" / "t" / "nerfstudio_models"
    ckpt_dir.mkdir(parents=True)
    (ckpt_dir.parent / "config.yml").write_text(run_config.read_text())
    cases = [
        (["--export-predictions", folder],
         f"error: --export-predictions {folder}: {folder} was not written by nvsmask3d eval --export-predictions (it "
         f"has no {MARKER}), so it is not written over; pass another --export-predictions, or move it away"),
        (["--output", tiny_demo_root / "demo" / "results.json"],
         f"error: --output {tiny_demo_root / 'demo' / 'results.json'}: inside the dataset folder {tiny_demo_root} "
         "that the run reads, whose files are not written over; pass a path outside it"),
        (["--output", ckpt_dir / "results.json"],
         f"error: --output {ckpt_dir / 'results.json'}: inside the checkpoint folder {_real(ckpt_dir)} of a run "
         "(nerfstudio reads every file there as a checkpoint); pass a path outside it"),
        (["--save-prompts", tiny_demo_root / "prompts"],
         f"error: --save-prompts {tiny_demo_root / 'prompts'}: inside the dataset folder {tiny_demo_root} that the "
         "run reads, whose files are not written over; pass a path outside it"),
    ]
    for args, line in cases:
        r = cli("eval", "--load-config", run_config, *FAST, *args, *tiny_clip_args)
        assert (r.code, r.lines) == (2, [line])
    assert {p: checksums(p) for p in before} == before
    assert sorted(p.name for p in ckpt_dir.iterdir()) == []

    fresh = tmp_path / "fresh"
    for _ in range(2):  # its own folder: written, then written again
        r = cli("eval", "--load-config", run_config, *FAST, "--export-predictions", fresh, "--output",
                tmp_path / "r.json", *tiny_clip_args)
        assert r.code == 0, r.text
        marker = json.loads((fresh / MARKER).read_text())
        assert (marker["kind"], marker["command"]) == ("predictions", "nvsmask3d eval --export-predictions")
        assert sorted(p.name for p in fresh.iterdir()) == [MARKER, "demo.txt", "pred_mask"]


def test_prompts_refuse_a_folder_they_did_not_write(cli, run_config, tmp_path: Path) -> None:
    folder = tmp_path / "pictures"
    folder.mkdir()
    (folder / "holiday.png").write_bytes(b"\x89PNG not really")
    before = checksums(folder)
    r = cli("prompts", "--load-config", run_config, "--save-prompts", folder, *FAST)
    assert (r.code, r.lines) == (2, [
        f"error: --save-prompts {folder}: {folder} was not written by nvsmask3d prompts (it has no {MARKER}), so it "
        "is not written over; pass another --save-prompts, or move it away"])
    assert checksums(folder) == before


def test_benchmark_writes_only_into_a_benchmark_folder(cli, tiny_demo_root, tmp_path: Path) -> None:
    from nvsmask3d.benchmark.spec import check_benchmark_folder

    folder = tmp_path / "results"
    folder.mkdir()
    (folder / "tables.md").write_text("my own tables\n")
    before, dataset = checksums(folder), checksums(tiny_demo_root)
    cases = {
        folder: f"error: --output {folder}: {folder} was not written by nvsmask3d benchmark (it has no {MARKER}), so "
                "it is not written over; pass another --output, or move it away",
        tiny_demo_root / "bench": f"error: --output {tiny_demo_root / 'bench'}: inside the dataset folder "
                                  f"{tiny_demo_root} that the run reads, whose files are not written over; pass a "
                                  "path outside it",
    }
    for output, line in cases.items():
        r = cli("benchmark", "--data", tiny_demo_root, "--output", output, "--steps", "1", "--device", "cpu")
        assert (r.code, r.lines) == (2, [line])
    assert checksums(folder) == before and checksums(tiny_demo_root) == dataset
    assert not (tiny_demo_root / "bench").exists()

    # A benchmark folder of an earlier version (its benchmark.json, no marker) is still one of ours.
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "benchmark.json").write_text(json.dumps({"dataset": "replica", "scenes": ["demo"], "configs": []}))
    check_benchmark_folder(earlier, tiny_demo_root)
