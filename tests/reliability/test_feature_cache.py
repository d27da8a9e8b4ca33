"""The prompt-feature cache never serves features of other inputs, and a broken entry is recomputed."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Optional

import pytest
import torch

from nvsmask3d.eval import feature_cache
from nvsmask3d.eval.labelling import features_cache_key
from nvsmask3d.nvs.views import views_config
from nvsmask3d.scene import run_settings
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.identity import file_stamp
from nvsmask3d.settings.run import RunSettings


@pytest.fixture(scope="module")
def trained(tiny_trained_demo):
    from nvsmask3d.scene import load_trained_scene

    _, config_path = tiny_trained_demo
    return load_trained_scene(config_path)


def _key(trained, config: Optional[EvalConfig] = None, clip=None) -> str:
    settings = run_settings(trained, config or EvalConfig())
    return features_cache_key(trained, settings, views_config(settings), clip or {"type": "t"})


def _touched(path: Path, key_fn) -> str:
    """The key with ``path``'s modification time moved 10 s on (restored afterwards)."""
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10_000_000_000))
    try:
        return key_fn()
    finally:
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_key_follows_the_images(trained) -> None:
    base = _key(trained)
    assert _touched(Path(trained.image_filenames[3]), lambda: _key(trained)) != base
    assert _key(trained) == base


def test_key_follows_the_sensor_depth(trained) -> None:
    base = _key(trained)
    assert trained.depth_source == "sensor"
    assert _touched(Path(trained.metadata.depth_filenames[5]), lambda: _key(trained)) != base


def test_key_follows_the_depth_source(trained) -> None:
    rendered = dataclasses.replace(trained, depth_source="rendered")
    assert _key(rendered) != _key(trained)
    # Rendered depth does not read the depth maps: they are not part of its key.
    assert _touched(Path(trained.metadata.depth_filenames[5]), lambda: _key(rendered)) == _key(rendered)


def test_key_follows_checkpoint_points_and_proposals(trained) -> None:
    base = _key(trained)
    ckpt = sorted(Path(trained.checkpoint_dir).glob("*.ckpt"))[-1]
    for path in (ckpt, trained.metadata.points_path, trained.metadata.proposals_path):
        assert _touched(Path(path), lambda: _key(trained)) != base, path


def test_key_follows_every_feature_option_and_not_the_others(trained) -> None:
    base = _key(trained)
    changed = {"n_interp": 2, "top_k": 3, "depth_threshold": 0.2, "prompt": "crop", "multi_level": True,
               "proposals": "gt"}
    for name, value in changed.items():
        assert _key(trained, dataclasses.replace(EvalConfig(), **{name: value})) != base, name
    same = {"use_cache": False, "batched": False, "alpha": 0.3, "fusion": "average", "template": "a {}."}
    for name, value in same.items():
        assert _key(trained, dataclasses.replace(EvalConfig(), **{name: value})) == base, name
    # Settings added later are in the key unless listed as feature-neutral.
    fields = {f.name for f in dataclasses.fields(RunSettings)}
    assert {"use_cache", "hash_inputs", "batched", "template", "fusion", "alpha"} <= feature_cache.NOT_FEATURE_FIELDS
    assert set(feature_cache.config_key(run_settings(trained, EvalConfig()), feature_cache.NOT_FEATURE_FIELDS)) == (
        fields - feature_cache.NOT_FEATURE_FIELDS)


def test_key_follows_the_encoder_seed(trained, tiny_clip_args) -> None:
    from nvsmask3d.features.clip import TINY_TEST_MODEL, build_encoder
    from nvsmask3d.settings.clip_options import ClipConfig

    keys = [build_encoder(ClipConfig(model=TINY_TEST_MODEL, pretrained=None, device="cpu", seed=s)).cache_key()
            for s in (0, 0, 1)]
    assert keys[0] == keys[1] and keys[0]["seed"] == 0 and keys[2]["seed"] == 1
    assert _key(trained, clip=keys[0]) == _key(trained, clip=keys[1]) != _key(trained, clip=keys[2])


def test_hash_inputs_sees_content_with_an_unchanged_mtime(tmp_path: Path) -> None:
    f = tmp_path / "0.png"
    f.write_bytes(b"\x89PNG one")
    st = f.stat()
    before = [file_stamp(f), file_stamp(f, hash_contents=True)]
    f.write_bytes(b"\x89PNG two")  # same size
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert file_stamp(f) == before[0]
    assert file_stamp(f, hash_contents=True) != before[1]


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04truncated", b"\0" * 100])
def test_unreadable_entry_is_one_line_then_discarded(tmp_path: Path, capsys, content: bytes) -> None:
    entry = tmp_path / "features_0123456789abcdef.pt"
    entry.write_bytes(content)
    assert feature_cache.load_entry(entry) is None
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"{entry}: unreadable feature cache entry (")
    assert lines[0].endswith("); discarded, recomputing")
    assert not entry.exists()


def test_truncated_real_entry_is_discarded_and_rewritten(tmp_path: Path, capsys) -> None:
    entry = tmp_path / "features_x.pt"
    tensors = (torch.rand(6, 4), torch.tensor([0, 1, 0, 1, 0, 1], dtype=torch.bool), torch.arange(6),
               torch.arange(6))
    feature_cache.store_entry(entry, *tensors)
    data = entry.read_bytes()
    entry.write_bytes(data[: len(data) // 2])
    assert feature_cache.load_entry(entry) is None and not entry.exists()
    assert "unreadable feature cache entry" in capsys.readouterr().out
    feature_cache.store_entry(entry, *tensors)
    loaded = feature_cache.load_entry(entry)
    assert all(torch.equal(loaded[k], t) for k, t in zip(feature_cache.ENTRY_KEYS, tensors))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["features_x.pt"]  # no temporary file left


def test_key_follows_the_architecture_file_and_the_checkpoint_file(tmp_path: Path, tiny_clip_args) -> None:
    """A --clip.model-config JSON or a --clip.checkpoint file changed in place under the same path changes the key."""
    import json

    from nvsmask3d.features.clip import TINY_TEST_MODEL_CONFIG, build_encoder
    from nvsmask3d.settings.clip_options import ClipConfig

    arch = tmp_path / "tiny-edited.json"
    arch.write_text(json.dumps(TINY_TEST_MODEL_CONFIG))

    def key(**kw):
        return build_encoder(ClipConfig(model="tiny-edited", model_config=arch, pretrained=None, device="cpu",
                                        **kw)).cache_key()

    first = key()
    assert key() == first
    arch.write_text(json.dumps({**TINY_TEST_MODEL_CONFIG, "embed_dim": 16}))
    edited = key()
    assert edited["model_config"] != first["model_config"]  # the architecture file's stamp
    assert {k: v for k, v in edited.items() if k != "model_config"} == {
        k: v for k, v in first.items() if k != "model_config"}

    ckpt = tmp_path / "weights.pt"
    encoder = build_encoder(ClipConfig(model="tiny-edited", model_config=arch, pretrained=None, device="cpu"))
    torch.save(encoder.model.state_dict(), ckpt)
    with_ckpt = key(checkpoint=ckpt)
    assert with_ckpt["checkpoint"][1] == ckpt.stat().st_size
    st = ckpt.stat()
    os.utime(ckpt, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the file rewritten a second later
    assert key(checkpoint=ckpt)["checkpoint"] != with_ckpt["checkpoint"]
