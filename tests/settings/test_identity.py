"""The one identity module: digests, file stamps and the CLIP identity every cache and hash uses."""

from __future__ import annotations

import os
from pathlib import Path

from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.identity import clip_identity, digest, file_stamp, jsonable


def test_digest_is_order_free_and_sixteen_hex_digits():
    a = digest({"b": 1, "a": [1, 2], "p": Path("/x")})
    assert a == digest({"p": "/x", "a": (1, 2), "b": 1})
    assert len(a) == 16 and int(a, 16) >= 0
    assert digest({"b": 2, "a": [1, 2], "p": "/x"}) != a


def test_jsonable_turns_dataclasses_and_paths_into_json_types():
    assert jsonable({"c": ClipConfig(checkpoint=Path("w.pt")), 1: (Path("a"),)})["1"] == ["a"]
    assert jsonable(ClipConfig())["model"] == "ViT-L-14-336"


def test_file_stamp_changes_with_the_file(tmp_path):
    f = tmp_path / "w.bin"
    f.write_bytes(b"abc")
    first = file_stamp(f)
    assert first == [str(f.resolve()), 3, f.stat().st_mtime_ns]
    os.utime(f, ns=(1, 2))
    assert file_stamp(f) != first
    hashed = file_stamp(f, hash_contents=True)
    assert hashed[2] == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    os.utime(f, ns=(5, 6))
    assert file_stamp(f, hash_contents=True) == hashed  # contents, not times
    assert file_stamp(None) is None
    assert file_stamp(tmp_path / "missing") == [str(tmp_path / "missing"), None, None]


def test_clip_identity_ignores_where_and_in_what_chunks_clip_runs():
    base = clip_identity(ClipConfig(device="cpu"))
    for runtime in (dict(batch_size=7), dict(cache_dir=Path("/tmp/x")), dict(image_tower="eager")):
        assert clip_identity(ClipConfig(device="cpu", **runtime)) == base
    # The device matters only through the precision it resolves "auto" to.
    assert clip_identity(ClipConfig(device="cuda", precision="fp32")) == clip_identity(ClipConfig(device="cpu"))
    assert base["precision"] == "fp32"
    assert clip_identity(ClipConfig(device="cuda"))["precision"] == "fp16"


def test_clip_identity_changes_with_what_changes_features(tmp_path):
    base = clip_identity(ClipConfig(device="cpu"))
    for change in (dict(model="ViT-B-32"), dict(pretrained="laion2b_s34b_b79k"), dict(precision="bf16"),
                   dict(quick_gelu=False)):
        assert clip_identity(ClipConfig(device="cpu", **change)) != base, change
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"1")
    with_file = clip_identity(ClipConfig(device="cpu", checkpoint=weights))
    assert with_file["checkpoint"] == file_stamp(weights) and with_file["pretrained"] == "openai"
    weights.write_bytes(b"22")
    assert clip_identity(ClipConfig(device="cpu", checkpoint=weights)) != with_file


def test_the_seed_counts_only_for_random_weights():
    assert clip_identity(ClipConfig(device="cpu", seed=1)) == clip_identity(ClipConfig(device="cpu", seed=2))
    rand = dict(device="cpu", pretrained=None)
    assert clip_identity(ClipConfig(seed=1, **rand)) != clip_identity(ClipConfig(seed=2, **rand))
