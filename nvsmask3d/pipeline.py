"""The nvsmask3d pipeline: nerfstudio's VanillaPipeline, plus the instance AP in ``ns-eval``'s metrics
(docs/method.md#evaluation-protocol)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional, Type

import torch
from nerfstudio.pipelines.base_pipeline import VanillaPipeline, VanillaPipelineConfig

from nvsmask3d.console import CONSOLE, UserInputError, print_warning
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.labelling import evaluate_scene, score_results
from nvsmask3d.features.clip import build_encoder
from nvsmask3d.features.encoder import EncoderProtocol
from nvsmask3d.scene import trained_scene_from_pipeline
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.viewer.control import NVSMask3DViewerControl


@dataclass
class NVSMask3DPipelineConfig(VanillaPipelineConfig):
    """Pipeline of the nvsmask3d method (datamanager + anchored-Gaussian model)."""

    _target: Type = field(default_factory=lambda: NVSMask3DPipeline)
    report_ap: bool = True
    """``ns-eval`` also labels the proposals (paper defaults) and reports AP / AP50 / AP25 when the scene has ground
    truth and the CLIP weights can be loaded (never during training)."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """CLIP of the AP report and of the viewer panel's labels and queries (``--pipeline.clip.checkpoint`` for local
    weights on offline machines)."""


class NVSMask3DPipeline(VanillaPipeline):
    """VanillaPipeline; it passes the dataparser's points to the model as seed points (Gaussian i = point i).

    ``viewer_control`` puts the nvsmask3d panel (instance cameras, prompts, text queries) into nerfstudio's viewer;
    it does nothing until a viewer starts.
    """

    config: NVSMask3DPipelineConfig

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.viewer_control = NVSMask3DViewerControl()

    def get_average_eval_image_metrics(self, step: Optional[int] = None, output_path=None, get_std: bool = False):
        metrics = super().get_average_eval_image_metrics(step=step, output_path=output_path, get_std=get_std)
        # The trainer passes its step; ns-eval does not. Labelling with CLIP is an evaluation-time report only.
        if step is None and self.config.report_ap:
            metrics.update(self.instance_ap_metrics())
        return metrics

    def instance_ap_metrics(self, encoder: Optional[EncoderProtocol] = None) -> Dict[str, float]:
        """AP / AP50 / AP25 of this scene's proposals labelled with the paper's defaults ({} when not possible).
        One scene: the scene mean (the paper's headline) and the pooled numbers are the same.

        ``encoder``: the encoder to label with; None: built from ``config.clip``."""
        trained = trained_scene_from_pipeline(self)
        if trained.metadata.gt_path is None:
            CONSOLE.print("No ground truth for this scene: instance AP not reported")
            return {}
        try:
            encoder = build_encoder(encoder or self.config.clip)
        except UserInputError as err:
            print_warning(f"Instance AP not reported: {err}")
            return {}
        classes = get_class_list(trained.metadata.defaults.class_list)
        with torch.no_grad():
            result = evaluate_scene(trained, encoder, EvalConfig(), classes)
        scores = score_results([result], classes)
        return {"instance_AP": scores["AP"], "instance_AP50": scores["AP50"], "instance_AP25": scores["AP25"]}
