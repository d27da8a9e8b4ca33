"""The ``nvsmask3d`` method for ``ns-train`` (entry point ``nerfstudio.method_configs``).

Keep this module light: every ``ns-*`` command imports it. Class paths and ``method_name`` are part of every saved
``config.yml``; renaming them breaks loading old checkpoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
from nerfstudio.configs.base_config import LoggingConfig, ViewerConfig
from nerfstudio.data.datamanagers.full_images_datamanager import FullImageDatamanagerConfig
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.plugins.types import MethodSpecification

from nvsmask3d.console import install_user_error_hook
from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig
from nvsmask3d.model import NVSMask3DModelConfig
from nvsmask3d.pipeline import NVSMask3DPipelineConfig
from nvsmask3d.quiet import quiet_known_warnings
from nvsmask3d.trainer import NVSMask3DTrainerConfig


@dataclass
class GaussianAdamOptimizerConfig(AdamOptimizerConfig):
    """Adam for the Gaussian parameters: PyTorch's fused kernel on CUDA (one pass over parameters, gradients and
    both moments per step, instead of a dozen elementwise passes over the ~56 M values of a 1M-Gaussian scene),
    the foreach implementation elsewhere. The same update rule and state layout as ``torch.optim.Adam``."""

    fused: Optional[bool] = None
    """Use the fused kernel; None: when every parameter is on CUDA."""

    def setup(self, params) -> torch.optim.Optimizer:
        kwargs = vars(self).copy()
        for key in ("_target", "max_norm", "fused"):
            kwargs.pop(key)
        params = list(params)
        fused = self.fused
        if fused is None:
            fused = bool(params) and all(p.is_cuda for p in params)
        return torch.optim.Adam(params, fused=True if fused else None, **kwargs)


def _adam(lr: float) -> dict:
    return {"optimizer": GaussianAdamOptimizerConfig(lr=lr, eps=1e-15), "scheduler": None}


def make_trainer_config(max_num_iterations: int = 10000) -> NVSMask3DTrainerConfig:
    """The nvsmask3d trainer config: splatfacto's optimisers minus the frozen means, 10k steps as in the paper;
    the nvsmask3d Trainer (no silent overwrite of a run's checkpoints, atomic saves, Ctrl-C in one line)."""
    return NVSMask3DTrainerConfig(
        method_name="nvsmask3d",
        steps_per_eval_image=100,
        steps_per_eval_batch=0,
        steps_per_save=2000,
        steps_per_eval_all_images=1000,
        max_num_iterations=max_num_iterations,
        mixed_precision=False,
        # the writer reads the losses and metrics back from the GPU (a wait) on each logged step: every 100 steps
        logging=LoggingConfig(steps_per_log=100),
        pipeline=NVSMask3DPipelineConfig(
            datamanager=FullImageDatamanagerConfig(dataparser=ReplicaDataParserConfig(), cache_images_type="uint8"),
            model=NVSMask3DModelConfig(),
        ),
        optimizers={
            # No "means" group: the means are frozen (Gaussian i = point i).
            "features_dc": _adam(0.0025),
            "features_rest": _adam(0.0025 / 20),
            "opacities": _adam(0.05),
            "scales": _adam(0.005),
            "quats": _adam(0.001),
            # Present for splatfacto compatibility; the camera optimizer is off so this group is empty.
            "camera_opt": {
                "optimizer": AdamOptimizerConfig(lr=1e-4, eps=1e-15),
                "scheduler": ExponentialDecaySchedulerConfig(
                    lr_final=5e-7, max_steps=30000, warmup_steps=1000, lr_pre_warmup=0
                ),
            },
        },
        # quit once trained (a headless ns-train returns); --viewer.quit-on-train-completion False waits as nerfstudio
        viewer=ViewerConfig(num_rays_per_chunk=1 << 15, quit_on_train_completion=True),
        vis="viewer",
    )


nvsmask3d_method = MethodSpecification(
    config=make_trainer_config(),
    description="NVSMask3D: open-vocabulary 3D instance segmentation with hard visual prompts on anchored 3D Gaussians",
)

# `ns-train nvsmask3d ...` with a wrong path prints one line, not a traceback.
install_user_error_hook()

# ns-train loads this entry point before it builds nerfstudio's Trainer (which makes a torch.cuda.amp.GradScaler)
quiet_known_warnings()
