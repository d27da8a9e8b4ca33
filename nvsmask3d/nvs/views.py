"""Object-centric views of every proposal, end to end: reference views, interpolated novel views, prompts.

The stages, all batched over proposals or views:
1. visibility scores [M, C] of every proposal in every dataset camera, and the top-k views (frame order);
2. the geometric median of every proposal with at least one view;
3. N_interp novel poses between consecutive top-k views, aimed at the median (up from the reference pose);
4. pixel masks (reference: depth-validated projected points; interpolated: the object's silhouette in its
   object-only render or its projected 3D mask, the paper's protocol, or occlusion-aware masks with
   ``PromptConfig.drop_occluded_views``) and the hard visual prompts of every view (docs/method.md#prompts).

Plain tensor code: rendering comes in as a :class:`RenderFn` (the model's ``render_poses``), images through a
loader, so this module runs on CPU and GPU alike and is tested without nerfstudio. Cameras follow
docs/method.md#cameras, pixels docs/method.md#conventions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, Iterator, List, Optional, Protocol, Sequence, Tuple, Union

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from nvsmask3d.console import progress_bar
from nvsmask3d.data.depth import RawDepth
from nvsmask3d.data.proposal_index import ProposalMasks, as_index
from nvsmask3d.nvs.cameras import InterpolatedPoses, geometric_median, interpolate_poses_batched, project_points
from nvsmask3d.nvs.prompts import (
    PromptBatch,
    PromptConfig,
    interpolated_prompt_masks,
    object_pixel_masks,
    unit_float,
)
from nvsmask3d.nvs.view_set import ViewSet
from nvsmask3d.nvs.visibility import TopKViews, VisibilityConfig, top_k_views, visibility_scores, visible_points
from nvsmask3d.nvs.windows import WINDOW_ALIGN, object_windows, render_scene_windows  # noqa: F401 (re-exported)
from nvsmask3d.settings.run import RunSettings


class RenderFn(Protocol):
    """What the views stage renders with: the model's ``render_poses`` (and ``TrainedScene.render``)."""

    def __call__(
        self,
        c2w: Float[Tensor, "c 3 4"],
        K: Float[Tensor, "c 3 3"],
        width: int,
        height: int,
        point_mask: Optional[Bool[Tensor, " n"]] = None,
        /,
        *,
        depth_only: bool = False,
    ) -> Dict[str, Tensor]:
        """Render c poses of one size from the Gaussians selected by ``point_mask`` (all when None).

        Args:
            c2w: [c, 3, 4] camera-to-world poses (OpenGL axes, docs/method.md#cameras).
            K: [c, 3, 3] intrinsics at (width, height).
            width, height: image size in pixels.
            point_mask: [N] bool over the scene's points (Gaussian i = point i), or None for the whole scene.
            depth_only: leave out the colours (no "rgb" key); depth and alpha have the same values.

        Returns:
            "rgb" [c, H, W, 3] in 0..1 (unless depth_only), "depth" [c, H, W, 1] expected depth (0 where nothing
            was hit), "alpha" [c, H, W, 1].
        """
        ...

#: ``load_image(camera index) -> [H, W, 3]`` uint8 or float 0..1: the dataset image of a camera.
ImageLoader = Callable[[int], Tensor]


@dataclass
class ViewsConfig:
    """How the views of every proposal are chosen, synthesised and turned into prompts (paper defaults)."""

    visibility: VisibilityConfig
    """Visibility score, depth tolerance and top-k (a scene's own: :func:`views_config`)."""
    n_interp: int = 1
    """Novel views interpolated between each pair of consecutive top-k views (the paper's best: 1)."""
    prompts: PromptConfig = field(default_factory=lambda: PromptConfig(kind="segmented-gaussian"))
    """Hard visual prompts (the paper's best on interpolated views: segmented Gaussians)."""
    render_chunk: int = 16
    """Poses rendered per call (bounds the renderer's memory)."""
    batched: bool = True
    """Build the prompts of several proposals together (images decoded once in parallel and kept on the device,
    full-scene renders of several proposals per call, one crop pass per group). False: one proposal at a time,
    the straightforward path (same prompts; slower)."""
    group_views: int = 64
    """Batched path: at most this many interpolated views per group of proposals (bounds the memory of the
    group's renders: about 28 bytes per pixel per view for the object and scene renders, plus the prompt
    images)."""
    image_workers: int = 8
    """Batched path: threads decoding dataset images."""
    image_cache_bytes: int = 4 << 30
    """Batched path: the decoded images (uint8) stay on the device up to this size; beyond it they stay in host
    memory and each proposal's images are copied over when needed."""
    window_renders: bool = True
    """Segmented-Gaussian prompts with drop_occluded_views and the 'object-render' occlusion rule: render the full
    scene (depth only) just inside the window of each view's object pixels, the only pixels the occlusion test
    reads (objects cover a tenth of a view on the demo). False: full-frame scene renders (same masks; slower).
    Under the paper's protocol (drop_occluded_views off) segmented-Gaussian prompts make no full-scene render."""

    def __post_init__(self) -> None:
        if self.render_chunk < 1:
            raise ValueError(f"ViewsConfig.render_chunk must be >= 1, got {self.render_chunk}")
        if self.group_views < 1 or self.image_workers < 1:
            raise ValueError(
                f"ViewsConfig.group_views and image_workers must be >= 1, got {self.group_views}, {self.image_workers}"
            )


def views_config(settings: RunSettings, clip_size: int = 336) -> ViewsConfig:
    """The views and prompts of one scene's evaluation, from its resolved settings (``clip_size``: the side of the
    encoder's square input). The occlusion test's absolute tolerance (metres) is scaled to the scene's unit."""
    return ViewsConfig(
        visibility=VisibilityConfig(delta=settings.depth_threshold, top_k=settings.top_k, score=settings.view_score),
        n_interp=settings.n_interp,
        prompts=PromptConfig(
            kind=settings.prompt,
            multi_level=settings.multi_level,
            clip_size=clip_size,
            clip_input=settings.clip_input,
            drop_occluded_views=settings.drop_occluded_views,
            min_mask_pixels=settings.min_mask_pixels,
            occlusion_abs_tol=PromptConfig.occlusion_abs_tol * settings.unit_scale,
        ),
        batched=settings.batched,
        window_renders=settings.batched,
    )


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
    depth: Union[Float[Tensor, "c hd wd"], RawDepth]
    """Depth per camera in metres, 0 = invalid (sensor depth read once, or rendered), or the sensor depth as the
    files' 16-bit values (:class:`~nvsmask3d.data.depth.RawDepth`, half the memory), converted where it is read
    with bit-identical metres."""
    frame_indices: Optional[Int[Tensor, " c"]] = None
    """Dataset frame number of every camera (time order for the top-k); None: camera order."""
    depth_K: Optional[Float[Tensor, "c 3 3"]] = None
    """The depth camera at the depth resolution when the depth maps come from a camera of their own (ScanNet);
    None: K scaled to the depth resolution."""

    def __post_init__(self) -> None:
        C = self.c2w.shape[0]
        assert self.points.ndim == 2 and self.points.shape[1] == 3, tuple(self.points.shape)
        assert self.c2w.shape == (C, 3, 4), tuple(self.c2w.shape)
        assert self.K.shape == (C, 3, 3), tuple(self.K.shape)
        assert len(self.depth.shape) == 3 and self.depth.shape[0] == C, tuple(self.depth.shape)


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


def select_views(scene: SceneCameras, masks: ProposalMasks, config: ViewsConfig) -> ObjectViews:
    """Stages 1–3: visibility scores, top-k, medians and interpolated poses for all proposals at once.

    ``masks``: [M, N] bool, or the proposals' index lists (what the scene's proposals hold: no dense masks)."""
    vis = config.visibility
    index = as_index(masks).to(scene.points.device)
    scores = visibility_scores(  # 16-bit depth is converted chunk by chunk where it is read (the same metres)
        scene.points, index, scene.c2w, scene.K, scene.image_size, scene.depth, vis.delta, vis.max_elements,
        depth_K=scene.depth_K,
        progress=True,
        score=vis.score,
    )
    top = top_k_views(scores, vis.top_k, scene.frame_indices)
    has = top.valid.any(dim=1)
    medians = torch.full((index.num_proposals, 3), float("nan"), dtype=scene.points.dtype,
                         device=scene.points.device)
    if bool(has.any()):
        medians[has] = geometric_median(scene.points, index.subset(has))
    views = top.views.clamp_min(0)  # −1 (no view) → 0, masked out by `valid` below
    ref_c2w = scene.c2w[views]  # [M, k, 3, 4]
    safe_medians = torch.where(has[:, None], medians, torch.zeros_like(medians))
    interp = interpolate_poses_batched(ref_c2w, top.valid, safe_medians, config.n_interp)
    interp_K = scene.K[views[interp.instance, interp.ref_index]] if interp.poses.shape[0] else scene.K[:0]
    return ObjectViews(scores, top, medians, interp, interp_K)


def _render_chunked(
    render: RenderFn, c2w: Tensor, K: Tensor, W: int, H: int, mask: Optional[Tensor], chunk: int,
    keys: Tuple[str, ...] = ("rgb", "depth", "alpha"),
) -> Dict[str, Tensor]:
    """``render`` over ``chunk`` poses at a time, the ``keys`` concatenated (depth_only when "rgb" is not asked)."""
    extra = {} if "rgb" in keys else {"depth_only": True}  # colour renders call with the protocol's default
    parts = [render(c2w[i : i + chunk], K[i : i + chunk], W, H, mask, **extra) for i in range(0, c2w.shape[0], chunk)]
    return {key: torch.cat([p[key] for p in parts]) for key in keys}


def _depth_maps(depth: Union[Tensor, RawDepth], cams: Tensor) -> Tensor:
    """Float metres of cameras ``cams``' depth maps (16-bit depth converted for these maps only)."""
    cams = cams.to(depth.device)
    return depth.metres(cams) if isinstance(depth, RawDepth) else depth[cams]


def _as_float_image(image: Tensor) -> Tensor:
    return unit_float(image) if image.dtype == torch.uint8 else image.float()


class _Stages:
    """The per-proposal pieces of stage 4, shared by the straightforward and the batched path."""

    def __init__(self, scene: SceneCameras, masks: Tensor, views: ObjectViews, render: Optional[RenderFn],
                 config: ViewsConfig, refiner, image: Callable[[Tensor], Tensor], depth: Tensor) -> None:
        self.scene, self.masks, self.views, self.render, self.config = scene, masks, views, render, config
        self.refiner, self.image, self.depth = refiner, image, depth
        self.dev = scene.points.device
        self.W, self.H = int(scene.image_size[0]), int(scene.image_size[1])

    def reference_masks(self, m: int, pts: Optional[Tensor] = None, ref: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """(dataset cameras [k_m] on the device, pixel masks [k_m, H, W] of the projected depth-validated points)
        of proposal m's reference views; ``pts`` (its points) and ``ref`` (its top-k cameras) when known."""
        scene, cfg = self.scene, self.config
        if pts is None:
            pts = scene.points[self.masks[m].to(self.dev)]
        if ref is None:
            ref = self.views.top_k.views[m][self.views.top_k.valid[m]]  # [k_m] dataset cameras
        ref = ref.to(scene.c2w.device)
        visible = visible_points(
            pts, scene.c2w[ref], scene.K[ref], scene.image_size, _depth_maps(self.depth, ref),
            cfg.visibility.delta, max_elements=cfg.visibility.max_elements,
            depth_K=None if scene.depth_K is None else scene.depth_K[ref],
        )
        uv, _ = project_points(pts, scene.c2w[ref], scene.K[ref])
        return ref, object_pixel_masks(uv, visible, self.H, self.W)

    def refined(self, images: Tensor, ref_masks: Tensor) -> Tensor:
        """The reference masks refined by SAM (the projected mask kept where SAM returns nothing)."""
        sam_masks, _ = self.refiner.refine(images, ref_masks)
        sam_masks = sam_masks.to(self.dev)
        found = sam_masks.flatten(1).any(dim=1)
        return torch.where(found[:, None, None], sam_masks, ref_masks)

    def reference(self, m: int, out: ViewSet) -> None:
        """Reference views of proposal m: the dataset images; the masks of the projected depth-validated points."""
        ref, ref_masks = self.reference_masks(m)
        ref_images = self.image(ref)
        if self.refiner is not None:
            ref_masks = self.refined(ref_images, ref_masks)
        out.add(ref_images, ref_masks, ref_images, ref_masks, False, m, ref)

    @property
    def windowed(self) -> bool:
        """Whether the full-scene renders are needed only inside the object's window (see ViewsConfig)."""
        pcfg = self.config.prompts
        return (
            self.config.window_renders
            and pcfg.drop_occluded_views
            and not pcfg.spec.scene_rgb  # only depth and alpha are read, inside the object renders' windows
            and pcfg.occlusion == "object-render"
        )

    def object_render(self, m: int, rows: Tensor) -> Dict[str, Tensor]:
        """Renders of proposal m's Gaussians alone at its interpolated views ``rows`` (empty when no prompt and no
        mask reads them, see :func:`_object_render_needed`)."""
        if not _object_render_needed(self.config.prompts):
            return {}
        interp = self.views.interpolated
        rows = rows.to(interp.poses.device)
        return _render_chunked(self.render, interp.poses[rows], self.views.interpolated_K[rows], self.W, self.H,
                               self.masks[m].to(self.dev), self.config.render_chunk)

    def scene_render(self, rows: Tensor, object_alphas: List[Tensor]) -> Dict[str, Tensor]:
        """Full-scene renders at interpolated views ``rows`` (of one or more proposals, whose object renders'
        alphas are given in the same order): in the objects' windows when ``windowed``, else whole frames, with
        only the :func:`_scene_render_keys` (none: nothing is rendered)."""
        interp, cfg = self.views.interpolated, self.config
        keys = _scene_render_keys(cfg.prompts)
        if not keys:
            return {}
        rows = rows.to(interp.poses.device)
        c2w, K = interp.poses[rows], self.views.interpolated_K[rows]
        if self.windowed:
            windows = torch.cat([object_windows(a, cfg.prompts.alpha_threshold) for a in object_alphas])
            return render_scene_windows(self.render, c2w, K, self.W, self.H, windows, cfg.render_chunk)
        return _render_chunked(self.render, c2w, K, self.W, self.H, None, cfg.render_chunk, keys)

    def interpolated(self, m: int, rows: Tensor, full: Dict[str, Tensor], obj: Dict[str, Tensor],
                     out: ViewSet, pts: Optional[Tensor] = None) -> None:
        """Interpolated views ``rows`` of proposal m, given their full-scene and object-only renders: the masks
        (:func:`~nvsmask3d.nvs.prompts.interpolated_prompt_masks`) and the views; ``pts``: its points, when known."""
        pcfg, dev = self.config.prompts, self.dev
        rows = rows.to(self.views.interpolated.poses.device)
        c2w_i, K_i = self.views.interpolated.poses[rows], self.views.interpolated_K[rows]
        extra = {}
        if _points_needed(pcfg):
            if pts is None:
                pts = self.scene.points[self.masks[m].to(dev)]
            extra["uv"], extra["z"] = project_points(pts, c2w_i, K_i)
        int_masks = interpolated_prompt_masks(
            pcfg,
            H=self.H,
            W=self.W,
            scene_depth=full.get("depth"),
            scene_alpha=full.get("alpha"),
            object_alpha=obj.get("alpha"),
            object_depth=obj.get("depth"),
            **extra,
        ).to(dev)
        images = full["rgb"].to(dev) if "rgb" in full else obj["rgb"].to(dev)
        if "rgb" in obj:
            object_images, object_masks = obj["rgb"].to(dev), (obj["alpha"][..., 0] > pcfg.alpha_threshold).to(dev)
        else:  # prompts made from the full-scene render, no object renders: nothing reads these
            object_images, object_masks = images, int_masks
        out.add(images, int_masks, object_images, object_masks, True, m, rows)


def _object_render_needed(config: PromptConfig) -> bool:
    """The object-only renders are the image of the kinds made from them (segmented Gaussians), and the
    'object-render' occlusion test's input with drop_occluded_views; crop and blur prompts under the paper's
    protocol need none."""
    return config.spec.object_render or (config.drop_occluded_views and config.occlusion == "object-render")


def _points_needed(config: PromptConfig) -> bool:
    """The object's points projected into the interpolated views: the mask of crop and blur prompts under the
    paper's protocol (kinds whose mask is not the object-only render's silhouette), and the 'points' occlusion
    test's input with drop_occluded_views."""
    if config.drop_occluded_views:
        return config.occlusion == "points"
    return not config.spec.object_render


def _scene_render_keys(config: PromptConfig) -> Tuple[str, ...]:
    """What the full-scene renders of interpolated views must hold: the colours for the kinds made from them (crop
    and blur, ``PromptKindSpec.scene_rgb``), depth and alpha for the occlusion test of drop_occluded_views.
    Segmented-Gaussian prompts show the object-only render, so under the paper's protocol they need no full-scene
    render at all."""
    occlusion = ("depth", "alpha") if config.drop_occluded_views else ()
    return (("rgb",) if config.spec.scene_rgb else ()) + occlusion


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
    """Stage 4: the prompt images of every proposal's reference and interpolated views, in one batch (the
    concatenation of :func:`iter_view_prompts`' batches).

    ``PromptBatch.camera`` indexes the dataset cameras for reference views and ``views.interpolated.poses`` for
    interpolated views (``is_interpolated`` says which). Proposals without views contribute nothing; views the
    drop rule removes (an empty mask; a reference view below ``min_mask_pixels``; with
    ``drop_occluded_views``, an occluded or too small interpolated view) are listed in the batch.
    ``config.batched`` picks the batched path or the straightforward one (one proposal at a time); both give the
    same prompts.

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
    batches = list(iter_view_prompts(scene, masks, views, render, load_image, config, progress, refiner))
    if not batches:
        return PromptBatch.empty(config.prompts.clip_size, device=scene.points.device)
    return PromptBatch.cat(batches)


def iter_view_prompts(
    scene: SceneCameras,
    masks: Bool[Tensor, "m n"],
    views: ObjectViews,
    render: Optional[RenderFn],
    load_image: ImageLoader,
    config: ViewsConfig,
    progress: bool = True,
    refiner=None,
) -> Iterator[PromptBatch]:
    """:func:`build_view_prompts` one batch per group of proposals (at most ``config.group_views`` interpolated
    views; one proposal on the straightforward path), in increasing proposal order: concatenated, they are its
    batch. A consumer that encodes and frees each batch holds one group's prompts at a time (the streamed
    evaluation, :func:`nvsmask3d.eval.labelling.scene_features`). Same arguments."""
    W, H = int(scene.image_size[0]), int(scene.image_size[1])
    interp = views.interpolated
    if interp.poses.shape[0] > 0 and render is None:
        raise ValueError("interpolated views need a renderer (the trained model's render_poses)")
    todo = torch.nonzero(views.has_views).flatten().tolist()
    path = _batched if config.batched else _one_by_one
    yield from path(scene, masks, views, render, load_image, config, progress, refiner, todo, W, H)


def _checked(img: Tensor, c: int, W: int, H: int) -> Tensor:
    if tuple(img.shape) != (H, W, 3):
        raise ValueError(f"camera {c}: image of shape {tuple(img.shape)}, expected {(H, W, 3)}")
    return img


def _one_by_one(scene, masks, views, render, load_image, config, progress, refiner, todo, W, H
                ) -> Iterator[PromptBatch]:
    """The straightforward path: each proposal on its own, images loaded on first use."""
    dev = scene.points.device
    image_cache: Dict[int, Tensor] = {}

    def image(cams: Tensor) -> Tensor:
        for c in cams.tolist():
            if c not in image_cache:
                image_cache[c] = _checked(load_image(c), c, W, H)
        return torch.stack([_as_float_image(image_cache[c]) for c in cams.tolist()]).to(dev)

    stages = _Stages(scene, masks, views, render, config, refiner, image, scene.depth)
    interp = views.interpolated
    with progress_bar("views and prompts", unit="proposals", disable=not progress) as bar:
        task = bar.add_task("prompts", total=len(todo))
        for m in todo:
            out = ViewSet.empty()
            stages.reference(m, out)
            rows = torch.nonzero(interp.instance == m).flatten()
            if rows.numel() > 0:
                obj = stages.object_render(m, rows)
                stages.interpolated(m, rows, stages.scene_render(rows, [obj.get("alpha")]), obj, out)
            bar.advance(task)
            yield out.prompts(config.prompts)


def proposal_groups(sizes: Sequence[int], group_views: int) -> List[List[int]]:
    """Consecutive positions of ``sizes`` (each proposal's interpolated views) in groups of at most
    ``group_views`` views (a proposal with more views is a group of its own)."""
    groups: List[List[int]] = []
    n_group = 0
    for i, n in enumerate(sizes):
        if not groups or n_group + n > group_views:
            groups.append([])
            n_group = 0
        groups[-1].append(i)
        n_group += n
    return groups


def _batched(scene, masks, views, render, load_image, config, progress, refiner, todo, W, H
             ) -> Iterator[PromptBatch]:
    """The batched path: images decoded once (in parallel) into a uint8 tensor on the device; proposals in groups
    of at most ``config.group_views`` interpolated views, whose full-scene renders share calls; per group, the
    proposals' points gathered once, reference prompts cropped straight from the uint8 images (only the crops are
    converted to float) and one :func:`build_prompts` for the reference and one for the interpolated views."""
    from concurrent.futures import ThreadPoolExecutor

    dev = scene.points.device
    interp = views.interpolated
    # What the host needs is read once: every proposal's reference cameras and interpolated rows.
    top_views, top_valid = views.top_k.views.cpu(), views.top_k.valid.cpu()
    ref_of = {m: top_views[m][top_valid[m]] for m in todo}
    needed = torch.unique(torch.cat([ref_of[m] for m in todo])).tolist() if todo else []
    slot = torch.full((scene.c2w.shape[0],), -1, dtype=torch.long)
    slot[torch.as_tensor(needed, dtype=torch.long)] = torch.arange(len(needed))
    with ThreadPoolExecutor(max_workers=config.image_workers) as pool:
        decoded = list(pool.map(lambda c: _checked(load_image(c), c, W, H), needed))
    if decoded and all(d.dtype == torch.uint8 for d in decoded):
        stack = torch.stack(decoded)  # uint8: a quarter of the float images' memory
    else:
        stack = torch.stack([_as_float_image(d) for d in decoded]) if decoded else None
    del decoded
    if stack is not None and stack.numel() * stack.element_size() <= config.image_cache_bytes:
        stack = stack.to(dev)

    def image(cams: Tensor) -> Tensor:  # float images of cameras (SAM's input)
        return _as_float_image(stack[slot[cams.cpu()].to(stack.device)].to(dev))

    depth = scene.depth.to(dev)  # read once onto the device
    stages = _Stages(scene, masks, views, render, config, refiner, image, depth)
    instance = interp.instance.cpu()
    order = torch.argsort(instance, stable=True)
    num_rows = torch.bincount(instance, minlength=masks.shape[0]).tolist() if instance.numel() else [0] * len(masks)
    starts = [0]
    for n in num_rows:
        starts.append(starts[-1] + n)
    rows_of = {m: order[starts[m] : starts[m + 1]] for m in todo}  # host indices, increasing
    groups = [[todo[i] for i in g] for g in proposal_groups([num_rows[m] for m in todo], config.group_views)]
    with progress_bar("views and prompts", unit="proposals", disable=not progress) as bar:
        task = bar.add_task("prompts", total=len(todo))
        for group in groups:
            # Each proposal's points, gathered once for the group (one read of their counts).
            group_masks = masks[torch.as_tensor(group, device=masks.device)]
            point_ids = torch.nonzero(group_masks)[:, 1].to(scene.points.device)
            sizes = group_masks.sum(dim=1).tolist()
            del group_masks
            pts_of, o = {}, 0
            for m, n in zip(group, sizes):
                pts_of[m] = scene.points[point_ids[o : o + n]]
                o += n
            del point_ids
            # Object renders first (their windows bound the scene renders), then the group's scene renders in
            # shared calls.
            with_views = [m for m in group if num_rows[m] > 0]
            objs = {m: stages.object_render(m, rows_of[m]) for m in with_views}
            full = {}
            if with_views:
                all_rows = torch.cat([rows_of[m] for m in with_views])
                full = stages.scene_render(all_rows, [objs[m].get("alpha") for m in with_views])
            on_device = stack.device == torch.device(dev)
            out = ViewSet.empty(stack if on_device else None)
            group_refs = []
            offset = 0
            for m in group:
                ref, ref_masks = stages.reference_masks(m, pts_of[m], ref_of[m])
                if refiner is not None:
                    ref_masks = stages.refined(image(ref_of[m]), ref_masks)
                group_refs.append((m, ref, ref_masks))
                r = rows_of[m]
                if r.numel() > 0:
                    part = {k: v[offset : offset + r.numel()] for k, v in full.items()}
                    offset += r.numel()
                    stages.interpolated(m, r, part, objs.pop(m), out, pts=pts_of[m])
                bar.advance(task)
            if not on_device:  # the images stay in host memory: the group's images copied over, once each
                used = torch.unique(torch.cat([slot[ref_of[m]] for m, _, _ in group_refs]))
                out.source = stack[used].to(dev)
                local = torch.full((len(needed),), -1, dtype=torch.long)
                local[used] = torch.arange(used.numel())
            for m, ref, ref_masks in group_refs:
                index = slot[ref_of[m]] if on_device else local[slot[ref_of[m]]]
                out.add_reference(index, ref_masks, m, ref)
            del full, objs, pts_of, group_refs
            yield out.prompts(config.prompts)
