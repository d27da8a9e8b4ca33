"""Training nvsmask3d in-process (what ``ns-train nvsmask3d`` does), for the demo, the benchmark and the tests.

nerfstudio's trainer (and the method config, which imports it) is imported when a function here is called, not
with the module: the ``nvsmask3d`` command imports this module through its subcommands, and ``nvsmask3d --help``
must not pay for nerfstudio.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Literal, Optional

import numpy as np
import torch
from rich.markup import escape

from nvsmask3d.console import CONSOLE

if TYPE_CHECKING:
    from nerfstudio.data.dataparsers.base_dataparser import DataParserConfig
    from nerfstudio.engine.trainer import Trainer, TrainerConfig


def build_trainer_config(
    data_root: Path,
    sequence: str,
    output_dir: Path,
    steps: int,
    rasterizer: Literal["auto", "gsplat", "torch"] = "auto",
    device_type: Optional[Literal["cpu", "cuda"]] = None,
    eval_interval: int = 0,
    experiment_name: Optional[str] = None,
    timestamp: Optional[str] = None,
    dataparser: Optional[DataParserConfig] = None,
    full_resolution: bool = True,
) -> TrainerConfig:
    """The ``nvsmask3d`` TrainerConfig pointed at a scene, with short-run settings: ``dataparser`` (a dataset
    profile's, see :mod:`nvsmask3d.datasets`) or the method's default one (Replica), given ``data_root`` and
    ``sequence``.

    No viewer, one checkpoint at the end; ``full_resolution``: training at full resolution from step 0 (no
    coarse-to-fine: short runs would never reach full resolution), else the method's schedule.
    """
    from nvsmask3d.method_configs import make_trainer_config

    config = make_trainer_config(max_num_iterations=steps)
    if device_type is None:
        device_type = "cuda" if torch.cuda.is_available() else "cpu"
    config.machine.device_type = device_type
    config.vis = "tensorboard"
    config.output_dir = Path(output_dir)
    config.experiment_name = experiment_name or sequence
    if timestamp is not None:
        config.timestamp = timestamp
    config.steps_per_save = steps
    config.save_only_latest_checkpoint = True
    config.steps_per_eval_image = steps + 1
    config.steps_per_eval_all_images = steps + 1
    if dataparser is not None:
        config.pipeline.datamanager.dataparser = dataparser
    dataparser = config.pipeline.datamanager.dataparser
    dataparser.data = Path(data_root)
    dataparser.sequence = sequence
    dataparser.eval_interval = eval_interval
    model = config.pipeline.model
    model.rasterizer = rasterizer
    if full_resolution:
        model.num_downscales = 0
    return config


def train(config: TrainerConfig, on_step: Optional[Callable[[int], None]] = None) -> Trainer:
    """Run nerfstudio's Trainer for ``config`` in this process and return it (its pipeline holds the model).

    ``on_step``: called with the step after every training iteration (a progress display), through nerfstudio's
    training callbacks."""
    seed = config.machine.seed
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    if config.timestamp in ("", "{timestamp}"):
        config.set_timestamp()
    config.save_config()
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    if on_step is not None:
        from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackLocation

        trainer.callbacks.append(TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], on_step))
    trainer.train()
    CONSOLE.log(f"Checkpoint written under {escape(str(trainer.checkpoint_dir))}")
    return trainer
