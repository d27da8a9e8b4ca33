"""ClipEncoder through the real open_clip loading code, with a tiny random-weight architecture saved to a file."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from nvsmask3d.console import UserInputError
from nvsmask3d.features.clip import (
    TINY_TEST_MODEL_CONFIG,
    ClipEncoder,
    EncoderProtocol,
    build_encoder,
    register_tiny_test_model,
)
from nvsmask3d.settings.clip_options import ClipConfig

open_clip = pytest.importorskip("open_clip")


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg, msg
    return msg


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(model name, reference model with the saved weights, .pt file, .safetensors file)."""
    name = register_tiny_test_model(tmp_path_factory.mktemp("clip_cfg"))
    torch.manual_seed(0)
    ref = open_clip.create_model(name, pretrained=None).eval()
    d = tmp_path_factory.mktemp("clip_ckpt")
    pt = d / "tiny.pt"
    torch.save(ref.state_dict(), pt)
    from safetensors.torch import save_file

    st = d / "tiny.safetensors"
    save_file({k: v.contiguous() for k, v in ref.state_dict().items()}, str(st))
    return name, ref, pt, st


@pytest.fixture(scope="module")
def encoder(tiny):
    name, _, pt, _ = tiny
    return ClipEncoder(ClipConfig(model=name, checkpoint=pt, device="cpu", batch_size=128))


def _direct(ref, images: torch.Tensor) -> torch.Tensor:
    """The same model, preprocessed by hand: bicubic anti-aliased resize, clamp, OpenAI mean/std."""
    size = TINY_TEST_MODEL_CONFIG["vision_cfg"]["image_size"]
    x = images
    if x.shape[-1] != size:
        x = F.interpolate(x, size=(size, size), mode="bicubic", align_corners=False, antialias=True).clamp(0, 1)
    mean = torch.tensor(open_clip.OPENAI_DATASET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(open_clip.OPENAI_DATASET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        return F.normalize(ref.encode_image((x - mean) / std), dim=-1)


def test_features_match_direct_forward(encoder, tiny):
    _, ref, _, _ = tiny
    assert isinstance(encoder, EncoderProtocol)
    assert encoder.embedding_dim == TINY_TEST_MODEL_CONFIG["embed_dim"]
    assert not encoder.random_weights
    gen = torch.Generator().manual_seed(1)
    for side in (48, 32):  # resized, and already at the model's size
        images = torch.rand(9, 3, side, side, generator=gen)
        f = encoder.encode_images(images)
        assert f.shape == (9, 32) and f.dtype == torch.float32
        assert torch.allclose(f.norm(dim=-1), torch.ones(9), atol=1e-5)
        assert torch.allclose(f, _direct(ref, images), atol=1e-5)
    # uint8 images are scaled by 1/255
    u8 = (torch.rand(3, 3, 32, 32, generator=gen) * 255).round().to(torch.uint8)
    assert torch.allclose(encoder.encode_images(u8), _direct(ref, u8.float() / 255), atol=1e-5)
    assert encoder.encode_images(torch.zeros(0, 3, 32, 32)).shape == (0, 32)


def test_safetensors_checkpoint_loads_same_weights(encoder, tiny):
    name, _, _, st = tiny
    enc2 = ClipEncoder(ClipConfig(model=name, checkpoint=st, device="cpu"))
    images = torch.rand(4, 3, 40, 40, generator=torch.Generator().manual_seed(2))
    assert torch.allclose(enc2.encode_images(images), encoder.encode_images(images), atol=1e-6)


def test_batch_size_invariance(tiny, encoder):
    name, _, pt, _ = tiny
    small = ClipEncoder(ClipConfig(model=name, checkpoint=pt, device="cpu", batch_size=4))
    images = torch.rand(11, 3, 40, 40, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(small.encode_images(images), encoder.encode_images(images), atol=1e-5)
    texts = [f"thing {i}" for i in range(9)]
    assert torch.allclose(small.encode_text(texts), encoder.encode_text(texts), atol=1e-5)


def test_text_features_and_template(encoder, tiny):
    name, ref, _, _ = tiny
    tok = open_clip.get_tokenizer(name)
    f = encoder.encode_text(["chair", "table lamp"])
    with torch.no_grad():
        direct = F.normalize(ref.encode_text(tok(["chair", "table lamp"])), dim=-1)
    assert f.shape == (2, 32) and torch.allclose(f, direct, atol=1e-5)
    assert torch.allclose(f.norm(dim=-1), torch.ones(2), atol=1e-5)
    templ = encoder.encode_text(["chair"], template="a photo of a {}.")
    assert torch.allclose(templ, encoder.encode_text(["a photo of a chair."]), atol=1e-6)
    assert not torch.allclose(templ, f[:1], atol=1e-3)
    with pytest.raises(UserInputError):
        encoder.encode_text(["chair"], template="no placeholder")


def test_half_precision_runs_on_cpu(tiny, encoder):
    name, _, pt, _ = tiny
    bf = ClipEncoder(ClipConfig(model=name, checkpoint=pt, device="cpu", precision="bf16"))
    assert bf.precision == "bf16"
    images = torch.rand(5, 3, 32, 32, generator=torch.Generator().manual_seed(4))
    f = bf.encode_images(images)
    assert f.dtype == torch.float32
    assert torch.allclose(f.norm(dim=-1), torch.ones(5), atol=1e-5)
    assert (f * encoder.encode_images(images)).sum(-1).min() > 0.98
    assert ClipEncoder(ClipConfig(model=name, checkpoint=pt, device="cpu")).precision == "fp32"  # auto on CPU


def test_random_weights_are_flagged(tiny):
    name = tiny[0]
    enc = ClipEncoder(ClipConfig(model=name, pretrained=None, device="cpu"))
    assert enc.random_weights and "random" in enc.weights_source
    assert build_encoder(enc) is enc


def test_missing_checkpoint_is_one_line_naming_the_file(tiny, tmp_path):
    missing = tmp_path / "nope" / "ViT-L-14-336.pt"
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model=tiny[0], checkpoint=missing, device="cpu"))
    msg = _one_line(exc)
    assert str(missing) in msg and "--clip.checkpoint" in msg


def test_wrong_checkpoint_is_one_line(tiny, tmp_path):
    bad = tmp_path / "bad.pt"
    torch.save({"visual.proj": torch.zeros(3, 3)}, bad)
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model=tiny[0], checkpoint=bad, device="cpu"))
    msg = _one_line(exc)
    assert str(bad) in msg and tiny[0] in msg


def test_unknown_model_and_tag(tiny):
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model="ViT-Nope-0", device="cpu"))
    assert "ViT-Nope-0" in _one_line(exc)
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model="ViT-B-32", pretrained="no-such-tag", device="cpu"))
    msg = _one_line(exc)
    assert "no-such-tag" in msg and "openai" in msg


def test_offline_pretrained_tag_is_one_line(monkeypatch, tmp_path):
    """What happens for real without network: the weights of a known tag cannot be fetched."""
    hub_constants = pytest.importorskip("huggingface_hub.constants")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(hub_constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model="ViT-B-32", pretrained="openai", device="cpu", cache_dir=tmp_path / "cache"))
    msg = _one_line(exc)
    assert "ViT-B-32/openai" in msg and "--clip.checkpoint" in msg and "connected machine" in msg


def test_config_validation():
    with pytest.raises(UserInputError):
        ClipConfig(batch_size=0)
    with pytest.raises(UserInputError):
        ClipConfig(precision="fp8")  # type: ignore[arg-type]
    assert math.isclose(ClipConfig().batch_size, 128)
    cfg = ClipConfig()
    assert (cfg.model, cfg.pretrained, cfg.checkpoint, cfg.precision) == ("ViT-L-14-336", "openai", None, "auto")


def test_model_config_registers_a_custom_architecture(tmp_path):
    """An architecture JSON (open_clip's model_configs format) is registered under its file stem before loading."""
    import json

    name = "nvsmask3d-custom-json-test"
    assert open_clip.get_model_config(name) is None
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model=name, pretrained=None, device="cpu"))
    assert f"unknown open_clip model {name!r}" in _one_line(exc)
    missing = tmp_path / f"{name}.json"
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model=name, pretrained=None, model_config=missing, device="cpu"))
    msg = _one_line(exc)
    assert str(missing) in msg and "--clip.model-config" in msg
    other = tmp_path / "other-stem.json"
    other.write_text(json.dumps(TINY_TEST_MODEL_CONFIG))
    with pytest.raises(UserInputError) as exc:
        ClipEncoder(ClipConfig(model=name, pretrained=None, model_config=str(other), device="cpu"))
    assert "registers 'other-stem'" in _one_line(exc)
    missing.write_text(json.dumps(TINY_TEST_MODEL_CONFIG))
    enc = ClipEncoder(ClipConfig(model=name, pretrained=None, model_config=str(missing), device="cpu"))
    assert enc.config.model_config == missing and enc.image_size == (32, 32) and enc.embedding_dim == 32
    assert enc.encode_text(["a chair"]).shape == (1, 32)
