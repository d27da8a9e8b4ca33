"""The masks of interpolated (rendered) views: the paper's unoccluded masks, or occlusion-aware ones.

Which mask a view gets is ``PromptConfig.drop_occluded_views`` (docs/method.md#prompts):

* off (the paper's protocol, default): the object whatever stands in front of it. Segmented-Gaussian views use the
  object's silhouette in the object-only render (object_alpha > ``alpha_threshold``); crop and blur views use the
  projected 3D mask, the pixels of the object's points in front of the camera and inside the image. A view is kept
  whenever this mask has one pixel.
* on: occlusion-aware masks, by ``PromptConfig.occlusion``, and views below ``min_mask_pixels`` dropped:

  - "object-render" (default): pixel p is the object's iff object_alpha(p) > 0.5 and
    object_depth(p) ≤ scene_depth(p) + tol(scene_depth(p)), from an object-only render and a full-scene render at
    the same pose. The more robust rule: the mask is dense and exactly the silhouette the render shows (no holes
    from sparse points, no dependence on point density or distance, so ``min_mask_pixels`` means the same thing
    near and far), and it compares like with like (expected depths of the same Gaussians), so a surface is never
    "occluded by itself" by the spread of its own Gaussians. Its cost is one object-only render per view, which
    the segmented-Gaussian prompt needs anyway.
  - "points": project the object's points; a point is visible iff inside the image, z > 0,
    scene_alpha(floor(v), floor(u)) > 0.5 and z ≤ scene_depth + tol(scene_depth). No extra render, but the mask
    is as sparse as the points (then closed only for blur prompts).

  The tolerance is tol(d) = max(abs_tol, rel_tol·d) with abs_tol = 5 cm and rel_tol = 5 %: absolute near the
  camera (Gaussians have a few-cm extent whatever the distance), relative far away (rendered depth errors grow
  with distance).
"""

from __future__ import annotations

from typing import Optional

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from nvsmask3d.nvs.prompts.config import PromptConfig
from nvsmask3d.nvs.prompts.masks import object_pixel_masks, pixel_index, view_maps


def _tolerance(d: Tensor, rel_tol: float, abs_tol: float) -> Tensor:
    """tol(d) = max(abs_tol, rel_tol·d)."""
    return torch.clamp(d * float(rel_tol), min=float(abs_tol))


def visible_in_render(
    uv: Float[Tensor, "v n 2"],
    z: Float[Tensor, "v n"],
    scene_depth: Float[Tensor, "v h w"],
    scene_alpha: Float[Tensor, "v h w"],
    *,
    rel_tol: float = 0.05,
    abs_tol: float = 0.05,
    alpha_threshold: float = 0.5,
) -> Bool[Tensor, "v n"]:
    """Occlusion test of projected points against a full-scene render ('points' rule).

    Point (u, v, z) is visible iff it is inside the image, z > 0, and at pixel (floor(v), floor(u)) the scene alpha
    is > ``alpha_threshold`` and z <= d + max(abs_tol, rel_tol·d), d the rendered (expected) depth.

    Args:
        uv, z: [V, n] projections of the object's points into the V rendered views.
        scene_depth, scene_alpha: [V, H, W] (or [V, H, W, 1]) full-scene render.

    Returns:
        [V, n] bool.
    """
    d = view_maps(scene_depth, "scene_depth")
    a = view_maps(scene_alpha, "scene_alpha")
    V, H, W = d.shape
    assert a.shape == d.shape, (tuple(a.shape), tuple(d.shape))
    assert uv.shape[0] == V and uv.shape[-1] == 2 and z.shape == uv.shape[:2], (tuple(uv.shape), tuple(z.shape))
    inside, flat = pixel_index(uv, H, W, z > 0)
    ds = d.reshape(-1)[flat].to(z.dtype)
    al = a.reshape(-1)[flat]
    return inside & (al > alpha_threshold) & (z <= ds + _tolerance(ds, rel_tol, abs_tol))


def object_render_masks(
    object_alpha: Float[Tensor, "v h w"],
    object_depth: Float[Tensor, "v h w"],
    scene_depth: Float[Tensor, "v h w"],
    *,
    rel_tol: float = 0.05,
    abs_tol: float = 0.05,
    alpha_threshold: float = 0.5,
) -> Bool[Tensor, "v h w"]:
    """Occlusion-aware object pixel masks from an object-only render ('object-render' rule).

    Pixel p belongs to the visible object iff object_alpha(p) > ``alpha_threshold``, object_depth(p) > 0 and
    object_depth(p) <= scene_depth(p) + max(abs_tol, rel_tol·scene_depth(p)). (Alpha of the full scene is at least
    the object's, so no scene-alpha test is needed.)

    Args:
        object_alpha, object_depth: [V, H, W] (or [V, H, W, 1]) render of the object's Gaussians only.
        scene_depth: [V, H, W] (or [V, H, W, 1]) render of the whole scene at the same cameras.

    Returns:
        [V, H, W] bool.
    """
    oa = view_maps(object_alpha, "object_alpha")
    od = view_maps(object_depth, "object_depth")
    sd = view_maps(scene_depth, "scene_depth").to(od.dtype)
    assert oa.shape == od.shape == sd.shape, (tuple(oa.shape), tuple(od.shape), tuple(sd.shape))
    return (oa > alpha_threshold) & (od > 0) & (od <= sd + _tolerance(sd, rel_tol, abs_tol))


def interpolated_view_masks(
    config: PromptConfig,
    *,
    scene_depth: Float[Tensor, "v h w"],
    scene_alpha: Optional[Float[Tensor, "v h w"]] = None,
    object_alpha: Optional[Float[Tensor, "v h w"]] = None,
    object_depth: Optional[Float[Tensor, "v h w"]] = None,
    uv: Optional[Float[Tensor, "v n 2"]] = None,
    z: Optional[Float[Tensor, "v n"]] = None,
) -> Bool[Tensor, "v h w"]:
    """Occlusion-aware object pixel masks of rendered views, by ``config.occlusion`` (the masks of
    ``drop_occluded_views``; :func:`interpolated_prompt_masks` picks between these and the paper's).

    'object-render' needs object_alpha, object_depth and scene_depth; 'points' needs uv, z (the object's points
    projected into the views), scene_depth and scene_alpha. See the module docstring for the choice.
    """
    kw = dict(
        rel_tol=config.occlusion_rel_tol, abs_tol=config.occlusion_abs_tol, alpha_threshold=config.alpha_threshold
    )
    if config.occlusion == "object-render":
        if object_alpha is None or object_depth is None:
            raise ValueError("occlusion='object-render' needs the object-only render's alpha and depth")
        return object_render_masks(object_alpha, object_depth, scene_depth, **kw)
    if uv is None or z is None or scene_alpha is None:
        raise ValueError("occlusion='points' needs the projected points (uv, z) and the scene render's alpha")
    d = view_maps(scene_depth, "scene_depth")
    visible = visible_in_render(uv, z, d, scene_alpha, **kw)
    return object_pixel_masks(uv, visible, d.shape[1], d.shape[2])


def object_silhouettes(object_alpha: Float[Tensor, "v h w"], alpha_threshold: float = 0.5) -> Bool[Tensor, "v h w"]:
    """The object's pixels in its object-only render, whatever stands in front of it: object_alpha > threshold.

    Args:
        object_alpha: [V, H, W] (or [V, H, W, 1]) alpha of the render of the object's Gaussians only.

    Returns:
        [V, H, W] bool.
    """
    return view_maps(object_alpha, "object_alpha") > alpha_threshold


def projected_object_masks(
    uv: Float[Tensor, "v n 2"], z: Float[Tensor, "v n"], H: int, W: int
) -> Bool[Tensor, "v h w"]:
    """The projected 3D mask, no occlusion test: the pixels of the object's points in front of the camera (z > 0)
    and inside the image.

    Args:
        uv, z: [V, n] projections of the object's points into the V views.
        H, W: image size.

    Returns:
        [V, H, W] bool.
    """
    assert z.shape == uv.shape[:2], (tuple(uv.shape), tuple(z.shape))
    return object_pixel_masks(uv, z > 0, H, W)


def interpolated_prompt_masks(
    config: PromptConfig,
    *,
    H: int,
    W: int,
    object_alpha: Optional[Float[Tensor, "v h w"]] = None,
    object_depth: Optional[Float[Tensor, "v h w"]] = None,
    scene_depth: Optional[Float[Tensor, "v h w"]] = None,
    scene_alpha: Optional[Float[Tensor, "v h w"]] = None,
    uv: Optional[Float[Tensor, "v n 2"]] = None,
    z: Optional[Float[Tensor, "v n"]] = None,
) -> Bool[Tensor, "v h w"]:
    """The mask of every interpolated view's prompt (its crop box, blur mask and drop decision).

    With ``config.drop_occluded_views``: :func:`interpolated_view_masks` (occlusion-aware; needs the full-scene
    render). Otherwise the paper's masks: :func:`object_silhouettes` of ``object_alpha`` for the kinds made from
    the object-only render (``PromptKindSpec.object_render``: 'segmented-gaussian'), :func:`projected_object_masks`
    of ``uv``, ``z`` for the others ('crop' and 'blur'; no full-scene render needed for the mask).
    """
    if config.drop_occluded_views:
        if scene_depth is None:
            raise ValueError("drop_occluded_views needs the full-scene render's depth")
        return interpolated_view_masks(
            config, scene_depth=scene_depth, scene_alpha=scene_alpha, object_alpha=object_alpha,
            object_depth=object_depth, uv=uv, z=z,
        )
    if config.spec.object_render:  # the prompt shows the object-only render: its mask is the silhouette there
        if object_alpha is None:
            raise ValueError("segmented-Gaussian views need the object-only render's alpha")
        return object_silhouettes(object_alpha, config.alpha_threshold)
    if uv is None or z is None:
        raise ValueError(f"{config.kind!r} views need the object's projected points (uv, z)")
    return projected_object_masks(uv, z, H, W)
