"""The prompt-kind table: its keys are the command-line choices, each record says exactly which renders the views
stage makes and which images the prompts show, and the benchmark's tables print the records' names."""

from __future__ import annotations

import typing
from dataclasses import replace

import pytest
import torch

from nvsmask3d.eval import labelling
from nvsmask3d.nvs.cameras import project_points
from nvsmask3d.nvs.prompts import (
    KIND_BLUR,
    KIND_CROP,
    KIND_SEGMENTED,
    PROMPT_KINDS,
    SEGMENTED_BACKGROUND,
    PromptConfig,
    ReferenceKind,
    kind_code,
    object_pixel_masks,
    prompt_kind,
)
from nvsmask3d.nvs.views import SceneCameras, ViewsConfig, build_view_prompts, select_views
from nvsmask3d.nvs.visibility import VisibilityConfig
from nvsmask3d.settings.prompt_kinds import PromptKind

RED = torch.tensor([1.0, 0.0, 0.0])
SCENE_GREY = 0.5
DATASET_GREY = 200 / 255


def test_table_keys_are_the_cli_choices() -> None:
    assert typing.get_args(PromptKind) == ("crop", "blur", "segmented-gaussian")
    assert tuple(PROMPT_KINDS) == typing.get_args(PromptKind)
    assert typing.get_type_hints(labelling.EvalConfig)["prompt"] == typing.Optional[PromptKind]  # None: the protocol's
    from nvsmask3d.scripts import prompts as prompts_script

    # nvsmask3d prompts takes its prompt option from EvalConfig (one definition of every setting)
    assert typing.get_type_hints(prompts_script.Prompts, globalns=vars(prompts_script))["settings"] is labelling.EvalConfig
    assert typing.get_type_hints(PromptConfig)["kind"] == PromptKind
    # Reference views take exactly the kinds defined on a dataset image.
    assert typing.get_args(ReferenceKind) == tuple(k for k, s in PROMPT_KINDS.items() if s.dataset_image)
    assert typing.get_args(ReferenceKind) == ("crop", "blur")
    assert typing.get_type_hints(PromptConfig)["reference_kind"] == ReferenceKind


def test_records_keys_codes_and_names() -> None:
    assert [s.key for s in PROMPT_KINDS.values()] == list(PROMPT_KINDS)
    assert [s.code for s in PROMPT_KINDS.values()] == [0, 1, 2]
    assert (KIND_CROP, KIND_BLUR, KIND_SEGMENTED) == (0, 1, 2)
    assert [kind_code(k) for k in PROMPT_KINDS] == [0, 1, 2]
    assert [s.title for s in PROMPT_KINDS.values()] == ["Cropping", "Blur Reverse Mask", "Segmented Gaussian"]
    assert [(s.scene_rgb, s.object_render, s.dataset_image) for s in PROMPT_KINDS.values()] == [
        (True, False, True), (True, False, True), (False, True, False)]
    assert PromptConfig(kind="blur").spec is PROMPT_KINDS["blur"]
    with pytest.raises(ValueError, match="^prompt kind must be one of crop, blur, segmented-gaussian, got 'sam'$"):
        prompt_kind("sam")


@pytest.mark.parametrize("kind", list(PROMPT_KINDS))
def test_reference_kind_allowed_only_on_dataset_images(kind) -> None:
    if PROMPT_KINDS[kind].dataset_image:
        assert PromptConfig(reference_kind=kind).reference_kind == kind
    else:
        with pytest.raises(ValueError, match="^PromptConfig.reference_kind must be 'crop' or 'blur', got "):
            PromptConfig(reference_kind=kind)


class _CountingRenderer:
    """A RenderFn recording every call as ("scene" | "object", depth_only): the scene is a uniform grey wall 2 m
    away, the object-only render the object's projected points in red on the segmented background."""

    def __init__(self, points: torch.Tensor) -> None:
        self.points = points
        self.calls = []

    def __call__(self, c2w, K, width, height, point_mask=None, /, *, depth_only=False):
        C = c2w.shape[0]
        self.calls.append(("scene" if point_mask is None else "object", depth_only))
        if point_mask is None:
            depth, alpha = torch.full((C, height, width, 1), 2.0), torch.ones(C, height, width, 1)
            rgb = torch.full((C, height, width, 3), SCENE_GREY)
        else:
            uv, z = project_points(self.points[point_mask], c2w, K)
            covered = object_pixel_masks(uv, z > 0, height, width)[..., None]
            alpha, depth = covered.float() * 0.9, covered.float() * 3.0
            rgb = torch.where(covered, RED, torch.tensor(SEGMENTED_BACKGROUND))
        out = {"depth": depth, "alpha": alpha}
        if not depth_only:
            out["rgb"] = rgb
        return out


def _tiny_scene(W: int = 16, H: int = 12):
    """A 7 x 7 grid of object points on z = 0 (x, y in ±0.3 m, a few pixels wide) seen by two dataset cameras
    3 m away; one interpolated view between them."""
    g = torch.linspace(-0.3, 0.3, 7)
    points = torch.stack(torch.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    points = torch.cat([points, torch.zeros(points.shape[0], 1)], 1)
    c2w = torch.eye(4)[:3].repeat(2, 1, 1)
    c2w[:, 0, 3] = torch.tensor([-1.0, 1.0])
    c2w[:, 2, 3] = 3.0
    K = torch.tensor([[20.0, 0.0, W / 2], [0.0, 20.0, H / 2], [0.0, 0.0, 1.0]]).repeat(2, 1, 1)
    scene = SceneCameras(points, c2w, K, (W, H), torch.full((2, H, W), 3.0))
    return scene, torch.ones(1, points.shape[0], dtype=torch.bool)


def _run(kind, *, drop=False, occlusion="object-render", batched=True, window_renders=False, reference_kind="crop"):
    scene, masks = _tiny_scene()
    loaded = []

    def load_image(c: int) -> torch.Tensor:
        loaded.append(c)
        return torch.full((12, 16, 3), 200, dtype=torch.uint8)

    cfg = ViewsConfig(
        visibility=VisibilityConfig(delta=0.05, top_k=2), n_interp=1, batched=batched, window_renders=window_renders,
        prompts=PromptConfig(kind=kind, reference_kind=reference_kind, clip_size=8, drop_occluded_views=drop,
                             occlusion=occlusion, min_mask_pixels=1),
    )
    views = select_views(scene, masks, cfg)
    assert views.top_k.valid.tolist() == [[True, True]] and views.interpolated.poses.shape[0] == 1
    render = _CountingRenderer(scene.points)
    batch = build_view_prompts(scene, masks, views, render, load_image, cfg, progress=False)
    return batch, render.calls, sorted(set(loaded))


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("kind", list(PROMPT_KINDS))
def test_paper_protocol_renders_what_the_record_says(kind, batched) -> None:
    """Without drop_occluded_views the interpolated view needs only its prompt's own render: one colour render of
    the full scene for kinds with scene_rgb, one of the object alone for kinds with object_render."""
    spec = PROMPT_KINDS[kind]
    batch, calls, loaded = _run(kind, batched=batched)
    assert sorted(calls) == sorted([("scene", False)] * spec.scene_rgb + [("object", False)] * spec.object_render)
    assert loaded == [0, 1]  # the reference views' dataset images
    assert batch.is_interpolated.tolist() == [False, False, True] and batch.num_dropped == 0
    assert batch.kind.tolist() == [KIND_CROP, KIND_CROP, spec.code]
    assert torch.allclose(batch.images[:2], torch.full((2, 3, 8, 8), DATASET_GREY), atol=1e-6)
    shown = torch.full((3, 8, 8), SCENE_GREY) if spec.scene_rgb else RED.view(3, 1, 1).expand(3, 8, 8)
    assert torch.allclose(batch.images[2], shown, atol=1e-6)


@pytest.mark.parametrize("occlusion", ["object-render", "points"])
@pytest.mark.parametrize("kind", list(PROMPT_KINDS))
def test_occlusion_test_adds_depth_renders(kind, occlusion) -> None:
    """With drop_occluded_views the full scene is always rendered for its depth (with colours only for kinds with
    scene_rgb), and the object alone whenever the record or the 'object-render' rule reads it."""
    spec = PROMPT_KINDS[kind]
    _, calls, _ = _run(kind, drop=True, occlusion=occlusion)
    objects = spec.object_render or occlusion == "object-render"
    assert sorted(calls) == sorted([("scene", not spec.scene_rgb)] + [("object", False)] * objects)


@pytest.mark.parametrize("kind", list(PROMPT_KINDS))
def test_windowed_scene_renders_only_for_kinds_without_scene_colours(kind) -> None:
    """window_renders renders the scene's depth inside the object's window (a smaller frame) only where no prompt
    reads the scene's colours."""
    spec = PROMPT_KINDS[kind]
    scene, masks = _tiny_scene(64, 48)  # larger than the 16-pixel window grid around the object
    cfg = ViewsConfig(visibility=VisibilityConfig(delta=0.05, top_k=2), n_interp=1, window_renders=True,
                      prompts=PromptConfig(kind=kind, clip_size=8, drop_occluded_views=True))
    views = select_views(scene, masks, cfg)
    sizes = []
    render = _CountingRenderer(scene.points)

    def sized(c2w, K, width, height, point_mask=None, /, *, depth_only=False):
        if point_mask is None:
            sizes.append((width, height, depth_only))
        return render(c2w, K, width, height, point_mask, depth_only=depth_only)

    build_view_prompts(scene, masks, views, sized, lambda c: torch.zeros(48, 64, 3), cfg, progress=False)
    # With colours: the whole frame. Without: only the object's window (pixels 30..34 → the tiles 16..48, 16..32).
    assert sizes == [(64, 48, False)] if spec.scene_rgb else [(32, 16, True)]


@pytest.mark.parametrize("kind", [k for k, s in PROMPT_KINDS.items() if s.dataset_image])
def test_reference_views_use_the_dataset_image(kind) -> None:
    batch, _, loaded = _run("segmented-gaussian", reference_kind=kind)
    assert loaded == [0, 1]
    assert batch.kind.tolist() == [PROMPT_KINDS[kind].code] * 2 + [KIND_SEGMENTED]
    assert torch.allclose(batch.images[:2], torch.full((2, 3, 8, 8), DATASET_GREY), atol=1e-6)


def test_benchmark_table_names_come_from_the_records(monkeypatch) -> None:
    from nvsmask3d.benchmark.grid import PRESETS

    def names():
        return [(o["prompt"], dict(row.cells)["Visual prompt"]) for o, row in PRESETS["table2"]()]

    assert names() == [("crop", "Cropping"), ("crop", "Cropping"), ("blur", "Blur Reverse Mask"),
                       ("segmented-gaussian", "Segmented Gaussian")]
    monkeypatch.setitem(PROMPT_KINDS, "blur", replace(PROMPT_KINDS["blur"], title="Blurred"))
    assert [n for _, n in names()] == ["Cropping", "Cropping", "Blurred", "Segmented Gaussian"]
