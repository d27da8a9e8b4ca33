"""The nvsmask3d pipeline: nerfstudio's VanillaPipeline, plus the instance AP in ``ns-eval``'s metrics."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Type

from nerfstudio.pipelines.base_pipeline import VanillaPipeline, VanillaPipelineConfig

from nvsmask3d.console import CONSOLE


@dataclass
class NVSMask3DPipelineConfig(VanillaPipelineConfig):
    """Pipeline of the nvsmask3d method (datamanager + anchored-Gaussian model)."""

    _target: Type = field(default_factory=lambda: NVSMask3DPipeline)
    report_ap: bool = True
    """``ns-eval`` also labels the proposals (paper defaults) and reports AP / AP50 / AP25 when the scene has ground
    truth and the CLIP weights can be loaded (never during training)."""
    clip_model: str = "ViT-L-14-336"
    """open_clip model of the AP report."""
    clip_pretrained: Optional[str] = "openai"
    """open_clip pretrained tag of the AP report."""
    clip_checkpoint: Optional[Path] = None
    """Local CLIP weights for the AP report (offline machines)."""


class NVSMask3DPipeline(VanillaPipeline):
    """VanillaPipeline; it passes the dataparser's points to the model as seed points (Gaussian i = point i).

    ``viewer_control`` puts the nvsmask3d panel (instance cameras, prompts, text queries) into nerfstudio's viewer;
    it does nothing until a viewer starts.
    """

    config: NVSMask3DPipelineConfig

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        from nvsmask3d.viewer.control import NVSMask3DViewerControl

        self.viewer_control = NVSMask3DViewerControl()

    def get_average_eval_image_metrics(self, step: Optional[int] = None, output_path=None, get_std: bool = False):
        metrics = super().get_average_eval_image_metrics(step=step, output_path=output_path, get_std=get_std)
        # The trainer passes its step; ns-eval does not. Labelling with CLIP is an evaluation-time report only.
        if step is None and self.config.report_ap:
            metrics.update(self.instance_ap_metrics())
        return metrics

    def instance_ap_metrics(self, encoder=None) -> dict:
        """AP / AP50 / AP25 of this scene's proposals labelled with the paper's defaults ({} when not possible)."""
        import torch

        from nvsmask3d.console import UserInputError
        from nvsmask3d.eval.classes import get_class_list
        from nvsmask3d.eval.labelling import EvalConfig, evaluate_scene, score_results
        from nvsmask3d.scene import trained_scene_from_pipeline

        trained = trained_scene_from_pipeline(self)
        if not trained.metadata.get("gt_path"):
            CONSOLE.print("No ground truth for this scene: instance AP not reported")
            return {}
        if encoder is None:
            from nvsmask3d.features.clip import ClipConfig, ClipEncoder

            try:
                encoder = ClipEncoder(
                    ClipConfig(
                        model=self.config.clip_model,
                        pretrained=self.config.clip_pretrained,
                        checkpoint=self.config.clip_checkpoint,
                    )
                )
            except UserInputError as err:
                CONSOLE.print(f"[yellow]Instance AP not reported: {err}")
                return {}
        classes = get_class_list(trained.dataset)
        with torch.no_grad():
            result = evaluate_scene(trained, encoder, EvalConfig(), classes)
        scores = score_results([result], classes)
        return {"instance_AP": scores["AP"], "instance_AP50": scores["AP50"], "instance_AP25": scores["AP25"]}
