"""The benchmark's specification and resumable state: hashes of the data and options, pending configurations, the
JSON round trip."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from nvsmask3d.benchmark.files import write_json
from nvsmask3d.benchmark.grid import parse_configs
from nvsmask3d.benchmark.spec import (
    BenchmarkSpec,
    TrainOptions,
    config_hash,
    data_fingerprint,
    pending_configs,
    results_path,
    run_dir,
    train_hash,
)
from nvsmask3d.settings.clip_options import ClipConfig
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.identity import CLIP_RUNTIME_FIELDS, clip_identity, file_stamp


def _spec(tmp_path: Path, data: Path, **train) -> BenchmarkSpec:
    return BenchmarkSpec(tmp_path / "out", "replica", data, ["s0"], parse_configs(["prompt=crop,blur"]),
                         EvalConfig(top_k=2), ClipConfig(model="m", pretrained=None), TrainOptions(steps=30, **train))


def _scene(root: Path) -> Path:
    d = root / "s0"
    for sub in ("color", "depth", "poses"):
        (d / sub).mkdir(parents=True)
    (d / "color" / "0.jpg").write_bytes(b"jpeg")
    (d / "depth" / "0.png").write_bytes(b"png-bytes")
    return d


def test_hashes_follow_the_data_and_the_options(tmp_path: Path) -> None:
    scene = _scene(tmp_path / "data")
    spec = _spec(tmp_path, tmp_path / "data")
    h = train_hash(spec, "s0")
    assert h == train_hash(_spec(tmp_path, tmp_path / "data"), "s0")
    assert h != train_hash(_spec(tmp_path, tmp_path / "data", train_args=["pipeline.model.sh-degree=1"]), "s0")
    fp = data_fingerprint(scene)
    (scene / "depth" / "0.png").write_bytes(b"png-bytez")  # same size, new contents and time
    assert data_fingerprint(scene) != fp and train_hash(spec, "s0") != h
    a, b = spec.configs
    assert config_hash(spec, "s0", a, ["ckpt", 1, 2]) != config_hash(spec, "s0", b, ["ckpt", 1, 2])
    assert config_hash(spec, "s0", a, ["ckpt", 1, 2]) != config_hash(spec, "s0", a, ["ckpt", 1, 3])


def test_config_hash_follows_the_clip_identity_not_where_clip_runs(tmp_path: Path) -> None:
    weights, arch = tmp_path / "w.pt", tmp_path / "m.json"
    weights.write_bytes(b"weights")
    arch.write_text("{}")
    spec = _spec(tmp_path, tmp_path / "data")
    spec.clip = ClipConfig(model="m", pretrained=None, checkpoint=weights, model_config=arch, precision="fp32")
    config = spec.configs[0]

    def chash(**clip) -> str:
        return config_hash(dataclasses.replace(spec, clip=dataclasses.replace(spec.clip, **clip)), "s0", config,
                           ["ckpt", 1, 2])

    h = chash()
    assert h == config_hash(spec, "s0", config, ["ckpt", 1, 2])
    # Another model, tag, weights file, architecture, precision or activation: other features, another result.
    others = [chash(model="m2"), chash(pretrained="openai"), chash(checkpoint=tmp_path / "other.pt"),
              chash(model_config=None), chash(precision="fp16"), chash(quick_gelu=True)]
    assert h not in others and len(set(others)) == len(others)
    time.sleep(0.01)
    weights.write_bytes(b"retrained")  # the same file with new weights
    assert chash() != h
    h = chash()
    arch.write_text('{"embed_dim": 8}')  # the same JSON, another architecture
    assert chash() != h
    h = chash()
    # Where and in what chunks CLIP runs does not change the result.
    assert chash(batch_size=7) == chash(device="cuda:1") == chash(cache_dir=tmp_path / "hub") == h
    assert chash(image_tower="eager") == h == chash(attention="cudnn")
    assert set(CLIP_RUNTIME_FIELDS) == {"batch_size", "device", "cache_dir", "image_tower", "attention"}
    assert chash(fp8="per-row") != h  # quantised linears: other features
    identity = clip_identity(spec.clip)
    assert identity["checkpoint"] == file_stamp(weights) and identity["model_config"] == file_stamp(arch)
    # seed: only for random weights; fp8: only when on (keys made before the option stay valid)
    assert set(identity) == {f.name for f in dataclasses.fields(ClipConfig)} - set(CLIP_RUNTIME_FIELDS) - {"seed", "fp8"}


def test_pending_configs_needs_a_finished_run_and_matching_hashes(tmp_path: Path) -> None:
    _scene(tmp_path / "data")
    spec = _spec(tmp_path, tmp_path / "data")
    assert [c.id for c in pending_configs(spec, "s0")] == ["crop", "blur"]  # untrained
    run = run_dir(spec, "s0")
    (run / "nerfstudio_models").mkdir(parents=True)
    ckpt = run / "nerfstudio_models" / "step-000000029.ckpt"
    ckpt.write_bytes(b"weights")
    (run / "config.yml").write_text("x")
    done = {"train_hash": train_hash(spec, "s0"), "config": str(run / "config.yml"), "checkpoint": str(ckpt),
            "checkpoint_stamp": file_stamp(ckpt)}
    write_json(run / "train_done.json", done)
    assert [c.id for c in pending_configs(spec, "s0")] == ["crop", "blur"]  # trained, nothing evaluated
    crop = spec.configs[0]
    write_json(results_path(spec, "s0", "crop"), {"config_hash": config_hash(spec, "s0", crop, file_stamp(ckpt))})
    write_json(results_path(spec, "s0", "blur"), {"config_hash": "stale"})
    assert [c.id for c in pending_configs(spec, "s0")] == ["blur"]
    time.sleep(0.01)
    ckpt.write_bytes(b"retrained")  # a new checkpoint: results are out of date
    write_json(run / "train_done.json", {**done, "checkpoint_stamp": file_stamp(ckpt)})
    assert [c.id for c in pending_configs(spec, "s0")] == ["crop", "blur"]


def test_spec_round_trips_through_json(tmp_path: Path) -> None:
    spec = _spec(tmp_path, tmp_path / "data", train_args=["a=1"])
    spec.settings.sam_checkpoint = tmp_path / "sam.pth"
    spec.clip = ClipConfig("m", "openai", tmp_path / "w.pt", model_config=tmp_path / "m.json")
    spec.save()
    back = BenchmarkSpec.load(spec.output)
    assert back == spec
    # Every CLIP field survives, Paths as Paths.
    spec.clip = ClipConfig("m", None, None, batch_size=5, precision="bf16", device="cpu", quick_gelu=False,
                           cache_dir=tmp_path / "hub", model_config=tmp_path / "m.json")
    spec.save()
    back = BenchmarkSpec.load(spec.output)
    assert back == spec and isinstance(back.clip, ClipConfig)
    assert isinstance(back.clip.cache_dir, Path) and isinstance(back.clip.model_config, Path)
    assert isinstance(back.settings.sam_checkpoint, Path) and back.clip.checkpoint is None
    saved = json.loads((spec.output / "benchmark.json").read_text())
    assert saved["clip"]["model_config"] == str(tmp_path / "m.json") and saved["version"] == 1
