"""Tests for nvsmask3d.nvs.prompts: pixel masks, closing, boxes, crops, blur, occlusion, prompt batches."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from nvsmask3d.nvs.cameras import project_points
from nvsmask3d.nvs.prompts import (
    KIND_BLUR,
    KIND_CROP,
    KIND_SEGMENTED,
    SEGMENTED_BACKGROUND,
    PromptBatch,
    PromptConfig,
    blur_crop_boxes,
    blur_reverse_mask,
    build_prompts,
    close_mask,
    crop_and_resize,
    gaussian_blur,
    interpolated_prompt_masks,
    interpolated_view_masks,
    mask_boxes,
    multi_level_boxes,
    object_pixel_masks,
    object_render_masks,
    visible_in_render,
)


def _rect_mask(V, H, W, rects):
    """rects: per view a list of (x0, y0, x1, y1) exclusive."""
    m = torch.zeros(V, H, W, dtype=torch.bool)
    for v, rs in enumerate(rects):
        for x0, y0, x1, y1 in rs:
            m[v, y0:y1, x0:x1] = True
    return m


# ----------------------------------------------------------------------------------------------------------
# pixel masks, closing, boxes
# ----------------------------------------------------------------------------------------------------------


def test_object_pixel_masks_from_known_projections():
    H, W = 4, 6
    uv = torch.tensor(
        [
            [[0.5, 0.5], [3.99, 2.0], [-0.1, 1.0], [6.0, 0.0], [1.2, 1.7], [5.999, 3.999]],
            [[float("nan"), 1.0], [2.0, 3.0], [2.5, 3.5], [0.0, 4.0], [0.0, 0.0], [1.0, -1e-6]],
        ]
    )
    valid = torch.tensor([[True, True, True, True, False, True], [True, True, True, True, False, True]])
    m = object_pixel_masks(uv, valid, H, W)
    expected = torch.zeros(2, H, W, dtype=torch.bool)
    expected[0, 0, 0] = True  # (0.5, 0.5)
    expected[0, 2, 3] = True  # (3.99, 2.0)
    expected[0, 3, 5] = True  # (5.999, 3.999); (-0.1, 1) and (6, 0) are outside; (1.2, 1.7) invalid
    expected[1, 3, 2] = True  # (2.0, 3.0) and (2.5, 3.5) share a pixel; NaN, v = 4 and v < 0 are outside
    assert m.dtype == torch.bool and m.shape == (2, H, W)
    assert torch.equal(m, expected)


def test_object_pixel_masks_from_project_points():
    # Identity pose (OpenGL: looking down -z); a point at (0, 0, -2) hits the principal point.
    K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]]])
    c2w = torch.eye(4)[None, :3]
    pts = torch.tensor([[0.0, 0.0, -2.0], [0.1, 0.0, -2.0], [0.0, 0.0, 2.0]])
    uv, z = project_points(pts, c2w, K)
    m = object_pixel_masks(uv, z > 0, 48, 64)
    assert torch.nonzero(m[0]).tolist() == [[24, 32], [24, 37]]


def test_close_mask_fills_hole_keeps_square():
    H, W = 20, 24
    sq = _rect_mask(1, H, W, [[(5, 4, 15, 14)]])
    holed = sq.clone()
    holed[0, 9, 10] = False
    assert torch.equal(close_mask(holed, 5), sq)  # hole filled, nothing added around the square
    assert torch.equal(close_mask(sq, 5), sq)  # a square is closed already
    corner = _rect_mask(1, H, W, [[(0, 0, 6, 6)]])  # touching the border: no erosion from outside
    assert torch.equal(close_mask(corner, 5), corner)
    # A 2-px gap between two squares is bridged, a 6-px gap is not.
    two = _rect_mask(1, H, W, [[(3, 6, 9, 12), (11, 6, 17, 12)]])
    assert bool(close_mask(two, 5)[0, 6:12, 9:11].all())
    far = _rect_mask(1, H, W, [[(3, 6, 9, 12), (15, 6, 21, 12)]])
    assert torch.equal(close_mask(far, 5), far)
    # exactly OpenCV's closing with a 5x5 square (whose default border also never erodes from outside)
    g = torch.Generator().manual_seed(0)
    rnd = torch.rand(3, H, W, generator=g) > 0.6
    ours = close_mask(rnd, 5)
    for v in range(3):
        ref = cv2.morphologyEx(rnd[v].numpy().astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        assert torch.equal(ours[v], torch.from_numpy(ref.astype(bool)))
    # chunking does not change anything
    batch = torch.cat([holed, sq, corner, two, far, rnd])
    assert torch.equal(close_mask(batch, 5, max_chunk_bytes=1), close_mask(batch, 5))


def test_mask_boxes_exact():
    H, W = 10, 12
    m = _rect_mask(3, H, W, [[(2, 3, 5, 7)], [(0, 0, 1, 1), (11, 9, 12, 10)], []])
    boxes, empty = mask_boxes(m)
    assert boxes.dtype == torch.long
    assert boxes.tolist() == [[2, 3, 5, 7], [0, 0, 12, 10], [0, 0, 0, 0]]
    assert empty.tolist() == [False, False, True]


def test_multi_level_boxes_exact_with_clamping():
    W, H = 100, 80
    boxes = torch.tensor([[10, 20, 40, 70], [0, 0, 5, 9], [2, 3, 97, 78]])
    out = multi_level_boxes(boxes, W, H, levels=3)
    assert out.shape == (3, 3, 4) and out.dtype == torch.long
    # w = 30, h = 50: dx = 3, dy = 5 per level
    assert out[0].tolist() == [[10, 20, 40, 70], [7, 15, 43, 75], [4, 10, 46, 80]]
    # w = 5, h = 9: int(0.5) = int(0.9) = 0, no growth
    assert out[1].tolist() == [[0, 0, 5, 9]] * 3
    # w = 95, h = 75: dx = 9, dy = 7, clamped to the image
    assert out[2].tolist() == [[2, 3, 97, 78], [0, 0, 100, 80], [0, 0, 100, 80]]


def test_multi_level_growth_matches_python_int():
    w = torch.arange(0, 3000)
    boxes = torch.stack([torch.zeros_like(w), torch.zeros_like(w), w, w], 1) + 5000
    out = multi_level_boxes(boxes, 100000, 100000, levels=2)
    grow = (out[:, 1, 2] - out[:, 0, 2]).tolist()
    assert grow == [int(0.1 * x) for x in range(3000)]


def test_blur_crop_boxes_side_and_clamp():
    W, H = 200, 100
    boxes = torch.tensor([[40, 30, 60, 44], [0, 0, 30, 10], [150, 60, 200, 100]])
    out = blur_crop_boxes(boxes, W, H)
    # box 0: w = 20, h = 14, side = int(20 / 0.7) = 28, top-left = ((100 - 28) // 2, (74 - 28) // 2)
    assert out[0].tolist() == [36, 23, 64, 51]
    # box 1: side = int(30 / 0.7) = 42, top-left = (-6, -16) clamped to 0
    assert out[1].tolist() == [0, 0, 36, 26]
    # box 2: w = 50, h = 40, side = 71, top-left = (139, 44), clamped at the right/bottom border
    assert out[2].tolist() == [139, 44, 200, 100]
    # the side is exactly int(max(w, h) / 0.7)
    m = torch.arange(0, 3000)
    sq = blur_crop_boxes(torch.stack([torch.zeros_like(m), torch.zeros_like(m), m, m // 2], 1) + 10**6, 10**7, 10**7)
    assert (sq[:, 2] - sq[:, 0]).tolist() == [int(x / 0.7) for x in range(3000)]
    assert torch.equal(sq[:, 3] - sq[:, 1], sq[:, 2] - sq[:, 0])


# ----------------------------------------------------------------------------------------------------------
# crops and blur
# ----------------------------------------------------------------------------------------------------------


def test_crop_and_resize_constant_box_returns_constant():
    g = torch.Generator().manual_seed(0)
    img = torch.rand(2, 90, 120, 3, generator=g)
    colour = torch.tensor([0.25, 0.5, 0.75])
    img[0, 10:30, 20:70] = colour  # 50 x 20
    img[1, 5:85, 3:117] = colour  # 114 x 80
    boxes = torch.tensor([[20, 10, 70, 30], [3, 5, 117, 85]])
    for size in (7, 16, 64, 200):  # down- and upsampling, several supersampling factors
        out = crop_and_resize(img, boxes, size)
        assert out.shape == (2, 3, size, size)
        assert torch.allclose(out, colour.view(1, 3, 1, 1).expand_as(out), atol=1e-6, rtol=0), size


def test_crop_and_resize_matches_interpolate_of_the_crop():
    g = torch.Generator().manual_seed(4)
    img = torch.rand(1, 70, 90, 3, generator=g, dtype=torch.float64)
    for box, size in (((5, 7, 61, 30), 16), ((10, 3, 14, 60), 40), ((0, 0, 90, 70), 33)):
        x0, y0, x1, y1 = box
        out = crop_and_resize(img, torch.tensor([box]), size, antialias=False)
        crop = img[:, y0:y1, x0:x1].permute(0, 3, 1, 2)
        ref = torch.nn.functional.interpolate(crop, size=(size, size), mode="bilinear", align_corners=False)
        assert torch.allclose(out, ref, atol=1e-12), box
    # antialias: averaging ss x ss samples; a 64 x 64 box to 16 (ss = 4) equals the 4 x 4 block means
    out = crop_and_resize(img, torch.tensor([[0, 0, 64, 64]]), 16)
    ref = torch.nn.functional.avg_pool2d(img[:, :64, :64].permute(0, 3, 1, 2), 4)
    assert torch.allclose(out, ref, atol=1e-12)


def test_crop_and_resize_same_size_is_identity_and_order():
    g = torch.Generator().manual_seed(1)
    img = torch.rand(2, 40, 50, 3, generator=g)
    boxes = torch.tensor([[[5, 6, 21, 22], [0, 0, 16, 16]], [[34, 24, 50, 40], [10, 10, 26, 26]]])  # [V, L, 4]
    out = crop_and_resize(img, boxes, 16)
    assert out.shape == (4, 3, 16, 16)
    ref = [img[0, 6:22, 5:21], img[0, 0:16, 0:16], img[1, 24:40, 34:50], img[1, 10:26, 10:26]]
    for o, r in zip(out, ref):
        assert torch.allclose(o.permute(1, 2, 0), r, atol=1e-5, rtol=0)
    # the same with image_index, any order
    idx = torch.tensor([1, 0])
    out2 = crop_and_resize(img, boxes[[1, 0], 1], 16, image_index=idx)
    assert torch.allclose(out2[0], out[3]) and torch.allclose(out2[1], out[1])
    # uint8 images are scaled to 0..1
    u8 = (img * 255).round().to(torch.uint8)
    out3 = crop_and_resize(u8, boxes[:, 0], 16)
    assert out3.dtype == torch.float32
    assert torch.allclose(out3[0].permute(1, 2, 0), u8[0, 6:22, 5:21].float() / 255, atol=1e-5)
    # chunking does not change the result
    assert torch.equal(crop_and_resize(img, boxes, 16, max_chunk_bytes=1), out)


def test_crop_and_resize_rejects_empty_box():
    with pytest.raises(ValueError, match="empty or outside"):
        crop_and_resize(torch.zeros(1, 10, 10, 3), torch.tensor([[3, 3, 3, 8]]), 8)
    with pytest.raises(ValueError, match="empty or outside"):
        crop_and_resize(torch.zeros(1, 10, 10, 3), torch.tensor([[3, 3, 11, 8]]), 8)


def test_blur_reverse_mask_keeps_masked_pixels_and_blurs_outside():
    g = torch.Generator().manual_seed(2)
    img = torch.rand(2, 60, 80, 3, generator=g)
    mask = _rect_mask(2, 60, 80, [[(20, 15, 50, 40)], [(0, 0, 10, 60)]])
    out = blur_reverse_mask(img, mask, 41, 5.0)
    assert torch.equal(out[mask], img[mask])  # bit-identical inside
    outside = ~mask
    changed = (out - img).abs().amax(-1) > 1e-3
    assert bool(changed[outside].all())
    # outside equals OpenCV's GaussianBlur (41 x 41, sigma 5, default reflect-101 border)
    for v in range(2):
        ref = torch.from_numpy(cv2.GaussianBlur(img[v].numpy(), (41, 41), 5.0))
        assert torch.allclose(out[v][outside[v]], ref[outside[v]], atol=1e-5, rtol=0)
    ref0 = torch.from_numpy(cv2.GaussianBlur(img[0].numpy(), (41, 41), 5.0))
    assert torch.allclose(gaussian_blur(img, 41, 5.0)[0], ref0, atol=1e-5)


# ----------------------------------------------------------------------------------------------------------
# occlusion
# ----------------------------------------------------------------------------------------------------------


def test_points_occlusion_behind_surface_dropped_on_surface_kept():
    H, W = 48, 64
    K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]]])
    c2w = torch.eye(4)[None, :3]  # looks down -z
    depth = torch.full((1, H, W), 2.0)  # a wall 2 m in front
    alpha = torch.ones(1, H, W)
    alpha[0, :, :8] = 0.3  # a thin region at the left
    pts = torch.tensor(
        [
            [0.0, 0.0, -2.0],  # on the surface: kept
            [0.1, 0.0, -2.09],  # 9 cm behind, within max(5 cm, 5 % of 2 m = 10 cm): kept
            [0.0, 0.1, -2.5],  # behind the surface: dropped
            [0.0, 0.0, -1.0],  # in front of the surface: kept
            [-0.6, 0.0, -2.0],  # on the surface where the scene alpha is 0.3: dropped
            [0.0, 0.0, 2.0],  # behind the camera: dropped
        ]
    )
    uv, z = project_points(pts, c2w, K)
    vis = visible_in_render(uv, z, depth, alpha)
    assert vis.tolist() == [[True, True, False, True, False, False]]
    # [V, H, W, 1] renders (render_subset's layout) are accepted
    assert torch.equal(visible_in_render(uv, z, depth[..., None], alpha[..., None]), vis)
    # through the config dispatch, as pixel masks
    cfg = PromptConfig(occlusion="points")
    m = interpolated_view_masks(cfg, uv=uv, z=z, scene_depth=depth[..., None], scene_alpha=alpha[..., None])
    assert torch.equal(m, object_pixel_masks(uv, vis, H, W))
    # absolute tolerance dominates near the camera: 4 cm behind a surface at 0.5 m kept, 6 cm dropped
    near = torch.full((1, H, W), 0.5)
    pts2 = torch.tensor([[0.0, 0.0, -0.54], [0.0, 0.0, -0.56]])
    uv2, z2 = project_points(pts2, c2w, K)
    assert visible_in_render(uv2, z2, near, torch.ones(1, H, W)).tolist() == [[True, False]]


def test_object_render_occlusion():
    H, W = 4, 5
    scene = torch.full((1, H, W), 2.0)
    obj_depth = torch.full((1, H, W), 2.0)
    obj_alpha = torch.full((1, H, W), 0.9)
    obj_depth[0, 0, :] = 3.0  # behind the scene surface: occluded
    obj_depth[0, 1, 0] = 2.099  # within 10 cm: kept
    obj_alpha[0, 2, :] = 0.4  # low coverage: not the object's
    obj_depth[0, 3, 4] = 0.0  # nothing rendered
    m = object_render_masks(obj_alpha, obj_depth, scene)
    expected = torch.ones(1, H, W, dtype=torch.bool)
    expected[0, 0, :] = False
    expected[0, 2, :] = False
    expected[0, 3, 4] = False
    assert torch.equal(m, expected)
    cfg = PromptConfig()
    assert cfg.occlusion == "object-render"
    m2 = interpolated_view_masks(
        cfg, scene_depth=scene[..., None], object_alpha=obj_alpha[..., None], object_depth=obj_depth[..., None]
    )
    assert torch.equal(m2, expected)
    with pytest.raises(ValueError, match="object-only"):
        interpolated_view_masks(cfg, scene_depth=scene)


def _behind_a_wall(H=12, W=16):
    """One interpolated view: the object 3 m away, a wall 2 m away covering the whole view. The object-only render
    shows the object (alpha 0.9, depth 3 m) on rows 4-7, columns 5-10; the full-scene render only the wall."""
    obj_alpha = torch.zeros(1, H, W, 1)
    obj_alpha[0, 4:8, 5:11] = 0.9
    obj_depth = torch.where(obj_alpha > 0, torch.tensor(3.0), torch.tensor(0.0))
    colour = torch.tensor([0.9, 0.1, 0.2])
    obj_rgb = torch.tensor(SEGMENTED_BACKGROUND).expand(1, H, W, 3).clone()
    obj_rgb[0, 4:8, 5:11] = colour
    wall_rgb = torch.full((1, H, W, 3), 0.5)
    scene = {"rgb": wall_rgb, "depth": torch.full((1, H, W, 1), 2.0), "alpha": torch.ones(1, H, W, 1)}
    return obj_alpha, obj_depth, obj_rgb, colour, scene


def test_segmented_gaussian_view_behind_a_wall_kept_by_default_dropped_on_request():
    H, W = 12, 16
    obj_alpha, obj_depth, obj_rgb, colour, scene = _behind_a_wall(H, W)
    one = dict(is_interpolated=torch.tensor([True]), instance=torch.tensor([3]), camera=torch.tensor([0]))
    # the paper's protocol (default): the mask is the silhouette in the object-only render, whatever is in front
    cfg = PromptConfig(kind="segmented-gaussian", clip_size=8)
    assert cfg.drop_occluded_views is False
    m = interpolated_prompt_masks(cfg, H=H, W=W, object_alpha=obj_alpha)
    expected = torch.zeros(1, H, W, dtype=torch.bool)
    expected[0, 4:8, 5:11] = True
    assert torch.equal(m, expected)
    b = build_prompts(scene["rgb"], m, one["is_interpolated"], one["instance"], one["camera"], cfg,
                      object_images=obj_rgb, object_masks=m)
    assert len(b) == 1 and b.num_dropped == 0 and b.kind.tolist() == [KIND_SEGMENTED] and b.instance.tolist() == [3]
    assert torch.allclose(b.images, colour.view(1, 3, 1, 1).expand(1, 3, 8, 8), atol=1e-6)  # the object's box
    # drop_occluded_views: 3 m > 2 m + max(5 cm, 10 cm) everywhere, so the mask is empty; dropped and counted
    cfg_d = PromptConfig(kind="segmented-gaussian", clip_size=8, drop_occluded_views=True)
    md = interpolated_prompt_masks(cfg_d, H=H, W=W, object_alpha=obj_alpha, object_depth=obj_depth,
                                   scene_depth=scene["depth"], scene_alpha=scene["alpha"])
    assert md.shape == (1, H, W) and not bool(md.any())
    bd = build_prompts(scene["rgb"], md, one["is_interpolated"], one["instance"], one["camera"], cfg_d,
                       object_images=obj_rgb, object_masks=m)
    assert len(bd) == 0 and bd.num_dropped == 1
    assert bd.dropped_instance.tolist() == [3] and bd.dropped_camera.tolist() == [0]
    assert bd.dropped_is_interpolated.tolist() == [True]
    with pytest.raises(ValueError, match="full-scene"):
        interpolated_prompt_masks(cfg_d, H=H, W=W, object_alpha=obj_alpha)


def test_crop_view_behind_a_wall_uses_the_projected_mask():
    H, W = 12, 16
    _, _, _, _, scene = _behind_a_wall(H, W)
    K = torch.tensor([[[10.0, 0.0, 8.0], [0.0, 10.0, 6.0], [0.0, 0.0, 1.0]]])
    c2w = torch.eye(4)[None, :3]  # looks down -z
    pts = torch.tensor(
        [
            [0.0, 0.0, -3.0],  # u = 8, v = 6: pixel (6, 8)
            [0.3, 0.0, -3.0],  # u = 9, v = 6: pixel (6, 9)
            [3.0, 0.0, -3.0],  # u = 18: outside the 16-pixel-wide image
            [0.0, 0.0, 3.0],  # behind the camera
        ]
    )
    uv, z = project_points(pts, c2w, K)
    expected = torch.zeros(1, H, W, dtype=torch.bool)
    expected[0, 6, 8:10] = True
    for kind in ("crop", "blur"):
        cfg = PromptConfig(kind=kind, clip_size=8)
        m = interpolated_prompt_masks(cfg, H=H, W=W, uv=uv, z=z)
        assert torch.equal(m, expected), kind
        b = build_prompts(scene["rgb"], m, torch.tensor([True]), torch.tensor([0]), torch.tensor([0]), cfg)
        assert len(b) == 1 and b.num_dropped == 0, kind
        assert torch.allclose(b.images, torch.full((1, 3, 8, 8), 0.5), atol=1e-6), kind  # the wall it shows
        # drop_occluded_views with the 'points' rule: every point is behind the wall, the view is dropped
        cfg_d = PromptConfig(kind=kind, clip_size=8, drop_occluded_views=True, occlusion="points")
        md = interpolated_prompt_masks(cfg_d, H=H, W=W, uv=uv, z=z, scene_depth=scene["depth"],
                                       scene_alpha=scene["alpha"])
        assert not bool(md.any()), kind
        bd = build_prompts(scene["rgb"], md, torch.tensor([True]), torch.tensor([0]), torch.tensor([0]), cfg_d)
        assert len(bd) == 0 and bd.dropped_is_interpolated.tolist() == [True], kind
    with pytest.raises(ValueError, match="projected points"):
        interpolated_prompt_masks(PromptConfig(kind="crop"), H=H, W=W, object_alpha=torch.zeros(1, H, W))


# ----------------------------------------------------------------------------------------------------------
# prompt batches
# ----------------------------------------------------------------------------------------------------------


def _views(H=60, W=80):
    """Five views of two instances; view 2 has a 9-pixel mask (dropped), view 3 a 10-pixel one (kept)."""
    g = torch.Generator().manual_seed(3)
    images = torch.rand(5, H, W, 3, generator=g)
    masks = _rect_mask(
        5,
        H,
        W,
        [[(10, 10, 40, 30)], [(30, 20, 70, 50)], [(5, 5, 8, 8)], [(50, 40, 55, 42)], [(0, 0, 20, 20)]],
    )
    is_interp = torch.tensor([False, True, True, True, False])
    instance = torch.tensor([4, 4, 4, 9, 9])
    camera = torch.tensor([0, 1, 2, 3, 4])
    return images, masks, is_interp, instance, camera


def test_small_masks_dropped_and_counted():
    images, masks, is_interp, instance, camera = _views()
    assert masks.flatten(1).sum(1).tolist() == [600, 1200, 9, 10, 400]
    # drop_occluded_views: min_mask_pixels applies to interpolated views too
    drop = PromptConfig(clip_size=16, drop_occluded_views=True)
    b = build_prompts(images, masks, is_interp, instance, camera, drop)
    assert b.num_dropped == 1
    assert b.dropped_instance.tolist() == [4] and b.dropped_camera.tolist() == [2]
    assert b.dropped_is_interpolated.tolist() == [True]
    assert b.camera.tolist() == [0, 1, 3, 4]
    drop11 = PromptConfig(clip_size=16, min_mask_pixels=11, drop_occluded_views=True)
    b11 = build_prompts(images, masks, is_interp, instance, camera, drop11)
    assert b11.dropped_camera.tolist() == [2, 3] and b11.num_dropped == 2
    # the paper's protocol (default): an interpolated view is kept whenever its mask has a pixel, whatever
    # min_mask_pixels; reference views keep the min_mask_pixels rule (view 4 has 400 pixels)
    d = build_prompts(images, masks, is_interp, instance, camera, PromptConfig(clip_size=16, min_mask_pixels=11))
    assert d.num_dropped == 0 and d.camera.tolist() == [0, 1, 2, 3, 4]
    d401 = build_prompts(images, masks, is_interp, instance, camera, PromptConfig(clip_size=16, min_mask_pixels=401))
    assert d401.dropped_camera.tolist() == [4] and d401.dropped_is_interpolated.tolist() == [False]
    assert d401.camera.tolist() == [0, 1, 2, 3]
    masks_e = masks.clone()
    masks_e[2] = False  # an interpolated view without a pixel is still dropped, and counted
    de = build_prompts(images, masks_e, is_interp, instance, camera, PromptConfig(clip_size=16))
    assert de.dropped_camera.tolist() == [2] and de.dropped_is_interpolated.tolist() == [True]
    assert de.camera.tolist() == [0, 1, 3, 4]
    # an empty mask is always dropped, even with min_mask_pixels = 0
    masks0 = masks.clone()
    masks0[0] = False
    b0 = build_prompts(images, masks0, is_interp, instance, camera, PromptConfig(clip_size=16, min_mask_pixels=0))
    assert b0.dropped_camera.tolist() == [0] and b0.camera.tolist() == [1, 2, 3, 4]


def test_prompt_batch_flags_carried_exactly():
    images, masks, is_interp, instance, camera = _views()
    cfg = PromptConfig(kind="crop", multi_level=True, levels=3, clip_size=16, drop_occluded_views=True)
    b = build_prompts(images, masks, is_interp, instance, camera, cfg)
    assert len(b) == 12 and b.images.shape == (12, 3, 16, 16)
    assert b.camera.tolist() == [0, 0, 0, 1, 1, 1, 3, 3, 3, 4, 4, 4]
    assert b.is_interpolated.tolist() == [False] * 3 + [True] * 6 + [False] * 3
    assert b.instance.tolist() == [4] * 6 + [9] * 6
    assert b.level.tolist() == [0, 1, 2] * 4
    assert b.kind.tolist() == [KIND_CROP] * 12
    # the level images are the multi-level crops of the view's own image
    boxes = multi_level_boxes(torch.tensor([[30, 20, 70, 50]]), 80, 60, 3)
    assert torch.allclose(b.images[3:6], crop_and_resize(images[1:2], boxes, 16))
    # per-instance selection and concatenation keep the flags
    b9 = b.for_instance(9)
    assert b9.camera.tolist() == [3, 3, 3, 4, 4, 4] and b9.is_interpolated.tolist() == [True] * 3 + [False] * 3
    cat = PromptBatch.cat([b, b9])
    assert len(cat) == 18 and cat.is_interpolated[12:].tolist() == b9.is_interpolated.tolist()
    assert cat.num_dropped == 1 and b9.num_dropped == 0 and b.for_instance(4).num_dropped == 1
    # the paper's protocol keeps the 9-pixel interpolated view 2: three more crops, in view order
    paper = PromptConfig(kind="crop", multi_level=True, clip_size=16)
    d = build_prompts(images, masks, is_interp, instance, camera, paper)
    assert d.camera.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4] and d.num_dropped == 0
    assert torch.equal(d.images[d.camera != 2], b.images)


def test_segmented_gaussian_and_blur_prompts():
    images, masks, is_interp, instance, camera = _views()
    H, W = images.shape[1:3]
    obj = torch.tensor(SEGMENTED_BACKGROUND).expand(5, H, W, 3).clone()
    colour = torch.tensor([0.9, 0.1, 0.2])
    obj[masks] = colour  # the object-only render: the object's colour on the eval background
    cfg = PromptConfig(kind="segmented-gaussian", multi_level=True, clip_size=16, drop_occluded_views=True)
    b = build_prompts(images, masks, is_interp, instance, camera, cfg, object_images=obj)
    # reference views: dataset image, multi-level crops; interpolated: one object-only crop each
    assert b.camera.tolist() == [0, 0, 0, 1, 3, 4, 4, 4]
    assert b.kind.tolist() == [KIND_CROP] * 3 + [KIND_SEGMENTED] * 2 + [KIND_CROP] * 3
    assert b.level.tolist() == [0, 1, 2, 0, 0, 0, 1, 2]
    assert b.is_interpolated.tolist() == [False] * 3 + [True] * 2 + [False] * 3
    seg = b.images[b.kind == KIND_SEGMENTED]
    assert torch.allclose(seg, colour.view(1, 3, 1, 1).expand_as(seg), atol=1e-6)  # cropped on the mask box
    assert torch.allclose(b.images[0], crop_and_resize(images[:1], torch.tensor([[10, 10, 40, 30]]), 16)[0])
    # the object's own silhouette widens the segmented-Gaussian box
    sil = masks.clone()
    sil[1, 20:50, 20:30] = True
    b2 = build_prompts(images, masks, is_interp, instance, camera, cfg, object_images=obj, object_masks=sil)
    exp = crop_and_resize(obj[1:2], torch.tensor([[20, 20, 70, 50]]), 16)[0]
    assert torch.allclose(b2.images[3], exp)
    with pytest.raises(ValueError, match="object_images"):
        build_prompts(images, masks, is_interp, instance, camera, cfg)

    # blur: the closed mask, blurred outside, square crop around the box
    cfg_b = PromptConfig(kind="blur", clip_size=16, drop_occluded_views=True)
    bb = build_prompts(images, masks, is_interp, instance, camera, cfg_b)
    assert bb.kind.tolist() == [KIND_CROP, KIND_BLUR, KIND_BLUR, KIND_CROP]
    blurred = blur_reverse_mask(images[1:2], close_mask(masks[1:2], 5), 41, 5.0)
    sq = blur_crop_boxes(torch.tensor([[30, 20, 70, 50]]), W, H)
    assert sq.tolist() == [[21, 6, 78, 60]]  # side int(40 / 0.7) = 57, clamped at the bottom
    assert torch.allclose(bb.images[1], crop_and_resize(blurred, sq, 16)[0])
    # reference views blurred too when asked
    cfg_rb = PromptConfig(kind="blur", reference_kind="blur", clip_size=16, drop_occluded_views=True)
    bbr = build_prompts(images, masks, is_interp, instance, camera, cfg_rb)
    assert bbr.kind.tolist() == [KIND_BLUR] * 4


def test_blur_prompts_on_patches_equal_full_image_blur():
    # build_prompts blurs only the square plus a margin; the result must be that of blurring the whole image
    g = torch.Generator().manual_seed(5)
    H, W = 160, 200
    images = torch.rand(4, H, W, 3, generator=g)
    masks = _rect_mask(
        4, H, W, [[(90, 70, 110, 85)], [(0, 0, 30, 12)], [(150, 120, 200, 160)], [(20, 40, 180, 120)]]
    )
    masks[0, 76, 100] = False  # a hole, closed
    cfg = PromptConfig(kind="blur", reference_kind="blur", clip_size=24)
    b = build_prompts(images, masks, torch.ones(4, dtype=torch.bool), torch.zeros(4), torch.arange(4), cfg)
    boxes, _ = mask_boxes(masks)
    full = blur_reverse_mask(images, close_mask(masks, 5), 41, 5.0)
    ref = crop_and_resize(full, blur_crop_boxes(boxes, W, H), 24)
    assert torch.allclose(b.images, ref, atol=1e-6, rtol=0)
    tiny = PromptConfig(kind="blur", clip_size=24, max_chunk_bytes=1)  # one view per chunk
    b1 = build_prompts(images, masks, torch.ones(4, dtype=torch.bool), torch.zeros(4), torch.arange(4), tiny)
    assert torch.allclose(b1.images, ref, atol=1e-6, rtol=0)


def test_no_views_and_config_validation():
    images, masks, is_interp, instance, camera = _views()
    masks[:] = False
    b = build_prompts(images, masks, is_interp, instance, camera, PromptConfig(clip_size=16))
    assert len(b) == 0 and b.images.shape == (0, 3, 16, 16) and b.num_dropped == 5
    with pytest.raises(ValueError):
        PromptConfig(kind="sam")
    with pytest.raises(ValueError):
        PromptConfig(blur_kernel=40)
    with pytest.raises(ValueError):
        PromptConfig(reference_kind="segmented-gaussian")


def test_background_matches_model():
    from nvsmask3d.model import EVAL_BACKGROUND

    assert tuple(SEGMENTED_BACKGROUND) == tuple(EVAL_BACKGROUND)
    assert PromptConfig().background == tuple(EVAL_BACKGROUND)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cpu_gpu_agree():
    images, masks, is_interp, instance, camera = _views()
    obj = images.flip(0).contiguous()
    for kind in ("crop", "blur", "segmented-gaussian"):
        cfg = PromptConfig(kind=kind, multi_level=True, clip_size=32)
        a = build_prompts(images, masks, is_interp, instance, camera, cfg, object_images=obj)
        g = build_prompts(
            images.cuda(), masks.cuda(), is_interp.cuda(), instance.cuda(), camera.cuda(), cfg, object_images=obj.cuda()
        )
        assert g.images.device.type == "cuda"
        for name in ("is_interpolated", "instance", "camera", "level", "kind", "dropped_camera"):
            assert torch.equal(getattr(a, name), getattr(g, name).cpu()), (kind, name)
        assert torch.allclose(a.images, g.images.cpu(), atol=1e-4), kind


def test_center_crop_input_is_the_centred_square_of_the_crop():
    """--clip-input center-crop: an 8x4 box becomes its centred 4x4 square (offset (8 - 4) // 2 = 2), resized
    like any crop; a 5x2 box its 2x2 square at offset (5 - 2) // 2 = 1; a square box is left as it is."""
    from nvsmask3d.nvs.prompts.crops import center_square_boxes

    gen = torch.Generator().manual_seed(3)
    images = torch.rand((2, 10, 12, 3), generator=gen)
    boxes = torch.tensor([[1, 3, 9, 7], [4, 0, 9, 2]])
    manual = torch.tensor([[3, 3, 7, 7], [5, 0, 7, 2]])
    assert center_square_boxes(boxes).tolist() == manual.tolist()
    assert center_square_boxes(torch.tensor([[2, 2, 5, 5]])).tolist() == [[2, 2, 5, 5]]
    centred = crop_and_resize(images, boxes, 4, clip_input="center-crop")
    assert torch.equal(centred, crop_and_resize(images, manual, 4))
    # the 4x4 square at output size 4 is the pixels themselves
    assert torch.equal(centred[0], images[0, 3:7, 3:7].permute(2, 0, 1))
    with pytest.raises(ValueError, match="clip_input must be"):
        crop_and_resize(images, boxes, 4, clip_input="pad")


def test_center_crop_reaches_every_prompt_kind():
    """PromptConfig.clip_input cuts crop, blur and segmented-Gaussian prompts alike."""
    V, H, W = 3, 12, 16
    gen = torch.Generator().manual_seed(5)
    images = torch.rand((V, H, W, 3), generator=gen)
    masks = torch.zeros((V, H, W), dtype=torch.bool)
    masks[:, 4:8, 2:14] = True  # a wide object: 12 x 4
    interp = torch.tensor([False, True, True])
    args = (images, masks, interp, torch.zeros(V, dtype=torch.long), torch.arange(V))
    for kind in ("crop", "blur", "segmented-gaussian"):
        stretch = build_prompts(*args, PromptConfig(kind=kind, clip_size=8), object_images=images)
        centre = build_prompts(*args, PromptConfig(kind=kind, clip_size=8, clip_input="center-crop"),
                               object_images=images)
        assert stretch.images.shape == centre.images.shape
        assert not torch.equal(stretch.images[1], centre.images[1]), kind
    crop = build_prompts(*args, PromptConfig(kind="crop", clip_size=4, clip_input="center-crop"))
    assert torch.equal(crop.images[0], images[0, 4:8, 6:10].permute(2, 0, 1))  # box x 2..14 → square x 6..10
    with pytest.raises(ValueError, match="clip_input"):
        PromptConfig(clip_input="pad")


@pytest.mark.parametrize("kind", ["crop", "blur"])
@pytest.mark.parametrize("multi_level", [False, True])
def test_prompts_from_indexed_uint8_images_equal_those_of_float_copies(kind: str, multi_level: bool) -> None:
    """Reference views cropped straight from shared uint8 images (``image_index``; only the crops converted) give
    bit-equal prompts to views each holding its own float copy (``image.float() / 255``)."""
    from nvsmask3d.nvs.prompts import PromptConfig, build_prompts

    g = torch.Generator().manual_seed(0)
    H, W = 40, 56
    stack = (torch.rand(4, H, W, 3, generator=g) * 255).to(torch.uint8)
    index = torch.tensor([0, 2, 2, 1, 3, 0, 1])
    masks = torch.zeros(7, H, W, dtype=torch.bool)
    for v, (y0, x0, h, w) in enumerate([(3, 4, 10, 20), (0, 0, 40, 56), (20, 30, 15, 20), (5, 5, 2, 2),
                                        (30, 1, 9, 50), (10, 10, 25, 8), (0, 40, 12, 16)]):
        masks[v, y0 : y0 + h, x0 : x0 + w] = torch.rand(h, w, generator=g) < 0.8
    is_interp = torch.zeros(7, dtype=torch.bool)
    ids = torch.arange(7)
    cfg = PromptConfig(kind="crop", reference_kind=kind, multi_level=multi_level, clip_size=24, min_mask_pixels=5)
    got = build_prompts(stack, masks, is_interp, ids // 2, ids, cfg, image_index=index)
    ref = build_prompts(stack[index].float() / 255.0, masks, is_interp, ids // 2, ids, cfg)
    assert len(ref) > 0 and ref.num_dropped == 1  # the 2x2 view
    for name in ref.__dataclass_fields__:
        assert torch.equal(getattr(got, name), getattr(ref, name)), name
