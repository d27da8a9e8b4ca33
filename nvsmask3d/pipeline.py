"""The nvsmask3d pipeline: nerfstudio's VanillaPipeline, named so that checkpoints keep a stable class path."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Type

from nerfstudio.pipelines.base_pipeline import VanillaPipeline, VanillaPipelineConfig


@dataclass
class NVSMask3DPipelineConfig(VanillaPipelineConfig):
    """Pipeline of the nvsmask3d method (datamanager + anchored-Gaussian model)."""

    _target: Type = field(default_factory=lambda: NVSMask3DPipeline)


class NVSMask3DPipeline(VanillaPipeline):
    """VanillaPipeline; it passes the dataparser's points to the model as seed points (Gaussian i = point i)."""

    config: NVSMask3DPipelineConfig
