"""Object-centric views of every proposal, end to end: reference views, interpolated novel views, prompts.

The stages, all batched over proposals or views:
1. visibility scores [M, C] of every proposal in every dataset camera, and the top-k views (frame order);
2. the geometric median of every proposal with at least one view;
3. N_interp novel poses between consecutive top-k views, aimed at the median (up from the reference pose);
4. pixel masks (reference: depth-validated projected points; interpolated: occlusion-aware, from renders) and the
   hard visual prompts of every view.

Plain tensor code: rendering comes in as a callable (the model's ``render_poses``), images through a loader, so
this module runs on CPU and GPU alike and is tested without nerfstudio.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Tuple

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.console import progress_bar
from nvsmask3d.nvs.cameras import InterpolatedPoses, geometric_median, interpolate_poses_batched, project_points
from nvsmask3d.nvs.prompts import PromptBatch, PromptConfig, build_prompts, interpolated_view_masks, object_pixel_masks
from nvsmask3d.nvs.visibility import TopKViews, VisibilityConfig, top_k_views, visibility_scores, visible_points

#: ``render(c2w [c, 3, 4], K [c, 3, 3], W, H, point_mask [N] bool or None) -> {"rgb" [c, H, W, 3],
#: "depth" [c, H, W, 1] (0 where empty), "alpha" [c, H, W, 1]}``: the model's ``render_poses``.
RenderFn = Callable[[Tensor, Tensor, int, int, Optional[Tensor]], Dict[str, Tensor]]
#: ``load_image(camera index) -> [H, W, 3]`` uint8 or float 0..1: the dataset image of a camera.
ImageLoader = Callable[[int], Tensor]


@dataclass
class ViewsConfig:
    """How the views of every proposal are chosen, synthesised and turned into prompts (paper defaults)."""

    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    """Visibility score, depth tolerance and top-k (Replica defaults; see VisibilityConfig.for_dataset)."""
    n_interp: int = 1
    """Novel views interpolated between each pair of consecutive top-k views (the paper's best: 1)."""
    prompts: PromptConfig = field(default_factory=lambda: PromptConfig(kind="segmented-gaussian"))
    """Hard visual prompts (the paper's best on interpolated views: segmented Gaussians)."""
    render_chunk: int = 16
    """Poses rendered per call (bounds the renderer's memory)."""

    def __post_init__(self) -> None:
        if self.n_interp < 0:
            raise ValueError(f"ViewsConfig.n_interp must be >= 0, got {self.n_interp}")
        if self.render_chunk < 1:
            raise ValueError(f"ViewsConfig.render_chunk must be >= 1, got {self.render_chunk}")


@dataclass
class SceneCameras:
    """A scene's points and dataset cameras, as the view stages need them."""

    points: Float[Tensor, "n 3"]
    """The scene's points (Gaussian i = point i = column i of every mask)."""
    c2w: Float[Tensor, "c 3 4"]
    """Dataset camera-to-world poses (OpenGL axes)."""
    K: Float[Tensor, "c 3 3"]
    """Intrinsics at image_size."""
    image_size: Tuple[int, int]
    """(W, H) of the dataset images (all cameras share it)."""
    depth: Float[Tensor, "c hd wd"]
    """Depth per camera in metres, 0 = invalid (sensor depth read once, or rendered)."""
    frame_indices: Optional[Int[Tensor, " c"]] = None
    """Dataset frame number of every camera (time order for the top-k); None: camera order."""

    def __post_init__(self) -> None:
        C = self.c2w.shape[0]
        assert self.points.ndim == 2 and self.points.shape[1] == 3, tuple(self.points.shape)
        assert self.c2w.shape == (C, 3, 4), tuple(self.c2w.shape)
        assert self.K.shape == (C, 3, 3), tuple(self.K.shape)
        assert self.depth.ndim == 3 and self.depth.shape[0] == C, tuple(self.depth.shape)


@dataclass
class ObjectViews:
    """The chosen and synthesised cameras of every proposal (no pixels yet)."""

    scores: Int[Tensor, "m c"]
    """Visibility score of every proposal in every dataset camera."""
    top_k: TopKViews
    """Reference views per proposal ([M, k] camera indices, valid flags), frame order."""
    medians: Float[Tensor, "m 3"]
    """Geometric median of every proposal (NaN for proposals without a view)."""
    interpolated: InterpolatedPoses
    """Novel poses, flat over proposals (``interpolated.instance`` says whose)."""
    interpolated_K: Float[Tensor, "p 3 3"]
    """Intrinsics of every novel pose: those of its segment's start view."""

    @property
    def has_views(self) -> Bool[Tensor, " m"]:
        """Proposals with at least one reference view (the others cannot be labelled)."""
        return self.top_k.valid.any(dim=1)


def select_views(scene: SceneCameras, masks: Bool[Tensor, "m n"], config: ViewsConfig) -> ObjectViews:
    """Stages 1–3: visibility scores, top-k, medians and interpolated poses for all proposals at once."""
    vis = config.visibility
    scores = visibility_scores(
        scene.points, masks, scene.c2w, scene.K, scene.image_size, scene.depth, vis.delta, vis.max_elements
    )
    top = top_k_views(scores, vis.top_k, scene.frame_indices)
    has = top.valid.any(dim=1)
    medians = torch.full((masks.shape[0], 3), float("nan"), dtype=scene.points.dtype, device=scene.points.device)
    if bool(has.any()):
        medians[has] = geometric_median(scene.points, masks[has].to(scene.points.device))
    views = top.views.clamp_min(0)  # −1 (no view) → 0, masked out by `valid` below
    ref_c2w = scene.c2w[views]  # [M, k, 3, 4]
    safe_medians = torch.where(has[:, None], medians, torch.zeros_like(medians))
    interp = interpolate_poses_batched(ref_c2w, top.valid, safe_medians, config.n_interp)
    interp_K = scene.K[views[interp.instance, interp.ref_index]] if interp.poses.shape[0] else scene.K[:0]
    return ObjectViews(scores, top, medians, interp, interp_K)


def _render_chunked(
    render: RenderFn, c2w: Tensor, K: Tensor, W: int, H: int, mask: Optional[Tensor], chunk: int
) -> Dict[str, Tensor]:
    parts = [render(c2w[i : i + chunk], K[i : i + chunk], W, H, mask) for i in range(0, c2w.shape[0], chunk)]
    return {key: torch.cat([p[key] for p in parts]) for key in ("rgb", "depth", "alpha")}


def _as_float_image(image: Tensor) -> Tensor:
    return image.float() / 255.0 if image.dtype == torch.uint8 else image.float()


def build_view_prompts(
    scene: SceneCameras,
    masks: Bool[Tensor, "m n"],
    views: ObjectViews,
    render: Optional[RenderFn],
    load_image: ImageLoader,
    config: ViewsConfig,
    progress: bool = True,
    refiner=None,
) -> PromptBatch:
    """Stage 4: the prompt images of every proposal's reference and interpolated views.

    ``PromptBatch.camera`` indexes the dataset cameras for reference views and ``views.interpolated.poses`` for
    interpolated views (``is_interpolated`` says which). Proposals without views contribute nothing; views whose
    mask is too small are dropped and listed in the batch.

    Args:
        scene: points, cameras and depth.
        masks: [M, N] bool proposals.
        views: :func:`select_views` of the same proposals.
        render: the model's ``render_poses`` (needed when there are interpolated views).
        load_image: the dataset image of a camera (called once per needed camera).
        config: views settings.
        progress: show a progress bar over proposals.
        refiner: optional SAM refiner (``nvsmask3d.nvs.sam.SamRefiner``): reference-view masks become SAM's mask
            prompted from the projected 3D mask (the projected mask is kept where SAM returns nothing).
    """
    W, H = int(scene.image_size[0]), int(scene.image_size[1])
    pcfg = config.prompts
    dev = scene.points.device
    interp = views.interpolated
    if interp.poses.shape[0] > 0 and render is None:
        raise ValueError("interpolated views need a renderer (the trained model's render_poses)")
    image_cache: Dict[int, Tensor] = {}

    def image(c: int) -> Tensor:
        if c not in image_cache:
            img = load_image(c)
            if tuple(img.shape) != (H, W, 3):
                raise ValueError(f"camera {c}: image of shape {tuple(img.shape)}, expected {(H, W, 3)}")
            image_cache[c] = img
        return image_cache[c]

    batches: List[PromptBatch] = []
    todo = torch.nonzero(views.has_views).flatten().tolist()

    with progress_bar("views and prompts", disable=not progress) as bar:
        task = bar.add_task("prompts", total=len(todo))
        for m in todo:
            point_mask = masks[m].to(dev)
            pts = scene.points[point_mask]
            ref = views.top_k.views[m][views.top_k.valid[m]]  # [k_m] dataset cameras
            # Reference views: the dataset image; the mask of the projected depth-validated points.
            visible = visible_points(
                pts, scene.c2w[ref], scene.K[ref], scene.image_size, scene.depth[ref], config.visibility.delta,
                max_elements=config.visibility.max_elements,
            )
            uv, _ = project_points(pts, scene.c2w[ref], scene.K[ref])
            ref_masks = object_pixel_masks(uv, visible, H, W)
            ref_images = torch.stack([_as_float_image(image(int(c))) for c in ref.tolist()]).to(dev)
            if refiner is not None:
                sam_masks, _ = refiner.refine(ref_images, ref_masks)
                sam_masks = sam_masks.to(dev)
                found = sam_masks.flatten(1).any(dim=1)
                ref_masks = torch.where(found[:, None, None], sam_masks, ref_masks)
            images, pix_masks = [ref_images], [ref_masks]
            obj_images, obj_masks = [ref_images], [ref_masks]
            is_interp = [torch.zeros(len(ref), dtype=torch.bool, device=dev)]
            cameras = [ref.to(dev)]
            rows = torch.nonzero(interp.instance == m).flatten()
            if rows.numel() > 0:
                c2w_i, K_i = interp.poses[rows], views.interpolated_K[rows]
                full = _render_chunked(render, c2w_i, K_i, W, H, None, config.render_chunk)
                obj = _render_chunked(render, c2w_i, K_i, W, H, point_mask, config.render_chunk)
                extra = {}
                if pcfg.occlusion == "points":
                    extra["uv"], extra["z"] = project_points(pts, c2w_i, K_i)
                int_masks = interpolated_view_masks(
                    pcfg,
                    scene_depth=full["depth"],
                    scene_alpha=full["alpha"],
                    object_alpha=obj["alpha"],
                    object_depth=obj["depth"],
                    **extra,
                )
                images.append(full["rgb"].to(dev))
                pix_masks.append(int_masks.to(dev))
                obj_images.append(obj["rgb"].to(dev))
                obj_masks.append((obj["alpha"][..., 0] > pcfg.alpha_threshold).to(dev))
                is_interp.append(torch.ones(rows.numel(), dtype=torch.bool, device=dev))
                cameras.append(rows.to(dev))
            n_views = sum(int(c.numel()) for c in cameras)
            batches.append(
                build_prompts(
                    torch.cat(images),
                    torch.cat(pix_masks),
                    torch.cat(is_interp),
                    torch.full((n_views,), m, dtype=torch.long, device=dev),
                    torch.cat(cameras),
                    pcfg,
                    object_images=torch.cat(obj_images),
                    object_masks=torch.cat(obj_masks),
                )
            )
            bar.advance(task)
    if not batches:
        return PromptBatch.empty(pcfg.clip_size, device=dev)
    return PromptBatch.cat(batches)
