"""Scene units: a capture whose unit is not metres (COLMAP's poses) gets δ and the fusion voxel scaled to it, so
the same capture at 7.3 times its size (points, camera translations and depth ×7.3) is labelled the same; an
explicit ``--depth-threshold`` wins and is recorded as an option."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

SCALE = 7.3


@pytest.fixture(scope="module")
def scaled_runs(tiny_demo_root: Path, tmp_path_factory):
    """The tiny demo as a COLMAP-like capture (frames with colmap_im_id, depth maps, the mesh vertices as PLY, the
    demo's proposals), and the same capture scaled by 7.3 (its depth read with 7.3 times the depth unit), each
    trained for 10 steps on the CPU: {1.0: config.yml, 7.3: config.yml}."""
    from nvsmask3d.datasets.capture.dataparser import CaptureDataParserConfig
    from nvsmask3d.testing.capture import scale_capture, write_capture_from_demo
    from nvsmask3d.train_run import build_trainer_config, train

    base = tmp_path_factory.mktemp("units")
    plain = write_capture_from_demo(tiny_demo_root, "demo", base / "plain", colmap=True)
    captures = {1.0: plain, SCALE: scale_capture(plain, base / "scaled", SCALE)}
    runs = {}
    for factor, folder in captures.items():
        dataparser = CaptureDataParserConfig(proposals_path=tiny_demo_root / "replica_masks" / "demo.pt",
                                             depth_unit_scale_factor=1e-3 * factor)
        config = build_trainer_config(folder, None, base / f"run_{factor}", steps=10, rasterizer="torch",
                                      device_type="cpu", timestamp="t", dataparser=dataparser)
        config.pipeline.datamanager.dataparser.sequence = None
        train(config)
        runs[factor] = config.get_base_dir() / "config.yml"
    return runs


def _eval(cli, config_yml: Path, out: Path, clip_args, *extra: str) -> dict:
    result = cli("eval", "--load-config", config_yml, "--confidence", "cosine", "--output", out, *clip_args, *extra)
    assert result.code == 0, result.text
    report = json.loads(out.read_text())
    (scene,) = report["scenes"].values()
    return scene


def test_a_capture_scaled_by_7_3_is_labelled_the_same(cli, scaled_runs, tiny_clip_args, tmp_path: Path) -> None:
    plain = _eval(cli, scaled_runs[1.0], tmp_path / "plain.json", tiny_clip_args)
    scaled = _eval(cli, scaled_runs[SCALE], tmp_path / "scaled.json", tiny_clip_args)
    a, b = plain["settings"], scaled["settings"]
    # δ: 0.05 m (the capture profile's) in each scene's unit, derived from the scene and recorded as such
    assert a["sources"]["depth_threshold"] == b["sources"]["depth_threshold"] == "scene"
    assert a["depth_threshold"] == pytest.approx(0.05 * a["unit_scale"], rel=1e-12)
    assert b["unit_scale"] / a["unit_scale"] == pytest.approx(SCALE, rel=1e-5)
    assert b["depth_threshold"] / a["depth_threshold"] == pytest.approx(SCALE, rel=1e-5)
    # the same views, prompts and features: the same labels with the same cosine confidences
    assert plain["labelled"] == scaled["labelled"] > 0 and plain["dropped_no_view"] == scaled["dropped_no_view"]
    assert [(i["id"], i["label_id"]) for i in plain["instances"]] == [(i["id"], i["label_id"])
                                                                      for i in scaled["instances"]]
    np.testing.assert_allclose([i["score"] for i in scaled["instances"]], [i["score"] for i in plain["instances"]],
                               atol=1e-4)


def test_an_explicit_depth_threshold_wins_and_is_recorded_as_an_option(
        cli, scaled_runs, tiny_clip_args, tmp_path: Path) -> None:
    scene = _eval(cli, scaled_runs[SCALE], tmp_path / "r.json", tiny_clip_args, "--depth-threshold", "0.05")
    settings = scene["settings"]
    assert (settings["depth_threshold"], settings["sources"]["depth_threshold"]) == (0.05, "option")
    assert settings["unit_scale"] > 1  # still recorded: the scene's unit is not metres
    # 0.05 in a scene 7.3 times larger is a stricter test than the derived δ: other views, other confidences
    plain = _eval(cli, scaled_runs[1.0], tmp_path / "plain.json", tiny_clip_args)
    assert sum(abs(a["score"] - b["score"]) for a, b in zip(plain["instances"], scene["instances"])) > 1e-2


def _scene(folder: Path, cache: Path, **options):
    from nvsmask3d.datasets.capture.dataparser import CaptureDataParserConfig

    outputs = CaptureDataParserConfig(data=folder, cache_dir=cache, **options).setup().get_dataparser_outputs("train")
    return outputs.metadata["scene"], outputs.metadata["points3D_xyz"].numpy()


def test_which_captures_count_as_metres(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.testing.capture import write_capture_from_demo

    demo = tiny_demo_root, "demo"
    device = write_capture_from_demo(*demo, tmp_path / "device")  # depth maps, no COLMAP ids: a depth device
    colmap = write_capture_from_demo(*demo, tmp_path / "colmap", depth=False, colmap=True)
    no_depth = write_capture_from_demo(*demo, tmp_path / "plain", depth=False)
    assert _scene(device, tmp_path / "a")[0].unit_scale is None
    derived = _scene(colmap, tmp_path / "b")[0].unit_scale
    assert derived == _scene(no_depth, tmp_path / "c")[0].unit_scale and 0.5 < derived < 1.5  # the demo: ~0.81
    assert _scene(colmap, tmp_path / "d", scene_unit="metres")[0].unit_scale is None  # the option wins
    assert _scene(device, tmp_path / "e", scene_unit="arbitrary")[0].unit_scale == pytest.approx(derived, rel=0.01)


def test_the_fusion_voxel_follows_the_scene_and_an_explicit_one_wins(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.testing.capture import scale_capture, write_capture_from_demo

    plain = write_capture_from_demo(tiny_demo_root, "demo", tmp_path / "plain", ply=False, colmap=True)
    scaled = scale_capture(plain, tmp_path / "scaled", SCALE)
    a, xyz_a = _scene(plain, tmp_path / "a")
    b, xyz_b = _scene(scaled, tmp_path / "b", depth_unit_scale_factor=1e-3 * SCALE)
    assert a.points_source == b.points_source == "fused"
    assert b.unit_scale / a.unit_scale == pytest.approx(SCALE, rel=1e-9)
    # the voxel (0.01 m × units per metre) scaled with the depth: the same voxels, the same points ×7.3
    assert xyz_b.shape == xyz_a.shape
    np.testing.assert_allclose(xyz_b / SCALE, xyz_a, rtol=0, atol=1e-5)
    given, xyz_given = _scene(plain, tmp_path / "c", voxel_size=0.05)
    assert given.unit_scale == a.unit_scale and len(xyz_given) < 0.7 * len(xyz_a)  # 0.05 instead of 0.0081
