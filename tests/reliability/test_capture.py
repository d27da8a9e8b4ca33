"""Own captures: ``nvsmask3d-capture`` reads what ns-process-data writes (with and without depth, with and without a
PLY), the built-in proposals, ``--vocabulary`` through eval and export, the dataparsers ns-train nvsmask3d refuses,
and where the dataparsers' files go."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from nvsmask3d.console import UserInputError


@pytest.fixture(scope="module")
def captures(tiny_demo_root: Path, tmp_path_factory):
    """The tiny demo scene as three captures: depth + PLY, depth only, PLY only."""
    from nvsmask3d.testing.capture import write_capture_from_demo

    base = tmp_path_factory.mktemp("captures")
    return {kind: write_capture_from_demo(tiny_demo_root, "demo", base / kind, depth=depth, ply=ply)
            for kind, depth, ply in (("both", True, True), ("depth", True, False), ("ply", False, True))}


def _outputs(folder: Path, cache: Path, **kwargs):
    from nvsmask3d.datasets.capture.dataparser import CaptureDataParserConfig

    return CaptureDataParserConfig(data=folder, cache_dir=cache, **kwargs).setup().get_dataparser_outputs("train")


def test_a_nerfstudio_pose_becomes_the_hand_derived_opencv_pose() -> None:
    from nvsmask3d.datasets.capture.transforms import nerfstudio_c2w_to_opencv

    # A camera at (1, 2, 3) looking along world +x with world +z up. OpenGL axes: x right = world -y,
    # y up = world +z, z backward = world -x. OpenCV axes: x right = world -y, y down = world -z, z forward = +x.
    gl = np.array([[0.0, 0.0, -1.0, 1.0], [-1.0, 0.0, 0.0, 2.0], [0.0, 1.0, 0.0, 3.0], [0.0, 0.0, 0.0, 1.0]])
    cv = np.array([[0.0, 0.0, 1.0, 1.0], [-1.0, 0.0, 0.0, 2.0], [0.0, -1.0, 0.0, 3.0], [0.0, 0.0, 0.0, 1.0]])
    np.testing.assert_allclose(nerfstudio_c2w_to_opencv(gl), cv, atol=1e-6)
    # a point 2 in front of the camera projects to the image centre: camera z = +2 in OpenCV axes
    world = np.array([3.0, 2.0, 3.0, 1.0])
    np.testing.assert_allclose((np.linalg.inv(nerfstudio_c2w_to_opencv(gl)) @ world)[:3], [0, 0, 2], atol=1e-6)


def test_a_capture_gives_the_cameras_and_points_of_the_same_scene_read_as_replica(
        captures, tiny_demo_scene, tmp_path: Path) -> None:
    replica, points, _ = tiny_demo_scene
    out = _outputs(captures["both"], tmp_path)
    assert float((out.cameras.camera_to_worlds - replica.cameras.camera_to_worlds).abs().max()) < 1e-6
    for key in ("fx", "fy", "cx", "cy"):
        assert float((getattr(out.cameras, key) - getattr(replica.cameras, key)).abs().max()) < 1e-4
    assert out.metadata["points3D_xyz"].equal(points)  # the PLY's vertices, in file order
    meta = out.metadata["scene"]
    assert (meta.dataset, meta.layout, meta.points_source) == ("capture", "nerfstudio", "ply")
    assert meta.depth_unit_scale_factor == 1e-3 and len(meta.depth_filenames) == 60
    # no proposals given: the generator's, written once under the cache folder, in the standard format
    assert meta.proposals_path.parent == tmp_path and meta.proposals_path.suffix == ".npz"
    from nvsmask3d.data.proposals import load_proposals

    assert load_proposals(meta.proposals_path, len(points)).num_proposals == 17


def test_a_capture_without_a_ply_fuses_its_depth_and_one_without_depth_uses_the_ply(captures, tmp_path: Path) -> None:
    fused = _outputs(captures["depth"], tmp_path / "a").metadata["scene"]
    assert fused.points_source == "fused" and fused.points_path.parent == tmp_path / "a"
    assert sorted(p.suffix for p in (tmp_path / "a").iterdir()) == [".npz", ".ply"]
    plain = _outputs(captures["ply"], tmp_path / "b").metadata["scene"]
    assert plain.points_source == "ply" and plain.depth_filenames is None and plain.depth_source == "rendered"


def test_a_capture_with_neither_points_nor_depth_is_one_line(captures, tmp_path: Path) -> None:
    folder = tmp_path / "bare"
    folder.mkdir()
    meta = json.loads((captures["ply"] / "transforms.json").read_text())
    del meta["ply_file_path"]
    (folder / "images").symlink_to(captures["ply"] / "images")
    (folder / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(UserInputError) as err:
        _outputs(folder, tmp_path / "cache")
    assert str(err.value).startswith(f"{folder / 'images'}/frame_00001.jpg: file_path of {folder / 'transforms.json'}")
    (folder / "images").unlink()
    (folder / "images").mkdir()
    for image in (captures["ply"] / "images").iterdir():
        (folder / "images" / image.name).write_bytes(image.read_bytes())
    with pytest.raises(UserInputError) as err:
        _outputs(folder, tmp_path / "cache")
    assert str(err.value) == (
        f"{folder / 'transforms.json'}: no ply_file_path and no depth maps, so no scene points; process the capture "
        "with COLMAP (ns-process-data writes sparse_pc.ply) or from a device with depth"
    )
    assert not (tmp_path / "cache").exists()


def test_a_listed_path_outside_the_capture_is_refused(captures, tmp_path: Path) -> None:
    folder = tmp_path / "escape"
    folder.mkdir()
    meta = json.loads((captures["ply"] / "transforms.json").read_text())
    meta["ply_file_path"] = "../outside.ply"
    (folder / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(UserInputError) as err:
        _outputs(folder, tmp_path / "cache")
    assert "file_path of" in str(err.value) and "leads outside" in str(err.value)


@pytest.mark.parametrize("value, message", [
    ("chair, , lamp", "--vocabulary: name 2 of 3 is empty; remove the extra comma"),
    ("chair, lamp,", "--vocabulary: name 3 of 3 is empty; remove the extra comma"),
    ("chair, Lamp, lamp", "--vocabulary: 'lamp' is given twice (as 'Lamp' before); list each class once"),
    ("  ", '--vocabulary: no class names; pass names separated by commas ("chair, lamp") or a file with one name '
           "per line"),
])
def test_vocabulary_errors_are_one_line(value: str, message: str) -> None:
    from nvsmask3d.data.vocabulary import parse_vocabulary

    with pytest.raises(UserInputError) as err:
        parse_vocabulary(value)
    assert str(err.value) == message


def test_a_vocabulary_file_is_read_by_lines_and_commas(tmp_path: Path) -> None:
    from nvsmask3d.data.vocabulary import parse_vocabulary

    path = tmp_path / "words.txt"
    path.write_text("chair\n\npotted plant, lamp\n")
    words = parse_vocabulary(str(path))
    assert (words.names, words.ids, words.eval_names) == (("chair", "potted plant", "lamp"), (0, 1, 2),
                                                          ("chair", "potted plant", "lamp"))
    path.write_bytes(b"chair\n\xff\n")
    with pytest.raises(UserInputError) as err:
        parse_vocabulary(str(path))
    assert str(err.value) == f"--vocabulary {path}: not UTF-8 text; pass a text file with one class name per line"


def test_a_vocabulary_path_that_is_no_file_is_one_line_not_a_class(tmp_path: Path) -> None:
    from nvsmask3d.data.vocabulary import parse_vocabulary

    tail = '; pass a text file with one class name per line, or the names themselves ("chair, lamp")'
    for value, what in ((str(tmp_path / "my_classes.txt"), "no such file"), ("classes.txt", "no such file"),
                        (str(tmp_path), "a folder, not a file")):
        with pytest.raises(UserInputError) as err:
            parse_vocabulary(value)
        assert str(err.value) == f"--vocabulary {value}: {what}{tail}"
    assert parse_vocabulary("potted plant").names == ("potted plant",)  # one name is still one class


def test_the_label_cache_key_follows_the_names_of_a_vocabulary_file(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.eval.label_cache import labels_key
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.settings.eval_options import EvalConfig

    scene = SimpleNamespace(checkpoint_dir=None, image_filenames=[], depth_source="sensor", dataset="capture",
                            metadata=SimpleNamespace(proposals_path=None, gt_path=None, points_path=None,
                                                     depth_filenames=None, has_sensor_depth=True, unit_scale=None,
                                                     defaults=get_profile("capture").defaults))
    words = tmp_path / "words.txt"
    words.write_text("chair\nlamp\n")
    key = labels_key(scene, EvalConfig(vocabulary=str(words)), ClipConfig())
    assert key == labels_key(scene, EvalConfig(vocabulary="chair, lamp"), ClipConfig())  # the same names
    words.write_text("chair\nlamp\nsofa\n")
    assert labels_key(scene, EvalConfig(vocabulary=str(words)), ClipConfig()) != key  # edited: other labels
    assert labels_key(scene, EvalConfig(), ClipConfig()) != key


def test_a_vocabulary_is_scored_only_when_the_ground_truth_names_every_word() -> None:
    from nvsmask3d.data.vocabulary import labelling_classes
    from nvsmask3d.datasets.registry import get_class_list

    replica = get_class_list("replica")
    scored, why = labelling_classes("chair, lamp", replica, True)
    assert why is None and scored.ids == (replica.name_to_id["chair"], replica.name_to_id["lamp"])
    words, why = labelling_classes("chair, potted plant, teapot", replica, True)
    assert words.ids == (0, 1, 2)
    assert why == ("'potted plant' (and 1 more) is not a class of the ground truth's replica list, so the ground "
                   "truth cannot score it")
    assert labelling_classes("chair", replica, False)[1] == "the scenes have no ground truth"


@pytest.mark.parametrize("dataparser", ["colmap", "nerfstudio-data", "scannet-data"])
def test_ns_train_refuses_a_dataparser_without_nvsmask3d_metadata_before_anything(
        dataparser: str, tmp_path: Path, capsys) -> None:
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion
    from nerfstudio.scripts.train import main

    config = tyro.cli(AnnotatedBaseConfigUnion, args=[
        "nvsmask3d", "--output-dir", str(tmp_path / "out"), "--vis", "tensorboard", dataparser,
        "--data", str(tmp_path)])
    with pytest.raises(SystemExit) as exit_:
        main(config)
    assert exit_.value.code == 2
    errors = [line for line in capsys.readouterr().out.splitlines() if line.startswith("error:")]
    assert errors == [
        f"error: ns-train nvsmask3d: the dataparser {dataparser} writes no nvsmask3d scene metadata, so eval, query "
        "and the viewer could not read the run; use one of nvsmask3d-capture, nvsmask3d-replica, nvsmask3d-scannet, "
        "nvsmask3d-scannetpp "
        "(your own capture: ns-train nvsmask3d nvsmask3d-capture --data <ns-process-data folder>)"
    ]
    assert not (tmp_path / "out").exists()  # refused before config.yml


@pytest.mark.parametrize("args, name", [
    (["nvsmask3d-capture", "--data", "{d}/garden"], "garden"),
    (["nvsmask3d-capture", "--data", "{d}/garden/transforms.json"], "garden"),
    (["nvsmask3d-replica", "--data", "{d}/replica", "--sequence", "office0"], "office0"),
    (["--data", "{d}/kitchen", "nvsmask3d-capture", "--data", "{d}/garden"], "kitchen"),  # nerfstudio's rule
    (["--experiment-name", "mine", "nvsmask3d-capture", "--data", "{d}/garden"], "mine"),
])
def test_a_run_is_named_after_the_dataparsers_scene_when_data_goes_to_the_dataparser(
        args, name, tmp_path: Path) -> None:
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion

    config = tyro.cli(AnnotatedBaseConfigUnion, args=["nvsmask3d", *(a.format(d=tmp_path) for a in args)])
    if config.data:
        config.pipeline.datamanager.data = config.data  # as ns-train's main() does before naming the run
    config.set_experiment_name()
    assert config.experiment_name == name


@pytest.fixture(scope="module")
def trained_capture(captures, tmp_path_factory):
    """The depth-only capture (fused points, generated proposals) trained for 30 steps on the CPU, from another
    working directory: (config.yml, the output folder, the working directory)."""
    import os

    from nvsmask3d.datasets.capture.dataparser import CaptureDataParserConfig
    from nvsmask3d.train_run import build_trainer_config, train

    out, cwd = tmp_path_factory.mktemp("run"), tmp_path_factory.mktemp("cwd")
    config = build_trainer_config(captures["depth"], None, out, steps=30, rasterizer="torch", device_type="cpu",
                                  timestamp="t", experiment_name="mine", dataparser=CaptureDataParserConfig())
    config.pipeline.datamanager.dataparser.sequence = None
    before = os.getcwd()
    os.chdir(cwd)
    try:
        train(config)
    finally:
        os.chdir(before)
    return config.get_base_dir() / "config.yml", out, cwd


def test_the_dataparser_files_of_a_run_go_under_its_output_dir(trained_capture) -> None:
    config_yml, out, cwd = trained_capture
    assert list(cwd.iterdir()) == []  # no outputs/<scene>/ in the working directory
    files = sorted(p.name for p in (out / "mine").iterdir() if p.is_file())
    assert [(f.split("_")[:2], Path(f).suffix) for f in files] == [(["depth", "fused"], ".ply"),
                                                                    (["depth", "proposals"], ".npz")]
    saved = yaml.load(config_yml.read_text(), Loader=yaml.Loader)
    assert saved.pipeline.datamanager.dataparser.cache_dir == out / "mine"  # eval finds them again


def test_eval_labels_a_capture_with_a_vocabulary_writes_labels_and_predictions_and_no_ap(
        cli, trained_capture, tiny_clip_args, tmp_path: Path) -> None:
    config_yml, _, _ = trained_capture
    words = "chair, lamp, potted plant"
    result = cli("eval", "--load-config", config_yml, "--vocabulary", words, "--output", tmp_path / "r.json",
                 "--export-predictions", tmp_path / "pred", "--top-k", "2", *tiny_clip_args)
    assert result.code == 0, result.text
    assert ("No AP computed: the scenes have no ground truth; the labels and scores go to "
            f"{tmp_path / 'r.json'}") in result.text
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["results"] is None and report["config"]["vocabulary"] == words
    scene = report["scenes"]["depth"]
    assert scene["class_names"] == ["chair", "lamp", "potted plant"]
    instances = scene["instances"]
    assert len(instances) == scene["labelled"] > 0
    assert [sorted(i) for i in instances] == [["id", "label", "label_id", "score"]] * len(instances)
    assert all(i["label"] == scene["class_names"][i["label_id"]] for i in instances)
    assert [i["id"] for i in instances] == sorted(i["id"] for i in instances)
    listed = (tmp_path / "pred" / "depth.txt").read_text().splitlines()
    assert [int(line.split()[1]) for line in listed] == [i["label_id"] for i in instances]


def test_query_labels_its_matches_with_a_vocabulary(cli, trained_capture, tiny_clip_args) -> None:
    config_yml, _, _ = trained_capture
    result = cli("query", "--load-config", config_yml, "--text", "a chair", "--vocabulary", "chair, lamp",
                 "--top", "2", "--top-k", "2", *tiny_clip_args)
    assert result.code == 0, result.text
    header = next(line for line in result.lines if "rank" in line)
    assert header.split("┃")[1:-1] == [" rank ", " proposal ", " points ", " score ", " label "]
    rows = [line for line in result.lines if line.startswith("│")]
    assert len(rows) == 2 and all(row.split("│")[5].strip() in ("chair", "lamp") for row in rows)


def test_query_refuses_a_bad_vocabulary_in_one_line(cli, trained_capture, tiny_clip_args) -> None:
    config_yml, _, _ = trained_capture
    result = cli("query", "--load-config", config_yml, "--text", "a chair", "--vocabulary", "chair, chair",
                 *tiny_clip_args)
    assert result.code == 2
    assert result.lines == ["error: --vocabulary: 'chair' is given twice (as 'chair' before); list each class once"]
