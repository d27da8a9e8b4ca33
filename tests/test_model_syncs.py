"""A training step on CUDA does not wait for the GPU, except inside gsplat (skipped without CUDA).

What remains, both in gsplat 1.4.0's ``rasterization`` and both unavoidable from outside it:
- ``isect_tiles`` reads the number of tile intersections back (``n_isects``, gsplat/cuda/csrc/isect_tiles.cu) to
  size its buffers;
- the SH colours' view directions come from ``torch.inverse(viewmats)`` (gsplat/rendering.py), whose error check
  reads the LAPACK info back.
Everything else (the camera's K, view matrix and size, the loss, the scale regularisation's zero, the metrics, the
optimiser step) is queued without a wait; the writer's reads happen only on logged steps (every 100), outside
``train_iteration``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from nvsmask3d.testing.cuda_syncs import cuda_syncs

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (gsplat's rasterizer)"),
]

#: at most this many waits per step, all inside gsplat (see the module docstring)
GSPLAT_SYNCS = 2


def _syncs(fn) -> list:
    """(file, line) of every synchronising CUDA operation torch reports while fn runs."""
    return cuda_syncs(fn)


def test_training_step_waits_only_inside_gsplat(tiny_demo_root: Path, tmp_path: Path) -> None:
    import gsplat
    from nerfstudio.engine.callbacks import TrainingCallbackLocation

    from nvsmask3d.train_run import build_trainer_config

    config = build_trainer_config(tiny_demo_root, "demo", tmp_path / "runs", 1000, rasterizer="gsplat",
                                  device_type="cuda", timestamp="t")
    config.save_config()
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    model = trainer.pipeline.model
    assert model.config.tile_size == 8 and model.config.use_scale_regularization

    def step(s: int) -> None:
        trainer.pipeline.train()
        for cb in trainer.callbacks:
            cb.run_callback_at_location(s, location=TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)
        trainer.train_iteration(s)

    # Warm-up: every training camera once (its K, size and view matrix are read then, once), the loss compiled.
    n_train = len(trainer.pipeline.datamanager.train_dataset)
    for s in range(n_train + 5):
        step(s)
    gsplat_dir = os.path.dirname(gsplat.__file__) + os.sep
    first = (n_train + 15) // 10 * 10  # a step with scale regularisation (step % 10 == 0), then ones without
    for s in range(first, first + 3):
        found = _syncs(lambda s=s: step(s))
        ours = [f for f in found if not f[0].startswith(gsplat_dir)]
        assert not ours, (s, found)
        assert len(found) <= GSPLAT_SYNCS, (s, found)
    # The losses are those splatfacto returns.
    _, loss_dict, _ = trainer.train_iteration(first + 3)
    assert set(loss_dict) == {"main_loss", "scale_reg"}
    assert not model.image_loss.failed  # the compiled loss ran
