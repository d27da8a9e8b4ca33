"""``nvsmask3d benchmark --collect DIR`` reads nothing outside DIR, and a damaged result fails its scene in one line.

A finished benchmark folder (one scene, one configuration) is copied and damaged per case: its predictions.pt
deleted, truncated, or a link out of the folder; the ground truth it names outside the folder with the scene's
copy gone; the scene's ``truth/`` copy, or ``truth/`` itself, a link that leaves the folder. ``--collect`` still
writes the tables (exit 0), lists the scene as failed with one line naming the file, and leaves the results and
the dataset byte-identical.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Dict, List

import pytest
import torch
from helpers.benchmark_inputs import clip_args, make_scenes, run_cli, truncate, write_tiny_clip
from helpers.refused_inputs import tree_digest as checksums

SCENE, CONFIG = "good", "crop_n0"


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Dict[str, Path]:
    """A finished benchmark folder of one demo scene and one configuration, and its dataset root."""
    root = tmp_path_factory.mktemp("collect_containment")
    data = make_scenes(root / "data", {SCENE: 0})
    args = ["benchmark", "--data", str(data), "--output", str(root / "bench"), "--configs", "prompt=crop",
            "n_interp=0", "--steps", "10", "--save-every", "10", "--device", "cpu", "--top-k", "2", "--no-live",
            *clip_args(write_tiny_clip(root / "clip"))]
    proc = run_cli(args, cwd=root)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert (root / "bench" / "scenes" / SCENE / CONFIG / "predictions.pt").is_file()
    return {"bench": root / "bench", "data": data}


@pytest.fixture
def bench(finished, tmp_path: Path) -> Path:
    """A private copy of the finished benchmark folder (resolved: the paths the messages name)."""
    copy = tmp_path / "bench"
    shutil.copytree(finished["bench"], copy, symlinks=True)
    return copy.resolve()


def collect(cli, bench: Path, data: Path) -> tuple:
    """``--collect`` on ``bench``: (result, the lines naming the scene's failure); checks that the scene's results
    and the dataset are byte-identical afterwards and that the tables were written without the scene."""
    results, dataset = checksums(bench / "scenes"), checksums(data)
    result = cli("benchmark", "--collect", bench)
    assert result.code == 0 and "Traceback" not in result.text, result.text
    assert checksums(bench / "scenes") == results and checksums(data) == dataset
    summary = json.loads((bench / "summary.json").read_text())
    assert summary["configs"][CONFIG]["scenes"] == [] and summary["missing"][SCENE]["stage"] == "failed"
    assert summary["missing"][SCENE]["log"] is None and summary["missing"][SCENE]["configs"] == [CONFIG]
    failed: List[str] = [line for line in result.lines if line.startswith(f"{SCENE} failed: ")]
    assert failed == [f"{SCENE} failed: {summary['missing'][SCENE]['error']}"]
    return result, failed[0]


def _fix(bench: Path) -> str:
    return (f"remove {bench / 'scenes' / SCENE / CONFIG} and run the benchmark again, which evaluates that "
            "configuration anew")


def test_the_finished_folder_collects_its_scene(cli, bench: Path) -> None:
    # What every case below damages: undamaged, the scene is scored.
    result = cli("benchmark", "--collect", bench)
    assert result.code == 0, result.text
    summary = json.loads((bench / "summary.json").read_text())
    assert summary["missing"] == {} and summary["configs"][CONFIG]["scenes"] == [SCENE]


def test_a_deleted_predictions_file_fails_its_scene_in_one_line(cli, bench: Path, finished) -> None:
    pred = bench / "scenes" / SCENE / CONFIG / "predictions.pt"
    pred.unlink()
    _, line = collect(cli, bench, finished["data"])
    assert line == f"{SCENE} failed: {pred}: missing, though its results.json is there; {_fix(bench)}"


def test_a_truncated_predictions_file_fails_its_scene_in_one_line(cli, bench: Path, finished) -> None:
    pred = bench / "scenes" / SCENE / CONFIG / "predictions.pt"
    truncate(pred)
    _, line = collect(cli, bench, finished["data"])
    assert line == (f"{SCENE} failed: {pred}: unreadable, truncated or damaged (OSError: [Errno 22] Invalid "
                    f"argument); {_fix(bench)}")


def test_a_predictions_file_linked_from_outside_is_not_read(cli, bench: Path, finished, tmp_path: Path) -> None:
    pred = bench / "scenes" / SCENE / CONFIG / "predictions.pt"
    outside = tmp_path / "elsewhere.pt"
    shutil.move(pred, outside)
    pred.symlink_to(outside)
    _, line = collect(cli, bench, finished["data"])
    assert line == (f"{SCENE} failed: {pred}: resolves to {outside}, outside the benchmark folder {bench}; copy the "
                    f"file into {bench} instead of linking to it")


def test_a_ground_truth_named_outside_the_folder_is_not_read(cli, bench: Path, finished) -> None:
    # What earlier versions relied on: the dataset's file the predictions name, read when the scene's copy is absent.
    pred = bench / "scenes" / SCENE / CONFIG / "predictions.pt"
    copy = bench / "scenes" / SCENE / "truth" / "ground_truth.txt"
    named = torch.load(pred, weights_only=True)["gt_path"]
    assert Path(named).is_file() and not Path(named).is_relative_to(bench)  # the dataset's own file
    copy.unlink()
    _, line = collect(cli, bench, finished["data"])
    assert line == (f"{SCENE} failed: {pred}: names {named}, which is not inside the benchmark folder {bench} "
                    f"(--collect reads that folder alone), and {copy} is absent; {_fix(bench)}")


def test_a_ground_truth_copy_linked_out_of_the_folder_is_not_read(cli, bench: Path, finished,
                                                                  tmp_path: Path) -> None:
    copy = bench / "scenes" / SCENE / "truth" / "ground_truth.txt"
    outside = tmp_path / "other_truth.txt"
    shutil.move(copy, outside)
    copy.symlink_to(outside)
    _, line = collect(cli, bench, finished["data"])
    assert line == (f"{SCENE} failed: {copy}: resolves to {outside}, outside the benchmark folder {bench}; copy the "
                    f"file into {bench} instead of linking to it")


def test_a_truth_folder_linked_out_of_the_folder_is_not_read(cli, bench: Path, finished, tmp_path: Path) -> None:
    truth = bench / "scenes" / SCENE / "truth"
    outside = tmp_path / "truth_elsewhere"
    shutil.move(truth, outside)
    truth.symlink_to(outside, target_is_directory=True)
    _, line = collect(cli, bench, finished["data"])
    assert line == (f"{SCENE} failed: {truth / 'ground_truth.txt'}: resolves to {outside / 'ground_truth.txt'}, "
                    f"outside the benchmark folder {bench}; copy the file into {bench} instead of linking to it")


def test_keeping_the_truth_refuses_a_truth_folder_that_links_out(tmp_path: Path) -> None:
    from nvsmask3d.benchmark.results import keep_truth
    from nvsmask3d.console import UserInputError

    scene, outside = tmp_path / "scenes" / SCENE, tmp_path / "outside"
    scene.mkdir(parents=True)
    outside.mkdir()
    (scene / "truth").symlink_to(outside, target_is_directory=True)
    gt = tmp_path / "gt.txt"
    gt.write_text("1\n2\n")
    with pytest.raises(UserInputError) as err:
        keep_truth(scene, gt, None)
    assert str(err.value) == (f"{scene / 'truth'}: resolves to {outside}, outside the scene folder {scene}; copy the "
                              f"file into {scene} instead of linking to it")
    assert list(outside.iterdir()) == []  # nothing written through the link
