"""Object-centric views on the demo scene: top-k, medians, interpolated poses and prompts, end to end."""

from __future__ import annotations

import pytest
import torch

from nvsmask3d.data.depth import sensor_depth
from nvsmask3d.data.proposals import proposals_from_ground_truth
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.nvs.cameras import project_points
from nvsmask3d.nvs.prompts import (
    KIND_CROP,
    KIND_SEGMENTED,
    SEGMENTED_BACKGROUND,
    PromptConfig,
    close_mask,
    object_pixel_masks,
)
from nvsmask3d.nvs.views import SceneCameras, ViewsConfig, build_view_prompts, select_views
from nvsmask3d.nvs.visibility import VisibilityConfig


def _scene(outputs, points) -> SceneCameras:
    cams = outputs.cameras
    meta = SceneMetadata.of(outputs.metadata)
    depth = sensor_depth(meta, num_cameras=len(cams))
    return SceneCameras(
        points=points,
        c2w=cams.camera_to_worlds.float(),
        K=cams.get_intrinsics_matrices().float(),
        image_size=(int(cams.width[0]), int(cams.height[0])),
        depth=depth,
        frame_indices=torch.as_tensor(meta.frame_indices),
    )


@pytest.fixture(scope="module")
def demo_views(tiny_demo_scene):
    outputs, points, gt = tiny_demo_scene
    scene = _scene(outputs, points)
    proposals = proposals_from_ground_truth(gt)
    config = ViewsConfig(visibility=VisibilityConfig(delta=0.05, top_k=15), n_interp=2)
    return scene, proposals, config, select_views(scene, proposals.masks, config)


def test_interpolated_views_centre_the_median(demo_views) -> None:
    scene, proposals, config, views = demo_views
    interp = views.interpolated
    assert views.has_views.all(), "every demo instance is seen by some frame"
    n_valid = views.top_k.valid.sum(1)
    # λ = N_interp·(k_m − 1) per proposal.
    counts = torch.bincount(interp.instance, minlength=proposals.num_proposals)
    assert torch.equal(counts, config.n_interp * (n_valid - 1).clamp_min(0))
    # t_n = n / (N_interp + 1) exactly.
    expected_t = torch.tensor([1 / 3, 2 / 3], dtype=interp.t.dtype).repeat(interp.t.numel() // 2)
    assert torch.equal(interp.t, expected_t)
    R = interp.poses[:, :, :3].double()
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-6)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[0], dtype=torch.float64), atol=1e-6)
    # The geometric median projects to the principal point (within 1 px) in every interpolated view.
    medians = views.medians[interp.instance]
    uv, z = project_points(medians[:, None, :].double(), interp.poses.double(), views.interpolated_K.double())
    pp = views.interpolated_K[:, :2, 2].double()
    assert (z[:, 0] > 0).all()
    assert ((uv[:, 0] - pp).norm(dim=-1) < 1.0).all()
    # The top-k views are sorted by frame index.
    fi = scene.frame_indices[views.top_k.views.clamp_min(0)]
    diffs = fi[:, 1:] - fi[:, :-1]
    both = views.top_k.valid[:, 1:] & views.top_k.valid[:, :-1]
    assert (diffs[both] > 0).all()


def test_fully_occluded_object_has_no_views(demo_views) -> None:
    scene, proposals, config, _ = demo_views
    # A wall 5 cm in front of every camera hides everything.
    occluded = SceneCameras(scene.points, scene.c2w, scene.K, scene.image_size, torch.full_like(scene.depth, 0.05))
    views = select_views(occluded, proposals.masks[:3], config)
    assert not views.top_k.valid.any()
    assert views.interpolated.poses.shape[0] == 0
    assert torch.isnan(views.medians).all()


@pytest.mark.slow
def test_segmented_gaussian_render_covers_the_instance(demo_views, tiny_trained_demo) -> None:
    """After training, the object-only render at interpolated poses covers the instance's projection (IoU ≥ 0.7)."""
    scene, proposals, config, views = demo_views
    model, _ = tiny_trained_demo
    interp = views.interpolated
    W, H = scene.image_size
    big = proposals.masks.sum(1) >= 800  # objects large enough to cover pixels at 64×48
    ious = []
    for m in torch.nonzero(big).flatten().tolist():
        rows = torch.nonzero(interp.instance == m).flatten()[:4]
        if rows.numel() == 0:
            continue
        c2w, K = interp.poses[rows], views.interpolated_K[rows]
        render = model.render_poses(c2w, K, W, H, proposals.masks[m])
        covered = render["alpha"][..., 0] > 0.5
        uv, z = project_points(scene.points[proposals.masks[m]], c2w, K)
        gt_mask = close_mask(object_pixel_masks(uv, z > 0, H, W), 5)
        inter = (covered & gt_mask).flatten(1).sum(1).float()
        union = (covered | gt_mask).flatten(1).sum(1).float()
        ious.append(inter[union > 0] / union[union > 0])
    ious = torch.cat(ious)
    assert ious.numel() >= 10
    assert ious.mean() >= 0.7, ious


@pytest.mark.slow
def test_prompts_end_to_end(demo_views, tiny_trained_demo, tiny_demo_root) -> None:
    scene, proposals, config, views = demo_views
    import numpy as np
    from PIL import Image

    def load_image(c: int) -> torch.Tensor:
        return torch.from_numpy(np.array(Image.open(tiny_demo_root / "demo" / "color" / f"{c}.jpg").convert("RGB")))

    cfg = ViewsConfig(
        visibility=config.visibility, n_interp=1, prompts=PromptConfig(kind="segmented-gaussian", clip_size=32)
    )
    sub = torch.arange(4)
    masks = proposals.masks[sub]
    views = select_views(scene, masks, cfg)
    model, _ = tiny_trained_demo

    def render(c2w, K, w, h, mask=None, /, *, depth_only=False):  # a RenderFn over the trained model
        return model.render_poses(c2w, K, w, h, mask, depth_only=depth_only)

    batch = build_view_prompts(scene, masks, views, render, load_image, cfg, progress=False)
    n_ref = int(views.top_k.valid.sum())
    n_int = int(views.interpolated.poses.shape[0])
    assert len(batch) + batch.num_dropped == n_ref + n_int
    assert int((~batch.is_interpolated).sum()) + int((~batch.dropped_is_interpolated).sum()) == n_ref
    assert batch.images.shape[1:] == (3, 32, 32)
    assert set(batch.instance.tolist()) <= set(range(4))
    # Reference prompts come from dataset cameras of that proposal's top-k.
    for i in torch.nonzero(~batch.is_interpolated).flatten().tolist():
        m, c = int(batch.instance[i]), int(batch.camera[i])
        assert c in views.top_k.views[m][views.top_k.valid[m]].tolist()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["segmented-gaussian", "crop", "blur"])
@pytest.mark.parametrize("drop", [False, True], ids=["paper", "drop-occluded"])
def test_batched_path_gives_the_same_prompts(demo_views, tiny_trained_demo, tiny_demo_root, kind, drop) -> None:
    """The batched path (groups of proposals, images decoded once, occlusion renders in the objects' windows) and
    the straightforward path (one proposal at a time, full-frame renders) give equal prompts, under the paper's
    protocol (every interpolated view kept: λ = N_interp·(k − 1)) and with drop_occluded_views."""
    import dataclasses

    import numpy as np
    from PIL import Image

    scene, proposals, config, _ = demo_views
    model, _ = tiny_trained_demo
    calls = {"n": 0}

    def load_image(c: int) -> torch.Tensor:
        calls["n"] += 1
        return torch.from_numpy(np.array(Image.open(tiny_demo_root / "demo" / "color" / f"{c}.jpg").convert("RGB")))

    render = model.render_poses  # takes depth_only: the batched path's occlusion renders use it

    straight = ViewsConfig(
        visibility=config.visibility, n_interp=1, batched=False, window_renders=False,
        prompts=PromptConfig(kind=kind, clip_size=32, drop_occluded_views=drop),
    )
    # groups of 1-3 proposals; the crop case also keeps the decoded images in host memory (tiny cache budget)
    batched = dataclasses.replace(straight, batched=True, window_renders=True, group_views=30, render_chunk=7,
                                  image_cache_bytes=0 if kind == "crop" else 4 << 30)
    masks = proposals.masks[:10]
    views = select_views(scene, masks, straight)
    a = build_view_prompts(scene, masks, views, render, load_image, straight, progress=False)
    calls["n"] = 0
    b = build_view_prompts(scene, masks, views, render, load_image, batched, progress=False)
    assert calls["n"] == len(torch.unique(views.top_k.views[views.top_k.valid]))  # each image decoded once
    assert len(a) > 20 and a.num_dropped == b.num_dropped
    assert len(set(torch.unique(a.instance).tolist())) == 10
    for name in a.__dataclass_fields__:
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    if not drop:
        # Every proposal keeps all its N_interp·(k_m − 1) interpolated views (the objects are on screen there).
        expected = straight.n_interp * (views.top_k.valid.sum(1) - 1).clamp_min(0)
        assert torch.equal(torch.bincount(a.instance[a.is_interpolated], minlength=10), expected)
        assert not bool(a.dropped_is_interpolated.any())


def test_object_windows_cover_the_object_on_the_tile_grid() -> None:
    from nvsmask3d.nvs.views import object_windows

    alpha = torch.zeros(3, 40, 50, 1)
    alpha[0, 5:7, 20:34] = 0.9  # rows 5-6, columns 20-33
    alpha[1, 39, 49] = 0.6  # the last pixel: the window is clipped to the image
    alpha[2, 10:20, 10:20] = 0.4  # below the threshold: no window
    windows = object_windows(alpha, 0.5, align=16)
    assert windows.tolist() == [[16, 0, 48, 16], [48, 32, 50, 40], [0, 0, 0, 0]]


def test_scene_windows_match_full_frame_renders_inside_the_windows() -> None:
    """Windows are full-frame renders' pixels; the chunk's common size shifts windows that would leave the image."""
    from nvsmask3d.nvs.views import render_scene_windows

    W, H = 50, 40

    def render(c2w, K, w, h, mask=None, /, *, depth_only=False):
        # a "scene" whose depth at pixel (x, y) of camera c is c + 0.01 x + 0.001 y in image coordinates
        x = torch.arange(w)[None, None, :] + (K[:, 0, 2] - 25.0)[:, None, None] * -1
        y = torch.arange(h)[None, :, None] + (K[:, 1, 2] - 20.0)[:, None, None] * -1
        c = c2w[:, 0, 3][:, None, None]
        depth = (c + 0.01 * x + 0.001 * y)[..., None]
        return {"depth": depth, "alpha": torch.ones_like(depth)}

    c2w = torch.zeros(3, 3, 4)
    c2w[:, 0, 3] = torch.tensor([1.0, 2.0, 3.0])
    K = torch.tensor([[10.0, 0, 25.0], [0, 10.0, 20.0], [0, 0, 1]]).expand(3, 3, 3)
    windows = torch.tensor([[0, 0, 32, 16], [48, 32, 50, 40], [0, 0, 0, 0]])
    out = render_scene_windows(render, c2w, K, W, H, windows, chunk=2)
    full = render(c2w, K, W, H, None)
    for v, (x0, y0, x1, y1) in enumerate(windows.tolist()):
        inside = torch.zeros(H, W, dtype=torch.bool)
        inside[y0:y1, x0:x1] = True
        assert torch.allclose(out["depth"][v][inside], full["depth"][v][inside], atol=1e-6)
        assert torch.equal(out["alpha"][v][inside], torch.ones(int(inside.sum()), 1))
    # view 1 was rendered at the chunk's 32 x 16 size, shifted to end at the image's corner
    assert torch.equal(out["alpha"][1, 24:40, 18:50], torch.ones(16, 32, 1))
    assert float(out["alpha"][2].abs().sum()) == 0.0


class _WallRenderer:
    """A RenderFn double: the object-only render marks the pixels of the object's projected points (alpha 0.9,
    depth 3 m, red, on the segmented background); the full scene is a grey wall 2 m in front of the camera
    (alpha 1), so at the interpolated pose the object sits behind it. Records every full-scene call's depth_only."""

    def __init__(self, points: torch.Tensor) -> None:
        self.points = points
        self.scene_calls: list = []

    def __call__(self, c2w, K, width, height, point_mask=None, /, *, depth_only=False):
        C = c2w.shape[0]
        if point_mask is None:
            self.scene_calls.append(depth_only)
            depth, alpha = torch.full((C, height, width, 1), 2.0), torch.ones(C, height, width, 1)
            rgb = torch.full((C, height, width, 3), 0.5)
        else:
            uv, z = project_points(self.points[point_mask], c2w, K)
            covered = object_pixel_masks(uv, z > 0, height, width)[..., None]
            alpha, depth = covered.float() * 0.9, covered.float() * 3.0
            rgb = torch.where(covered, torch.tensor([1.0, 0.0, 0.0]), torch.tensor(SEGMENTED_BACKGROUND))
        out = {"depth": depth, "alpha": alpha}
        if not depth_only:
            out["rgb"] = rgb
        return out


def _wall_scene():
    """A 7 x 7 grid of object points on z = 0 (x, y in ±0.3 m) seen by two dataset cameras at x = ∓1 m, 3 m away
    (sensor depth 3 m: the object is visible there); the interpolated camera sits half-way, at (0, 0, 3)."""
    g = torch.linspace(-0.3, 0.3, 7)
    points = torch.stack(torch.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    points = torch.cat([points, torch.zeros(points.shape[0], 1)], 1)
    c2w = torch.eye(4)[:3].repeat(2, 1, 1)
    c2w[:, 0, 3] = torch.tensor([-1.0, 1.0])
    c2w[:, 2, 3] = 3.0
    K = torch.tensor([[20.0, 0.0, 8.0], [0.0, 20.0, 6.0], [0.0, 0.0, 1.0]]).repeat(2, 1, 1)
    scene = SceneCameras(points, c2w, K, (16, 12), torch.full((2, 12, 16), 3.0))
    return scene, torch.ones(1, points.shape[0], dtype=torch.bool)


@pytest.mark.parametrize("batched", [False, True])
def test_interpolated_view_behind_a_wall(batched) -> None:
    """The paper's protocol keeps the interpolated view of an object behind a wall (a segmented-Gaussian prompt
    without any full-scene render; a crop of the wall for 'crop'); drop_occluded_views drops it and counts it."""
    scene, masks = _wall_scene()

    def load_image(c: int) -> torch.Tensor:
        return torch.full((12, 16, 3), 200, dtype=torch.uint8)

    def run(kind, drop):
        cfg = ViewsConfig(
            visibility=VisibilityConfig(delta=0.05, top_k=2), n_interp=1, batched=batched,
            prompts=PromptConfig(kind=kind, clip_size=8, drop_occluded_views=drop),
        )
        views = select_views(scene, masks, cfg)
        assert views.top_k.valid.tolist() == [[True, True]] and views.interpolated.poses.shape[0] == 1
        assert torch.allclose(views.interpolated.poses[0, :, 3], torch.tensor([0.0, 0.0, 3.0]), atol=1e-6)
        render = _WallRenderer(scene.points)
        return build_view_prompts(scene, masks, views, render, load_image, cfg, progress=False), render.scene_calls

    b, calls = run("segmented-gaussian", False)
    assert calls == []  # the object-only render is the prompt and its silhouette the mask
    assert b.is_interpolated.tolist() == [False, False, True] and b.camera.tolist() == [0, 1, 0]
    assert b.kind.tolist() == [KIND_CROP, KIND_CROP, KIND_SEGMENTED] and b.num_dropped == 0
    red = torch.tensor([1.0, 0.0, 0.0]).view(3, 1, 1).expand(3, 8, 8)
    assert torch.allclose(b.images[2], red, atol=1e-6)  # cropped on the object's silhouette
    assert torch.allclose(b.images[:2], torch.full((2, 3, 8, 8), 200 / 255), atol=1e-6)

    d, calls = run("segmented-gaussian", True)
    assert calls and all(calls)  # depth-only occlusion renders
    assert d.is_interpolated.tolist() == [False, False] and d.num_dropped == 1
    assert d.dropped_is_interpolated.tolist() == [True] and d.dropped_camera.tolist() == [0]
    assert torch.equal(d.images, b.images[:2])

    c, calls = run("crop", False)
    assert calls and not any(calls)  # the crop shows the full-scene render: colours, no occlusion test
    assert c.is_interpolated.tolist() == [False, False, True] and c.num_dropped == 0
    assert torch.allclose(c.images[2], torch.full((3, 8, 8), 0.5), atol=1e-6)  # the wall in front of the object
    dc, _ = run("crop", True)
    assert dc.is_interpolated.tolist() == [False, False] and dc.dropped_is_interpolated.tolist() == [True]


def test_16_bit_depth_gives_the_views_and_prompts_of_float_depth(demo_views, tiny_demo_scene) -> None:
    """The scene's sensor depth kept as the files' 16-bit values (RawDepth, converted where it is read) gives the
    scores, top-k views and reference prompts of the float32 metres, bit for bit (no interpolated views: no
    renderer needed)."""
    import dataclasses

    from nvsmask3d.data.depth import RawDepth, sensor_depth_raw

    scene, proposals, config, _ = demo_views
    outputs, _, _ = tiny_demo_scene
    raw = sensor_depth_raw(SceneMetadata.of(outputs.metadata), num_cameras=scene.c2w.shape[0])
    assert isinstance(raw, RawDepth) and torch.equal(raw.metres(), scene.depth)
    raw_scene = dataclasses.replace(scene, depth=raw)
    cfg = dataclasses.replace(config, n_interp=0, prompts=PromptConfig(kind="crop", clip_size=16))
    masks = proposals.masks
    a, b = select_views(scene, masks, cfg), select_views(raw_scene, masks, cfg)
    assert torch.equal(a.scores, b.scores) and torch.equal(a.top_k.views, b.top_k.views)
    image = torch.zeros(scene.image_size[1], scene.image_size[0], 3, dtype=torch.uint8)

    def load_image(c: int) -> torch.Tensor:
        return image + c

    for batched in (True, False):
        c = dataclasses.replace(cfg, batched=batched)
        pa = build_view_prompts(scene, masks, a, None, load_image, c, progress=False)
        pb = build_view_prompts(raw_scene, masks, b, None, load_image, c, progress=False)
        assert len(pa) > 0
        for name in pa.__dataclass_fields__:
            assert torch.equal(getattr(pa, name), getattr(pb, name)), name
