"""A trained nvsmask3d scene, loaded from its ``config.yml`` for the evaluation-side commands."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError


@dataclass
class TrainedScene:
    """What the view, prompt and labelling stages need from a trained scene."""

    pipeline: object
    """The nerfstudio pipeline (its model is the NVSMask3DModel)."""
    model: object
    """The trained NVSMask3DModel."""
    scene: "object"
    """nvsmask3d.nvs.views.SceneCameras of the training cameras."""
    image_filenames: List[Path]
    """Dataset image of every training camera."""
    metadata: dict
    """The dataparser's metadata (proposals_path, gt_path, depth, ...)."""
    dataset: str
    """'replica' or 'scannetpp' (selects the paper's defaults)."""
    name: str
    """Scene name."""
    cache_dir: Optional[Path]
    """Where prompt features are cached (beside the run's config.yml); None: no caching."""
    checkpoint_dir: Optional[Path] = None
    """The run's checkpoints (part of the cache key)."""

    def load_image(self, camera: int) -> Tensor:
        """[H, W, 3] uint8 dataset image of a training camera."""
        from PIL import Image

        with Image.open(self.image_filenames[camera]) as im:
            return torch.from_numpy(np.array(im.convert("RGB")))

    def render(
        self, c2w: Tensor, K: Tensor, width: int, height: int, point_mask: Optional[Tensor], depth_only: bool = False
    ) -> dict:
        """The model's render_poses (the views stage's RenderFn)."""
        return self.model.render_poses(c2w, K, width, height, point_mask, depth_only=depth_only)


def load_trained_scene(config_path: Path, depth_source: Optional[str] = None) -> TrainedScene:
    """Load a trained nvsmask3d run (``config.yml``) with nerfstudio's ``eval_setup`` and gather its cameras.

    Args:
        config_path: the run's config.yml.
        depth_source: 'sensor' or 'rendered'; None: sensor depth when the dataset has it, rendered otherwise.
    """
    from nerfstudio.utils.eval_utils import eval_setup

    from nvsmask3d.model import NVSMask3DModel

    config_path = Path(config_path)
    if not config_path.is_file():
        raise UserInputError(f"{config_path}: not found (expected a run's config.yml, written by ns-train nvsmask3d)")
    _, pipeline, checkpoint, _ = eval_setup(config_path, test_mode="inference")
    if not isinstance(pipeline.model, NVSMask3DModel):
        raise UserInputError(f"{config_path}: not an nvsmask3d run (model {type(pipeline.model).__name__})")
    return trained_scene_from_pipeline(
        pipeline, config_path.parent / "nvsmask3d_cache", Path(checkpoint).parent, depth_source,
        fallback_name=config_path.parent.parent.parent.name,
    )


def trained_scene_from_pipeline(
    pipeline,
    cache_dir: Optional[Path] = None,
    checkpoint_dir: Optional[Path] = None,
    depth_source: Optional[str] = None,
    fallback_name: str = "scene",
) -> TrainedScene:
    """A :class:`TrainedScene` of a loaded nvsmask3d pipeline (its training cameras, points and depth)."""
    from nvsmask3d.nvs.views import SceneCameras
    from nvsmask3d.nvs.visibility import VisibilityConfig, render_depth_maps, sensor_depth_from_metadata

    model = pipeline.model
    model.eval()
    outputs = pipeline.datamanager.train_dataparser_outputs
    meta = dict(outputs.metadata)
    cams = outputs.cameras
    if not (bool((cams.width == cams.width[0]).all()) and bool((cams.height == cams.height[0]).all())):
        raise UserInputError("the training cameras have different image sizes (not supported)")
    W, H = int(cams.width[0]), int(cams.height[0])
    device = model.device
    c2w = cams.camera_to_worlds.float().to(device)
    K = cams.get_intrinsics_matrices().float().to(device)
    if depth_source is None:
        depth_source = "sensor" if meta.get("depth_filenames") else "rendered"
    if depth_source == "sensor":
        depth = sensor_depth_from_metadata(meta, num_cameras=len(cams))
    else:
        CONSOLE.print("Depth: rendered from the trained Gaussians")

        def render_depth(c2w_chunk: Tensor, K_chunk: Tensor, w: int, h: int) -> Tensor:
            return model.render_poses(c2w_chunk, K_chunk, w, h)["depth"][..., 0]

        depth = render_depth_maps(render_depth, c2w, K, (W, H), chunk=VisibilityConfig().render_chunk)
    frame_indices = meta.get("frame_indices")
    scene = SceneCameras(
        points=model.means.detach().float(),
        c2w=c2w,
        K=K,
        image_size=(W, H),
        depth=depth,
        frame_indices=None if frame_indices is None else torch.as_tensor(frame_indices),
    )
    dataparser = type(pipeline.config.datamanager.dataparser).__name__.lower()
    dataset = "scannetpp" if "scannetpp" in dataparser else "replica"
    name = str(meta.get("scene_name") or fallback_name)
    return TrainedScene(
        pipeline, model, scene, list(outputs.image_filenames), meta, dataset, name, cache_dir, checkpoint_dir
    )


def load_scene_proposals(trained: TrainedScene, source: str = "file", path: Optional[Path] = None):
    """The scene's proposals: 'file' (the dataset's proposals file, or ``path``) or 'gt' (oracle proposals)."""
    from nvsmask3d.data.proposals import load_proposals, proposals_from_ground_truth

    n = trained.scene.points.shape[0]
    if source == "gt":
        gt_path = trained.metadata.get("gt_path")
        if not gt_path:
            raise UserInputError(f"scene {trained.name}: --proposals gt needs ground truth, and the dataset has none")
        from nvsmask3d.data.benchmark_io import read_ids

        return proposals_from_ground_truth(read_ids(gt_path))
    path = path or trained.metadata.get("proposals_path")
    if not path:
        raise UserInputError(f"scene {trained.name}: no proposals file found; pass --proposals-path")
    return load_proposals(Path(path), n)
