"""Tests for nvsmask3d.nvs.sam: SAM refinement of reference-view masks, with a tiny random-weight SAM.

The real ``segment_anything`` code path runs (ResizeLongestSide, Sam.preprocess, ImageEncoderViT, SamPredictor's
prompt encoding, mask decoding and post-processing); only the encoder is shrunk (img_size 64, embed_dim 32,
depth 1) so the tests take well under a second each on CPU.
"""

from __future__ import annotations

import sys
from functools import partial

import numpy as np
import pytest
import torch

pytest.importorskip("segment_anything")

from nvsmask3d.console import UserInputError  # noqa: E402
from nvsmask3d.nvs.sam import INSTALL_HINT, SamConfig, SamRefiner, load_sam, sample_points  # noqa: E402


def _tiny_sam(seed: int = 0):
    from segment_anything.modeling import ImageEncoderViT, MaskDecoder, PromptEncoder, Sam, TwoWayTransformer

    torch.manual_seed(seed)
    img, patch, dim = 64, 16, 32
    sam = Sam(
        image_encoder=ImageEncoderViT(
            img_size=img, patch_size=patch, embed_dim=32, depth=1, num_heads=2, mlp_ratio=2.0, out_chans=dim,
            qkv_bias=True, norm_layer=partial(torch.nn.LayerNorm, eps=1e-6), use_rel_pos=True, window_size=0,
            global_attn_indexes=(0,),
        ),
        prompt_encoder=PromptEncoder(
            embed_dim=dim, image_embedding_size=(img // patch, img // patch), input_image_size=(img, img),
            mask_in_chans=4,
        ),
        mask_decoder=MaskDecoder(
            transformer_dim=dim,
            transformer=TwoWayTransformer(depth=1, embedding_dim=dim, num_heads=2, mlp_dim=32),
            num_multimask_outputs=3, iou_head_depth=2, iou_head_hidden_dim=16,
        ),
        pixel_mean=[123.675, 116.28, 103.53],
        pixel_std=[58.395, 57.12, 57.375],
    )
    return sam.eval()


V, H, W = 3, 40, 56  # not square: exercises SAM's resize + padding + un-padding


def _inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (V, H, W, 3), generator=g, dtype=torch.uint8)
    masks = torch.zeros(V, H, W, dtype=torch.bool)
    masks[0, 5:20, 10:30] = True
    masks[2, 25:38, 40:54] = True
    masks[2, 2:4, 2:4] = True  # view 1 stays empty
    return images, masks


def _refiner(**kw) -> SamRefiner:
    kw.setdefault("device", "cpu")
    return SamRefiner(SamConfig(**kw), model=_tiny_sam())


def test_refine_runs_real_path_shapes_dtypes():
    images, masks = _inputs()
    out, scores = _refiner().refine(images, masks)
    assert out.shape == (V, H, W) and out.dtype == torch.bool
    assert scores.shape == (V,) and scores.dtype == torch.float32
    assert torch.isfinite(scores).all()
    assert not out[1].any() and scores[1] == 0.0  # empty point mask → empty mask, score 0


def test_matches_plain_sam_predictor():
    """Batched embeddings + all rounds in one predict_torch == set_image + predict per round (SAM's own API)."""
    from segment_anything import SamPredictor

    images, masks = _inputs()
    cfg = dict(points_per_round=4, rounds=3, seed=7, encoder_batch=2)  # V=3 views → two encoder chunks
    out, scores = _refiner(**cfg).refine(images, masks)

    predictor = SamPredictor(_tiny_sam())
    gen = torch.Generator().manual_seed(7)
    pts = [sample_points(masks[v], 4, 3, gen) for v in range(V)]
    for v in (0, 2):
        predictor.set_image(images[v].numpy())
        best = None
        for r in range(3):
            m, s, _ = predictor.predict(
                point_coords=pts[v][r].numpy(), point_labels=np.ones(pts[v].shape[1]), multimask_output=False
            )
            if best is None or s[0] > best[1]:
                best = (m[0], s[0])
        assert abs(float(scores[v]) - float(best[1])) < 1e-4
        agree = (out[v].numpy() == best[0]).mean()
        assert agree > 0.995, agree  # identical up to float noise at the threshold


def test_deterministic_for_seed_and_float_images():
    images, masks = _inputs()
    ref = _refiner(seed=3)
    a = ref.refine(images, masks)
    b = ref.refine(images, masks)
    c = _refiner(seed=3, encoder_batch=1).refine(images.float() / 255.0, masks)
    for x, y in ((a, b), (a, c)):
        assert torch.equal(x[0], y[0])
        assert torch.allclose(x[1], y[1], atol=1e-5)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(4)
    assert not torch.equal(sample_points(masks[0], 5, 5, g1), sample_points(masks[0], 5, 5, g2))


def test_all_empty_skips_sam():
    ref = _refiner()

    def boom(*a, **k):
        raise AssertionError("encoder must not run for empty masks")

    ref.model.image_encoder.forward = boom
    images, _ = _inputs()
    out, scores = ref.refine(images, torch.zeros(V, H, W, dtype=torch.bool))
    assert out.shape == (V, H, W) and not out.any() and (scores == 0).all()


@pytest.mark.parametrize("multimask", [False, True])
def test_best_of_rounds_kept(monkeypatch, multimask):
    rounds = 5
    ref = _refiner(rounds=rounds, multimask_output=multimask)
    C = 3 if multimask else 1
    # Mask (r, c) is a single row r*C + c; scores with a tie (first max must win).
    known = torch.tensor([0.1, 0.9, 0.3, 0.9, 0.2]) if not multimask else torch.arange(rounds * C).float() % 7 / 10
    best_flat = int(torch.argmax(known))  # 0.6 first at index 6 (round 2, output 0) in the multimask case
    calls = []

    def fake_predict_torch(point_coords, point_labels, multimask_output=True, **kw):
        assert multimask_output == multimask
        assert point_coords.shape == (rounds, 5, 2) and point_labels.shape == (rounds, 5)
        assert (point_labels == 1).all()
        calls.append(point_coords.clone())
        masks = torch.zeros(rounds, C, H, W, dtype=torch.bool)
        for r in range(rounds):
            for c in range(C):
                masks[r, c, r * C + c] = True
        return masks, known.reshape(rounds, C), None

    monkeypatch.setattr(ref.predictor, "predict_torch", fake_predict_torch)
    images, masks = _inputs()
    out, scores = ref.refine(images, masks)
    assert len(calls) == 2  # one call per non-empty view, all rounds batched
    for v in (0, 2):
        assert out[v].sum() == W and out[v, best_flat].all()
        assert scores[v] == pytest.approx(float(known[best_flat]))
    assert not out[1].any()


def test_sample_points_inside_distinct_pixels_in_sams_convention():
    m = torch.zeros(10, 12, dtype=torch.bool)
    m[2:5, 3:7] = True
    g = torch.Generator().manual_seed(0)
    p = sample_points(m, 5, 4, g)
    assert p.shape == (4, 5, 2)
    j, i = p[..., 0].long(), p[..., 1].long()
    assert torch.equal(p, torch.stack([j, i], -1).float())  # pixel (i, j) → (x, y) = (j, i): no half pixel added
    assert m[i, j].all()
    for r in range(4):
        assert len({(int(a), int(b)) for a, b in zip(i[r], j[r])}) == 5
    small = torch.zeros(10, 12, dtype=torch.bool)
    small[1, 1] = small[8, 9] = True
    assert sample_points(small, 5, 3, g).shape == (3, 2, 2)
    assert sample_points(torch.zeros(4, 4, dtype=torch.bool), 5, 3, g).shape == (3, 0, 2)


PIXELS = [(0, 0), (3, 7), (10, 20), (20, 5), (47, 63)]  # (i, j) of a five-pixel projected mask


def _encoded_points(ref: SamRefiner, monkeypatch) -> list:
    """Record the coordinates SAM's positional encoding receives (after the prompt encoder's own + 0.5)."""
    seen = []
    pe = ref.model.prompt_encoder.pe_layer
    original = pe.forward_with_coords

    def spy(coords_input, image_size):
        seen.append(coords_input.detach().clone())
        return original(coords_input, image_size)

    monkeypatch.setattr(pe, "forward_with_coords", spy)
    return seen


def test_points_reach_sam_at_pixel_centres_without_a_double_shift(monkeypatch):
    """A 48 × 64 image: SAM's resize to the tiny model's 64-pixel long side has scale 1, so the point SAM encodes
    must be exactly the pixel centre (j + 0.5, i + 0.5) of every mask pixel (the old + 0.5 here gave j + 1)."""
    h, w = 48, 64
    mask = torch.zeros(1, h, w, dtype=torch.bool)
    for i, j in PIXELS:
        mask[0, i, j] = True
    images = torch.randint(0, 256, (1, h, w, 3), generator=torch.Generator().manual_seed(1), dtype=torch.uint8)
    ref = _refiner(rounds=3, points_per_round=5)
    seen = _encoded_points(ref, monkeypatch)
    ref.refine(images, mask)
    coords = seen[-1]  # [rounds, 5 + 1 padding point, 2]
    assert coords.shape == (3, 6, 2)
    expected = sorted((j + 0.5, i + 0.5) for i, j in PIXELS)
    for r in range(3):
        assert sorted(tuple(map(float, xy)) for xy in coords[r, :5]) == expected  # exact: x.5 values are exact
    # what sample_points hands SAM: the integer pixel indices (x, y) = (j, i)
    pts = sample_points(mask[0], 5, 1, torch.Generator().manual_seed(0))
    assert sorted(tuple(map(float, xy)) for xy in pts[0]) == sorted((float(j), float(i)) for i, j in PIXELS)


def test_points_in_sams_resized_frame(monkeypatch):
    """A 40 × 56 image, resized by SAM to 46 × 64 (ResizeLongestSide: round(40·64/56) = 46): SAM scales the point
    (j, i) to its resized frame, then adds 0.5 — (j·64/56 + 0.5, i·46/40 + 0.5), its own convention for pixel
    (i, j), which we follow without shifting."""
    images, masks = _inputs()
    ref = _refiner(rounds=2, points_per_round=3, seed=5)
    seen = _encoded_points(ref, monkeypatch)
    ref.refine(images[:1], masks[:1])
    gen = torch.Generator().manual_seed(5)
    pts = sample_points(masks[0], 3, 2, gen)
    scale = torch.tensor([64 / 56, 46 / 40])
    torch.testing.assert_close(seen[-1][:, :3], pts * scale + 0.5, rtol=0, atol=1e-5)


def test_defaults_are_ten_rounds_of_five_points(monkeypatch):
    """OpenMask3D's and the authors' setting: 10 rounds of 5 points, all 10 run (one decoder batch per view)."""
    cfg = SamConfig(random_weights=True)
    assert (cfg.rounds, cfg.points_per_round) == (10, 5)
    ref = _refiner()
    calls = []

    def fake_predict_torch(point_coords, point_labels, multimask_output=True, **kw):
        calls.append(tuple(point_coords.shape))
        r = point_coords.shape[0]
        return torch.zeros(r, 1, H, W, dtype=torch.bool), torch.linspace(0, 1, r)[:, None], None

    monkeypatch.setattr(ref.predictor, "predict_torch", fake_predict_torch)
    images, masks = _inputs()
    ref.refine(images, masks)
    assert calls == [(10, 5, 2), (10, 5, 2)]  # views 0 and 2 (view 1 is empty)


def test_missing_package_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "segment_anything", None)  # import now raises ImportError
    with pytest.raises(UserInputError, match=r"pip install nvsmask3d\[sam\]"):
        SamRefiner(SamConfig(random_weights=True, device="cpu"))
    assert INSTALL_HINT == "pip install nvsmask3d[sam]"


def test_missing_checkpoint_names_file(tmp_path):
    missing = tmp_path / "sam_vit_h_4b8939.pth"
    with pytest.raises(UserInputError, match="sam_vit_h_4b8939.pth") as e:
        SamRefiner(SamConfig(checkpoint=missing, device="cpu"))
    assert str(missing) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(UserInputError, match="--sam-checkpoint"):
        SamRefiner(SamConfig(checkpoint=None, device="cpu"))


def test_checkpoint_loads_through_registry(monkeypatch, tmp_path):
    import segment_anything

    monkeypatch.setitem(segment_anything.sam_model_registry, "vit_b", lambda checkpoint=None: _tiny_sam(seed=1))
    wanted = _tiny_sam(seed=2)
    path = tmp_path / "tiny.pth"
    torch.save(wanted.state_dict(), path)
    model = load_sam(SamConfig(checkpoint=path, model_type="vit_b"))
    for (k, a), b in zip(model.state_dict().items(), wanted.state_dict().values()):
        assert torch.equal(a, b), k
    ref = SamRefiner(SamConfig(checkpoint=path, model_type="vit_b", device="cpu"))
    images, masks = _inputs()
    out, _ = ref.refine(images, masks)
    assert out.shape == (V, H, W)

    bad = tmp_path / "garbage.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserInputError, match="garbage.pth") as e:
        load_sam(SamConfig(checkpoint=bad, model_type="vit_b"))
    assert "\n" not in str(e.value)


def test_config_validation():
    """The user-facing SAM options are refused by the ranges table, once, where the command's settings are
    validated; a model type SAM does not have is refused by the config."""
    from nvsmask3d.settings.eval_options import EvalConfig

    with pytest.raises(UserInputError, match="--sam-points-per-round"):
        EvalConfig(sam_points_per_round=0).validate()
    with pytest.raises(UserInputError, match="--sam-rounds"):
        EvalConfig(sam_rounds=0).validate()
    with pytest.raises(UserInputError):
        SamConfig(model_type="vit_x")  # type: ignore[arg-type]


def test_bad_shapes_rejected():
    ref = _refiner()
    images, masks = _inputs()
    with pytest.raises(ValueError):
        ref.refine(images, masks[:, :10])
    with pytest.raises(ValueError):
        ref.refine(images, masks.float())
