"""The benchmark worker's pieces: trainer options, error lines, saved predictions, hashes and resumable state."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import torch

from nvsmask3d.benchmark.grid import parse_configs
from nvsmask3d.benchmark.jobs import (
    BenchmarkSpec,
    ClipOptions,
    TrainOptions,
    apply_train_args,
    config_hash,
    data_fingerprint,
    last_error_line,
    load_predictions,
    pending_configs,
    save_predictions,
    train_args_to_cli,
    train_hash,
    write_json,
)
from nvsmask3d.console import UserInputError
from nvsmask3d.eval.labelling import EvalConfig, SceneResult


def test_train_args_become_nerfstudio_options() -> None:
    from nvsmask3d.method_configs import make_trainer_config

    assert train_args_to_cli(["pipeline.datamanager.camera-res-scale-factor=0.5", "--mixed-precision"]) == [
        "--pipeline.datamanager.camera-res-scale-factor", "0.5", "--mixed-precision"]
    config = apply_train_args(make_trainer_config(100), ["pipeline.datamanager.camera-res-scale-factor=0.5",
                                                         "pipeline.model.sh-degree=1", "steps-per-save=7"])
    assert config.pipeline.datamanager.camera_res_scale_factor == 0.5
    assert config.pipeline.model.sh_degree == 1 and config.steps_per_save == 7 and config.max_num_iterations == 100
    with pytest.raises(UserInputError, match="not valid nerfstudio trainer options"):
        apply_train_args(make_trainer_config(100), ["pipeline.no-such-option=1"])
    with pytest.raises(UserInputError, match="expected KEY=VALUE"):
        train_args_to_cli(["=3"])


def test_last_error_line(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    assert last_error_line(log) is None
    log.write_text("step 1\nTraceback (most recent call last):\n  File x\nOSError: image file is truncated\n"
                   "a later line\n")
    assert last_error_line(log) == "OSError: image file is truncated"
    log.write_text("srun: launch\nslurmstepd: error: *** JOB 7 ON vm CANCELLED AT 2026-01-01T00:00:00 ***\n\n")
    assert last_error_line(log) == "slurmstepd: error: *** JOB 7 ON vm CANCELLED AT 2026-01-01T00:00:00 ***"
    log.write_text("slurmstepd-vm: error: *** JOB 1 ON vm CANCELLED AT 2026-12-16T15:30:55 ***\n"
                   "srun: forcing job termination\nsrun: error: vm: task 0: Killed\nsrun: Force Terminated\n")
    assert last_error_line(log) == "slurmstepd-vm: error: *** JOB 1 ON vm CANCELLED AT 2026-12-16T15:30:55 ***"
    log.write_text("all fine\nthe end\n")
    assert last_error_line(log) == "the end"


def test_predictions_round_trip(tmp_path: Path) -> None:
    gen = torch.Generator().manual_seed(0)
    masks = torch.rand(5, 300, generator=gen) > 0.7
    masks[2] = False  # an empty mask survives too
    gt = tmp_path / "gt.txt"
    gt.write_text("\n".join(str(v) for v in (torch.arange(300) % 3 * 1000 + 20001).tolist()) + "\n")
    result = SceneResult("s", "replica", masks, torch.tensor([3, 5, 7, 9, 11]), torch.rand(5, generator=gen), 6, 1,
                         None, None)
    save_predictions(tmp_path / "p.pt", result, str(gt), 300)
    back = load_predictions(tmp_path / "p.pt")
    assert torch.equal(back.masks, masks) and torch.equal(back.label_ids, result.label_ids)
    assert torch.equal(back.scores, result.scores) and back.name == "s" and back.dataset == "replica"
    assert back.gt_ids.shape == (300,) and int(back.gt_ids[4]) == 21001
    assert {p.name for p in tmp_path.iterdir()} == {"gt.txt", "p.pt"}  # no temporary file left


def _spec(tmp_path: Path, data: Path, **train) -> BenchmarkSpec:
    return BenchmarkSpec(tmp_path / "out", "replica", data, ["s0"], parse_configs(["prompt=crop,blur"]),
                         EvalConfig(top_k=2), ClipOptions("m", None, None, None), TrainOptions(steps=30, **train))


def _scene(root: Path) -> Path:
    d = root / "s0"
    for sub in ("color", "depth", "poses"):
        (d / sub).mkdir(parents=True)
    (d / "color" / "0.jpg").write_bytes(b"jpeg")
    (d / "depth" / "0.png").write_bytes(b"png-bytes")
    return d


def test_hashes_follow_the_data_and_the_options(tmp_path: Path) -> None:
    scene = _scene(tmp_path / "data")
    spec = _spec(tmp_path, tmp_path / "data")
    h = train_hash(spec, "s0")
    assert h == train_hash(_spec(tmp_path, tmp_path / "data"), "s0")
    assert h != train_hash(_spec(tmp_path, tmp_path / "data", train_args=["pipeline.model.sh-degree=1"]), "s0")
    fp = data_fingerprint(scene)
    (scene / "depth" / "0.png").write_bytes(b"png-bytez")  # same size, new contents and time
    assert data_fingerprint(scene) != fp and train_hash(spec, "s0") != h
    a, b = spec.configs
    assert config_hash(spec, "s0", a, ["ckpt", 1, 2]) != config_hash(spec, "s0", b, ["ckpt", 1, 2])
    assert config_hash(spec, "s0", a, ["ckpt", 1, 2]) != config_hash(spec, "s0", a, ["ckpt", 1, 3])


def test_pending_configs_needs_a_finished_run_and_matching_hashes(tmp_path: Path) -> None:
    from nvsmask3d.benchmark.jobs import _stamp, results_path, run_dir

    _scene(tmp_path / "data")
    spec = _spec(tmp_path, tmp_path / "data")
    assert [c.id for c in pending_configs(spec, "s0")] == ["crop", "blur"]  # untrained
    run = run_dir(spec, "s0")
    (run / "nerfstudio_models").mkdir(parents=True)
    ckpt = run / "nerfstudio_models" / "step-000000029.ckpt"
    ckpt.write_bytes(b"weights")
    (run / "config.yml").write_text("x")
    done = {"train_hash": train_hash(spec, "s0"), "config": str(run / "config.yml"), "checkpoint": str(ckpt),
            "checkpoint_stamp": _stamp(ckpt)}
    write_json(run / "train_done.json", done)
    assert [c.id for c in pending_configs(spec, "s0")] == ["crop", "blur"]  # trained, nothing evaluated
    crop = spec.configs[0]
    write_json(results_path(spec, "s0", "crop"), {"config_hash": config_hash(spec, "s0", crop, _stamp(ckpt))})
    write_json(results_path(spec, "s0", "blur"), {"config_hash": "stale"})
    assert [c.id for c in pending_configs(spec, "s0")] == ["blur"]
    time.sleep(0.01)
    ckpt.write_bytes(b"retrained")  # a new checkpoint: results are out of date
    write_json(run / "train_done.json", {**done, "checkpoint_stamp": _stamp(ckpt)})
    assert [c.id for c in pending_configs(spec, "s0")] == ["crop", "blur"]


def test_spec_round_trips_through_json(tmp_path: Path) -> None:
    spec = _spec(tmp_path, tmp_path / "data", train_args=["a=1"])
    spec.settings.sam_checkpoint = tmp_path / "sam.pth"
    spec.clip = ClipOptions("m", "openai", tmp_path / "w.pt", tmp_path / "m.json")
    spec.save()
    back = BenchmarkSpec.load(spec.output)
    assert back == spec
