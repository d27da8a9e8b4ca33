"""The benchmark's training step: one nerfstudio run per scene, resumed from its latest checkpoint, reused once done.

The run folder is named by the scene's train hash (:func:`nvsmask3d.benchmark.spec.train_hash`), so repaired data
or other training options make a new run, and a run counts as finished only when its ``train_done.json`` exists.
Checkpoints are saved every ``save_every`` steps: a preempted, requeued or cancelled job resumes from the latest one
that loads.
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import tyro
from rich.markup import escape

from nvsmask3d.benchmark.files import write_json
from nvsmask3d.benchmark.spec import BenchmarkSpec, finished_run, run_dir, scene_dir, train_hash
from nvsmask3d.console import CONSOLE, UserInputError, print_warning
from nvsmask3d.data.untrusted import load_torch_file
from nvsmask3d.datasets.registry import get_profile
from nvsmask3d.settings.identity import file_stamp
from nvsmask3d.train_run import build_trainer_config, train


def trainer_config(spec: BenchmarkSpec, scene: str, device_type: str):
    """The scene's nerfstudio TrainerConfig: the nvsmask3d method, the dataset's dataparser, the options."""
    t = spec.train
    dataparser = get_profile(spec.dataset).dataparser_config(Path(spec.data), scene, scene_dir(spec, scene) / "cache")
    config = build_trainer_config(
        spec.data, scene, scene_dir(spec, scene) / "train", t.steps, rasterizer=t.rasterizer,
        device_type=device_type, eval_interval=0, experiment_name=scene, timestamp=train_hash(spec, scene),
        dataparser=dataparser,
    )
    config.steps_per_save = max(1, min(t.save_every, t.steps))
    config.save_only_latest_checkpoint = True
    if t.train_args:
        config = apply_train_args(config, t.train_args)
    return config


def train_args_to_cli(train_args: Sequence[str]) -> List[str]:
    """``KEY=VALUE`` / ``KEY`` → nerfstudio's ``--KEY VALUE`` / ``--KEY``."""
    argv: List[str] = []
    for arg in train_args:
        key, eq, value = arg.partition("=")
        key = key.strip().lstrip("-")
        if not key:
            raise UserInputError(f"--train-arg {arg!r}: expected KEY=VALUE (e.g. pipeline.model.sh-degree=2)")
        argv.append(f"--{key}")
        if eq:
            argv.extend(value.split(" ") if value else [""])
    return argv


def apply_train_args(config, train_args: Sequence[str]):
    """``config`` with nerfstudio trainer options applied, parsed by tyro as ``ns-train`` parses them."""
    argv = train_args_to_cli(train_args)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            return tyro.cli(type(config), default=config, args=argv)
    except SystemExit:
        raise UserInputError(f"--train-arg {' '.join(train_args)}: not valid nerfstudio trainer options "
                             f"(see ns-train nvsmask3d --help)") from None


def latest_checkpoint(ckpt_dir: Path) -> Optional[Path]:
    """The run's newest ``step-*.ckpt`` (None when there is none)."""
    ckpts = sorted(ckpt_dir.glob("step-*.ckpt")) if ckpt_dir.is_dir() else []
    return ckpts[-1] if ckpts else None


CHECKPOINT_INSTEAD = "remove it to resume from an earlier checkpoint, or start the benchmark in a new folder"
"""What to do with a checkpoint that holds more than nerfstudio writes (tensors, numbers, strings)."""


def usable_checkpoint(ckpt_dir: Path) -> Optional[Path]:
    """The latest checkpoint that loads as data (nerfstudio writes only tensors, numbers and strings); a torn one
    (a job killed while saving) is removed. One holding pickled objects is refused (UserInputError), never loaded."""
    while True:
        ckpt = latest_checkpoint(ckpt_dir)
        if ckpt is None:
            return None
        try:
            load_torch_file(ckpt, "checkpoint", CHECKPOINT_INSTEAD, numpy=True)
            return ckpt
        except UserInputError:
            raise
        except Exception as exc:  # torn or corrupt file
            print_warning(f"{ckpt}: unreadable ({type(exc).__name__}); removed, training resumes earlier")
            ckpt.unlink()


def train_scene(spec: BenchmarkSpec, scene: str, device_type: str) -> Dict[str, Any]:
    """Train the scene (resuming from the run's latest checkpoint) unless it has finished; its train_done.json."""
    done = finished_run(spec, scene)
    if done is not None:
        CONSOLE.print(f"{escape(scene)}: reusing the finished run {escape(str(run_dir(spec, scene)))}")
        return done
    config = trainer_config(spec, scene, device_type)
    base = config.get_base_dir()
    ckpt_dir = base / config.relative_model_dir
    ckpt = usable_checkpoint(ckpt_dir)
    t0 = time.perf_counter()
    if ckpt is not None:
        step = int(ckpt.stem.split("-")[1])
        remaining = spec.train.steps - 1 - step
        CONSOLE.print(f"{escape(scene)}: resuming training from {escape(ckpt.name)} ({remaining} of {spec.train.steps} steps left)")
        config.load_dir = ckpt_dir
        config.max_num_iterations = remaining
    if ckpt is None or config.max_num_iterations > 0:
        train(config)
    ckpt = latest_checkpoint(ckpt_dir)
    if ckpt is None:
        raise RuntimeError(f"{scene}: training ended without a checkpoint in {ckpt_dir}")
    # Paths relative to the run folder, so a copied or moved benchmark folder still finds them.
    done = {"train_hash": train_hash(spec, scene), "config": "config.yml",
            "checkpoint": ckpt.relative_to(base).as_posix(), "checkpoint_stamp": file_stamp(ckpt),
            "steps": spec.train.steps, "train_s": time.perf_counter() - t0}
    write_json(base / "train_done.json", done)
    return {**done, "config": str(base / "config.yml"), "checkpoint": str(ckpt)}
