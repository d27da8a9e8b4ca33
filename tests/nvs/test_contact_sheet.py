"""Tests for nvsmask3d.nvs.contact_sheet: layout, content, atomic PNG writing."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
import torch

from nvsmask3d.nvs import contact_sheet as cs
from nvsmask3d.nvs.contact_sheet import contact_sheet_size, save_contact_sheet, save_contact_sheets
from nvsmask3d.nvs.prompts import KIND_CROP, KIND_SEGMENTED, PromptBatch, PromptConfig, build_prompts

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _batch() -> PromptBatch:
    """Instance 7: 9 reference crops (3 views x 3 levels), 4 interpolated crops, 12 segmented-Gaussian renders;
    instance 8: 2 reference crops; one dropped interpolated view of instance 7. Tile i has colour i / 40."""
    rows = (
        [(7, False, KIND_CROP, cam, lvl) for cam in range(3) for lvl in range(3)]
        + [(7, True, KIND_CROP, 10 + i, 0) for i in range(4)]
        + [(7, True, KIND_SEGMENTED, 20 + i, 0) for i in range(12)]
        + [(8, False, KIND_CROP, 5, 0), (8, False, KIND_CROP, 6, 0)]
    )
    n = len(rows)
    images = torch.arange(n, dtype=torch.float32).div(40).view(n, 1, 1, 1).expand(n, 3, 32, 32).clone()
    images[:, 2] = 0.0  # blue channel off, so BGR order is checked
    return PromptBatch(
        images=images,
        instance=torch.tensor([r[0] for r in rows]),
        is_interpolated=torch.tensor([r[1] for r in rows]),
        kind=torch.tensor([r[2] for r in rows]),
        camera=torch.tensor([r[3] for r in rows]),
        level=torch.tensor([r[4] for r in rows]),
        dropped_instance=torch.tensor([7]),
        dropped_camera=torch.tensor([99]),
        dropped_is_interpolated=torch.tensor([True]),
    )


def test_layout_size_by_hand():
    # cols = 10, width = 2*8 + 10*160 + 9*4; lines = title + 1 label + counts
    # sections: 9 tiles (1 row), 4 tiles (1 row), 12 tiles (2 rows)
    w = 16 + 1600 + 36
    h = 16 + 3 * 22 + (4 + 20 + 176) + (4 + 20 + 176) + (4 + 20 + 2 * 176 + 4)
    assert contact_sheet_size([9, 4, 12], 1) == (h, w) == (862, 1652)
    assert contact_sheet_size([], 0) == (16 + 2 * 22 + 22, 480)
    assert contact_sheet_size([2], 0) == (16 + 44 + 200, 480)  # narrow sheets keep the minimum width


def test_contact_sheet_png_layout_and_tiles(tmp_path):
    b = _batch()
    path = save_contact_sheet(tmp_path / "sheets" / "p7.png", b, 7, "room0", ["predicted: chair (0.83)"])
    assert path.exists()
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (862, 1652, 3)
    # first reference tile (colour 0) at (PAD + 3 lines + GAP + HEADER, PAD); tile i is (R, G, B) = (i/40, i/40, 0)
    y0 = 8 + 3 * 22 + 4 + 20
    tile0 = img[y0 : y0 + 160, 8 : 8 + 160]
    assert (tile0 == 0).all()
    second = img[y0 : y0 + 160, 8 + 164 : 8 + 164 + 160].astype(int)  # prompt 1: 1/40 -> 6
    expect = round(255 / 40)
    assert (second[..., 2] == expect).all() and (second[..., 1] == expect).all() and (second[..., 0] == 0).all()
    # first segmented-Gaussian tile: prompt 13 (colour 13/40), after the reference and interpolated sections
    ys = y0 + 176 + 4 + 20 + 176 + 4 + 20
    seg = img[ys : ys + 160, 8 : 8 + 160].astype(int)
    assert (seg[..., 2] == round(13 / 40 * 255)).all() and (seg[..., 0] == 0).all()
    # second row of the segmented section starts after one tile + caption + gap: prompt 13 + 10
    ys2 = ys + 176 + 4
    seg2 = img[ys2 : ys2 + 160, 8 : 8 + 160].astype(int)
    assert (seg2[..., 1] == round(23 / 40 * 255)).all()
    # captions and the title are drawn (dark pixels in the caption strip and title band)
    assert (img[y0 + 160 : y0 + 176, 8:168] < 100).any()
    assert (img[8:30, 8:400] < 100).any()


def test_contact_sheet_other_instance_and_empty(tmp_path):
    b = _batch()
    img = cv2.imread(str(save_contact_sheet(tmp_path / "p8.png", b, 8, "")), cv2.IMREAD_COLOR)
    assert img.shape == (16 + 2 * 22 + 200, 480, 3)
    # an instance with no prompts (all views dropped) still gets a sheet
    empty = save_contact_sheet(tmp_path / "p3.png", b, 3, "nothing")
    assert cv2.imread(str(empty)).shape == (16 + 3 * 22, 480, 3)
    out = save_contact_sheets(tmp_path / "all", b)
    assert sorted(out) == [7, 8]
    assert sorted(p.name for p in (tmp_path / "all").iterdir()) == ["proposal_0007.png", "proposal_0008.png"]


def test_contact_sheet_from_built_prompts(tmp_path):
    H, W = 48, 64
    images = torch.rand(4, H, W, 3)
    masks = torch.zeros(4, H, W, dtype=torch.bool)
    masks[:, 10:30, 20:50] = True
    is_interp = torch.tensor([False, False, True, True])
    cfg = PromptConfig(kind="segmented-gaussian", multi_level=True, clip_size=40)
    b = build_prompts(images, masks, is_interp, torch.zeros(4), torch.arange(4), cfg, object_images=images)
    img = cv2.imread(str(save_contact_sheet(tmp_path / "s.png", b, 0, "demo", ["label: box"])))
    assert img.shape == contact_sheet_size([6, 2], 1) + (3,)


def test_contact_sheet_write_is_atomic(tmp_path, monkeypatch):
    b = _batch()
    path = tmp_path / "p7.png"
    path.write_bytes(b"old contents")

    def fail_replace(src, dst):
        raise OSError("disk full")

    import nvsmask3d.data.io as dio

    monkeypatch.setattr(dio.os, "replace", fail_replace)  # the atomic writer the sheets use
    with pytest.raises(OSError, match="disk full"):
        save_contact_sheet(path, b, 7, "x")
    assert path.read_bytes() == b"old contents"  # the old file is untouched
    assert os.listdir(tmp_path) == ["p7.png"]  # and the temporary file is gone
    monkeypatch.undo()

    def fail_encode(ext, img):
        raise RuntimeError("encoder crashed")

    monkeypatch.setattr(cs.cv2, "imencode", fail_encode)
    with pytest.raises(RuntimeError, match="encoder crashed"):
        save_contact_sheet(path, b, 7, "x")
    assert path.read_bytes() == b"old contents"
    monkeypatch.undo()

    save_contact_sheet(path, b, 7, "x")
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    assert os.listdir(tmp_path) == ["p7.png"]
    decoded = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (16 + 2 * 22 + (4 + 20 + 176) * 2 + (4 + 20 + 352 + 4), 1652, 3)


def _inverted(views, idx, config):
    """An extra prompt kind's builder: the tight crop of the view's own image, colours inverted."""
    from nvsmask3d.nvs.prompts import crop_and_resize

    crops = crop_and_resize(views.images, views.boxes[idx], config.clip_size, image_index=idx)
    return idx, torch.zeros_like(idx), 1.0 - crops


def test_a_registered_prompt_kind_has_its_section_on_the_sheet(tmp_path, monkeypatch):
    """One record in PROMPT_KINDS is all a new kind needs: built, its prompts get its own section, titled and
    placed as the record says (order -1: before the reference crops)."""
    from nvsmask3d.nvs.prompts import PROMPT_KINDS, PromptKindSpec, SheetSection

    spec = PromptKindSpec("inverted", len(PROMPT_KINDS), "Inverted Crop", scene_rgb=True, object_render=False,
                          dataset_image=False, build=_inverted,
                          reference_section=SheetSection("reference inverted crops", 9),
                          interpolated_section=SheetSection("interpolated renders (inverted)", -1))
    monkeypatch.setitem(PROMPT_KINDS, "inverted", spec)
    H, W = 48, 64
    images = torch.rand(3, H, W, 3, generator=torch.Generator().manual_seed(0))
    masks = torch.zeros(3, H, W, dtype=torch.bool)
    masks[:, 8:40, 16:48] = True  # a 32 x 32 box: the crops are the patch itself, resized
    is_interp = torch.tensor([False, False, True])
    b = build_prompts(images, masks, is_interp, torch.zeros(3), torch.arange(3), PromptConfig(kind="inverted",
                                                                                              clip_size=32))
    assert b.kind.tolist() == [KIND_CROP, KIND_CROP, 3]
    assert [s[0] for s in cs.all_sections()] == [True, False, False, False, True, True, True, False]
    assert cs.sheet_sections(b) == [("interpolated renders (inverted)", [2]), ("reference crops", [0, 1])]
    path = save_contact_sheets(tmp_path / "sheets", b)[0]
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img.shape == contact_sheet_size([1, 2], 0) + (3,) == (16 + 2 * 22 + 2 * (4 + 20 + 176), 480, 3)
    # The first section's one tile is the inverted crop of view 2 (RGB -> BGR, 32 -> 160 pixels).
    y0 = 8 + 2 * 22 + 4 + 20
    expect = cs._tile(1.0 - images[2, 8:40, 16:48].permute(2, 0, 1), 160)
    assert np.abs(img[y0 : y0 + 160, 8 : 8 + 160].astype(int) - expect.astype(int)).max() <= 1


def test_a_prompt_of_no_kind_record_is_an_error_not_a_missing_tile(tmp_path):
    b = _batch()
    b.kind[0] = 3  # no record has code 3
    with pytest.raises(ValueError, match=r"^prompt kind code\(s\) \[3\] have no record in PROMPT_KINDS "
                                         r"\(known: \[0, 1, 2\]\)$"):
        save_contact_sheet(tmp_path / "p7.png", b, 7)
    assert not (tmp_path / "p7.png").exists()
