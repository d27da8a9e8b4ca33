"""Files handed over by someone else are read as data only, and never lead reads out of the dataset.

Every loader of a torch file gets one holding a pickled object whose unpickling would create a marker file: the
file is refused in one line naming it, the marker never appears. Paths that a dataset's own files name (a
ScanNet++ transforms listing, a folder's entries) must stay inside the scene folder once links are resolved.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nvsmask3d.console import UserInputError

OBJECTS = "pickled Python objects (io.open), not loaded for safety"
"""What every refusal of the marker payload says it found (``open`` pickles as ``io.open``)."""


class Marker:
    """Unpickling it opens (creates) ``path``: proof that the file's code ran."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


@pytest.fixture
def marker(tmp_path: Path) -> Path:
    return tmp_path / "code-ran"


def poison(path: Path, marker: Path, wrap=lambda m: m) -> Path:
    """``torch.save`` of ``wrap(Marker)`` at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(wrap(Marker(marker)), path)
    return path


def test_the_marker_payload_runs_code_when_unpickled(tmp_path: Path, marker: Path) -> None:
    # The payload every test below hands over is live: a plain unpickling creates the marker.
    path = poison(tmp_path / "p.pt", marker)
    torch.load(path, weights_only=False)
    assert marker.exists()


# ----------------------------------------------------------------------------------------------------------------
# Proposals
# ----------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("wrap", [lambda m: m, lambda m: (torch.ones(4, 2), m), lambda m: {"masks": m}],
                         ids=["object", "in-tuple", "in-dict"])
def test_proposals_with_a_pickled_object_are_refused(tmp_path: Path, marker: Path, wrap) -> None:
    from nvsmask3d.data.proposals import PLAIN_FORMATS, load_proposals

    path = poison(tmp_path / "proposals.pt", marker, wrap)
    with pytest.raises(UserInputError) as err:
        load_proposals(path, num_points=4)
    assert str(err.value) == f"{path}: this proposals file holds {OBJECTS}; {PLAIN_FORMATS}"
    assert not marker.exists()


def test_proposals_in_a_numpy_object_array_are_refused(tmp_path: Path, marker: Path) -> None:
    from nvsmask3d.data.proposals import PLAIN_FORMATS, load_proposals

    path = tmp_path / "proposals.pt"
    torch.save(np.array([[1, Marker(marker)]], dtype=object), path)
    with pytest.raises(UserInputError) as err:
        load_proposals(path, num_points=1)
    assert str(err.value) == (
        f"{path}: this proposals file holds pickled Python data other than tensors, not loaded for safety; "
        f"{PLAIN_FORMATS}"
    )
    assert not marker.exists()


def test_a_plain_pickle_as_proposals_is_refused(tmp_path: Path, marker: Path) -> None:
    from nvsmask3d.data.proposals import load_proposals

    path = tmp_path / "proposals.pt"
    path.write_bytes(pickle.dumps(Marker(marker)))
    with pytest.raises(UserInputError) as err:
        load_proposals(path, num_points=4)
    assert str(err.value) == (
        f"{path}: could not read proposals (UnpicklingError: not a torch.save file, or a damaged one)"
    )
    assert not marker.exists()


@pytest.mark.parametrize("numpy_module", ["numpy._core.multiarray", "numpy.core.multiarray"])
def test_numpy_array_proposals_still_load(tmp_path: Path, monkeypatch, numpy_module: str) -> None:
    # OpenMask3D saves a float16 numpy array with torch.save; files made under numpy 1 name numpy.core.
    from numpy._core import multiarray

    from nvsmask3d.data.proposals import load_proposals

    masks = np.array([[1, 0], [1, 1], [0, 1]], dtype=np.float16)
    monkeypatch.setattr(multiarray._reconstruct, "__module__", numpy_module)
    path = tmp_path / "openmask3d.pt"
    torch.save(masks, path)
    monkeypatch.undo()
    with zipfile.ZipFile(path) as archive:  # the pickle names numpy's constructor under that module
        assert numpy_module.encode() in archive.read(next(n for n in archive.namelist() if n.endswith("data.pkl")))
    proposals = load_proposals(path, num_points=3)
    assert proposals.masks.tolist() == [[True, True, False], [False, True, True]]


def test_eval_refuses_a_run_whose_proposals_hold_a_pickled_object(tiny_run, marker: Path, cli, tiny_clip_args,
                                                                     tmp_path: Path) -> None:
    from nvsmask3d.data.proposals import PLAIN_FORMATS

    with replaced(tiny_run.proposals, lambda path: poison(path, marker, lambda m: (m, torch.ones(2)))):
        out = cli("eval", "--load-config", tiny_run.config, "--output", tmp_path / "results.json", *tiny_clip_args)
    assert out.code == 2
    assert out.lines[-1] == f"error: {tiny_run.proposals}: this proposals file holds {OBJECTS}; {PLAIN_FORMATS}"
    assert not marker.exists() and not (tmp_path / "results.json").exists()


# ----------------------------------------------------------------------------------------------------------------
# nerfstudio checkpoints: nvsmask3d eval, ns-train resume, the benchmark's resume
# ----------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 2-step run on an 8-frame demo scene: its config.yml, checkpoint and proposals file."""
    from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene
    from nvsmask3d.train_run import build_trainer_config, train

    root = tmp_path_factory.mktemp("untrusted_demo")
    generate_demo_scene(DemoSceneConfig(output=root, width=64, height=48, num_frames=8, seed=0))
    config = build_trainer_config(root, "demo", tmp_path_factory.mktemp("untrusted_runs"), steps=2,
                                  rasterizer="torch", device_type="cpu", timestamp="t")
    train(config)
    (ckpt,) = config.get_checkpoint_dir().glob("step-*.ckpt")
    return SimpleNamespace(root=root, config=config.get_base_dir() / "config.yml", checkpoint=ckpt,
                           proposals=root / "replica_masks" / "demo.pt", trainer_config=config)


class replaced:
    """``write(path)`` replaces the file for the block; the original comes back afterwards."""

    def __init__(self, path: Path, write) -> None:
        self.path, self.write, self.saved = path, write, path.read_bytes()

    def __enter__(self):
        self.write(self.path)

    def __exit__(self, *exc) -> None:
        self.path.write_bytes(self.saved)


def test_nerfstudio_checkpoints_are_plain_data(tiny_run) -> None:
    # What ns-train nvsmask3d writes loads with weights_only and needs no allowlisted global at all.
    assert torch.serialization.get_unsafe_globals_in_checkpoint(tiny_run.checkpoint) == []
    state = torch.load(tiny_run.checkpoint, map_location="cpu", weights_only=True)
    assert sorted(state) == ["optimizers", "pipeline", "scalers", "schedulers", "step"] and state["step"] == 1


def scheduled_checkpoint(path: Path) -> None:
    """A checkpoint built as nerfstudio's Trainer.save_checkpoint builds it, with a learning-rate scheduler (the
    camera optimiser's): the scheduler leaves numpy floats in the optimiser and scheduler state."""
    from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig

    param = torch.nn.Parameter(torch.zeros(3))
    optimizer = torch.optim.Adam([param], lr=1e-4, eps=1e-15)
    scheduler = ExponentialDecaySchedulerConfig(lr_final=5e-7, max_steps=30000, warmup_steps=1000).setup() \
        .get_scheduler(optimizer, 1e-4)
    param.sum().backward()
    optimizer.step()
    scheduler.step()
    torch.save({"step": 1, "pipeline": {"_model.x": param.detach()}, "optimizers": {"camera_opt": optimizer.state_dict()},
                "schedulers": {"camera_opt": scheduler.state_dict()}, "scalers": {}}, path)


def test_checkpoints_with_a_scheduler_load_as_data(tmp_path: Path) -> None:
    import nvsmask3d.trainer  # noqa: F401 - what every ns-* command imports through the plugin
    from nvsmask3d.benchmark.training import usable_checkpoint

    path = tmp_path / "nerfstudio_models" / "step-000000001.ckpt"
    path.parent.mkdir()
    scheduled_checkpoint(path)
    allowed = torch.serialization.get_safe_globals()
    torch.serialization.clear_safe_globals()
    try:  # torch alone refuses the numpy floats
        with pytest.raises(pickle.UnpicklingError, match="numpy._core.multiarray.scalar"):
            torch.load(path, map_location="cpu", weights_only=True)
    finally:
        torch.serialization.add_safe_globals(allowed)
    # A numpy proposals file read in the same process leaves the process's allowlist as it was.
    from nvsmask3d.data.proposals import load_proposals

    torch.save(np.ones((2, 1), dtype=np.float16), tmp_path / "openmask3d.pt")
    load_proposals(tmp_path / "openmask3d.pt", num_points=2)
    state = torch.load(path, map_location="cpu", weights_only=True)  # nerfstudio's own load (torch's default)
    assert isinstance(state["schedulers"]["camera_opt"]["_last_lr"][0], np.floating)
    assert usable_checkpoint(path.parent) == path


def test_eval_refuses_a_checkpoint_with_a_pickled_object(tiny_run, marker: Path, cli, tiny_clip_args,
                                                         tmp_path: Path) -> None:
    with replaced(tiny_run.checkpoint, lambda path: poison(path, marker, lambda m: {"step": 1, "pipeline": m})):
        out = cli("eval", "--load-config", tiny_run.config, "--output", tmp_path / "results.json", *tiny_clip_args)
    assert out.code == 2
    assert out.lines[-1] == (
        f"error: {tiny_run.checkpoint}: this checkpoint holds {OBJECTS}; pass the config.yml of a run whose "
        f"checkpoints ns-train nvsmask3d wrote"
    )
    assert not marker.exists() and not (tmp_path / "results.json").exists()


def test_resuming_training_refuses_a_checkpoint_with_a_pickled_object(tiny_run, marker: Path, capsys,
                                                                      tmp_path: Path) -> None:
    import dataclasses

    from nvsmask3d.train_run import train

    ckpt = poison(tmp_path / "models" / "step-000000001.ckpt", marker, lambda m: {"step": 1, "pipeline": m})
    config = dataclasses.replace(tiny_run.trainer_config, output_dir=tmp_path / "resumed", load_dir=ckpt.parent)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        train(config)
    assert exit_.value.code == 2
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("error:")]
    assert lines == [f"error: {ckpt}: this checkpoint holds {OBJECTS}; resume from a checkpoint that ns-train "
                     f"nvsmask3d wrote"]
    assert not marker.exists()


def test_benchmark_resume_refuses_a_checkpoint_with_a_pickled_object(tmp_path: Path, marker: Path) -> None:
    from nvsmask3d.benchmark.training import CHECKPOINT_INSTEAD, usable_checkpoint

    ckpt = poison(tmp_path / "nerfstudio_models" / "step-000000004.ckpt", marker, lambda m: {"step": 4, "x": m})
    with pytest.raises(UserInputError) as err:
        usable_checkpoint(ckpt.parent)
    assert str(err.value) == f"{ckpt}: this checkpoint holds {OBJECTS}; {CHECKPOINT_INSTEAD}"
    assert not marker.exists() and ckpt.exists()  # refused, not taken for a torn file and removed


def test_benchmark_predictions_with_a_pickled_object_are_refused(tmp_path: Path, marker: Path) -> None:
    from nvsmask3d.benchmark.results import load_predictions

    path = poison(tmp_path / "scenes" / "room0" / "paper" / "predictions.pt", marker,
                  lambda m: {"name": "room0", "num_points": 3, "offsets": torch.zeros(1), "gt_path": m})
    with pytest.raises(UserInputError) as err:
        load_predictions(path)
    assert str(err.value) == (
        f"{path}: this predictions file holds {OBJECTS}; remove {path.parent} and run the benchmark again, which "
        f"evaluates that configuration anew"
    )
    assert not marker.exists()


# ----------------------------------------------------------------------------------------------------------------
# Model weights and caches
# ----------------------------------------------------------------------------------------------------------------


def test_sam_checkpoint_with_a_pickled_object_is_refused(tmp_path: Path, marker: Path, monkeypatch) -> None:
    segment_anything = pytest.importorskip("segment_anything")
    from nvsmask3d.nvs.sam import SamConfig, load_sam

    monkeypatch.setitem(segment_anything.sam_model_registry, "vit_b", lambda checkpoint=None: torch.nn.Linear(1, 1))
    path = poison(tmp_path / "sam_vit_b_01ec64.pth", marker, lambda m: {"model": m})
    with pytest.raises(UserInputError) as err:
        load_sam(SamConfig(checkpoint=path, model_type="vit_b"))
    assert str(err.value) == (
        f"{path}: this SAM checkpoint holds {OBJECTS}; pass a state dict of tensors, such as sam_vit_b_01ec64.pth"
    )
    assert not marker.exists()


def test_clip_checkpoint_with_a_pickled_object_is_refused(tmp_path: Path, marker: Path) -> None:
    from nvsmask3d.features.clip import TINY_TEST_MODEL, ClipEncoder, register_tiny_test_model
    from nvsmask3d.settings.clip_options import ClipConfig

    register_tiny_test_model()
    path = poison(tmp_path / "clip.pt", marker, lambda m: {"state_dict": {"visual.proj": m}})
    with pytest.raises(UserInputError) as err:
        ClipEncoder(ClipConfig(model=TINY_TEST_MODEL, checkpoint=path, device="cpu"))
    assert str(err.value) == (
        f"{path}: this CLIP checkpoint holds {OBJECTS}; pass --clip.checkpoint a state dict of tensors "
        f"(.pt/.bin/.safetensors)"
    )
    assert not marker.exists()


def test_feature_cache_entry_with_a_pickled_object_is_discarded(tmp_path: Path, marker: Path, capsys) -> None:
    from nvsmask3d.eval.feature_cache import load_entry

    path = poison(tmp_path / "features_abc.pt", marker, lambda m: {"features": m})
    capsys.readouterr()
    assert load_entry(path) is None
    assert capsys.readouterr().out.splitlines() == [
        f"{path}: this feature cache entry holds {OBJECTS}; discarded, recomputing"
    ]
    assert not marker.exists() and not path.exists()


# ----------------------------------------------------------------------------------------------------------------
# Reads stay inside the dataset
# ----------------------------------------------------------------------------------------------------------------


def test_resolve_listed(tmp_path: Path) -> None:
    from nvsmask3d.data.untrusted import resolve_listed

    root = tmp_path / "root"
    (root / "a").mkdir(parents=True)
    (root / "a" / "f.txt").write_text("x")
    (root / "link").symlink_to(tmp_path)
    assert resolve_listed(root / "a" / ".." / "a" / "f.txt", root, "file") == (root / "a" / "f.txt").resolve()
    with pytest.raises(UserInputError) as err:
        resolve_listed(root / "a" / ".." / ".." / "x", root, "listed file")
    assert str(err.value) == (
        f"{root}/a/../../x: listed file leads outside {root} (it resolves to {tmp_path.resolve()}/x); "
        "only files inside it are read"
    )
    with pytest.raises(UserInputError) as err:
        resolve_listed(tmp_path / "x", root, "listed file")
    assert str(err.value) == f"{tmp_path}/x: listed file leads outside {root}; only files inside it are read"
    with pytest.raises(UserInputError, match=r"link/x: listed file leads outside .* \(it resolves to "):
        resolve_listed(root / "link" / "x", root, "listed file")


@pytest.fixture(scope="module")
def scannetpp_source(tiny_demo_root: Path, tmp_path_factory):
    from helpers.scannetpp_fixture import write_scannetpp_fixture

    return write_scannetpp_fixture(tiny_demo_root, tmp_path_factory.mktemp("scannetpp_untrusted"))


@pytest.fixture
def scannetpp(scannetpp_source, tmp_path: Path):
    """A private copy of the ScanNet++ fixture: (root, scene folder, transforms file)."""
    root = tmp_path / "scannetpp"
    shutil.copytree(scannetpp_source.root, root, symlinks=True)
    scene = root / "data" / scannetpp_source.scene_id
    return SimpleNamespace(root=root, scene=scene, transforms=scene / "dslr" / "nerfstudio" / "transforms_undistorted.json")


def _parse_scannetpp(scene: Path):
    from nvsmask3d.datasets.scannetpp.dataparser import ScanNetppDataParserConfig

    config = ScanNetppDataParserConfig(data=scene, device="dslr", dslr_depth="gaussians",
                                       cache_dir=scene.parent.parent / "cache")
    return config.setup().get_dataparser_outputs("train")


def _set_first_file_path(transforms: Path, value: str) -> str:
    data = json.loads(transforms.read_text())
    old = data["frames"][0]["file_path"]
    data["frames"][0]["file_path"] = value
    transforms.write_text(json.dumps(data))
    return old


@pytest.mark.parametrize("kind", ["absolute", "dotdot"])
def test_scannetpp_file_path_outside_the_scene_is_refused(scannetpp, tmp_path: Path, kind: str) -> None:
    outside = tmp_path / "secret.JPG"
    shutil.copy(next((scannetpp.scene / "dslr" / "undistorted_images").glob("*.JPG")), outside)
    value = str(outside) if kind == "absolute" else "../../../../../secret.JPG"
    _set_first_file_path(scannetpp.transforms, value)
    images = scannetpp.scene / "dslr" / "undistorted_images"
    via = "" if kind == "absolute" else f" (it resolves to {outside.resolve()})"
    with pytest.raises(UserInputError) as err:
        _parse_scannetpp(scannetpp.scene)
    assert str(err.value) == (
        f"{outside if kind == 'absolute' else images / value}: file_path {value!r} of transforms_undistorted.json "
        f"leads outside {scannetpp.scene}{via}; only files inside it are read"
    )


def test_scannetpp_image_symlink_leading_out_is_refused(scannetpp, tmp_path: Path) -> None:
    images = scannetpp.scene / "dslr" / "undistorted_images"
    first = json.loads(scannetpp.transforms.read_text())["frames"][0]["file_path"]
    outside = tmp_path / "elsewhere.JPG"
    shutil.move(images / first, outside)
    (images / first).symlink_to(outside)
    with pytest.raises(UserInputError) as err:
        _parse_scannetpp(scannetpp.scene)
    assert str(err.value) == (
        f"{images / first}: file_path {first!r} of transforms_undistorted.json leads outside {scannetpp.scene} "
        f"(it resolves to {outside.resolve()}); only files inside it are read"
    )


def test_scannetpp_scene_folder_linked_in_still_parses(scannetpp, tmp_path: Path) -> None:
    # Only what the scene's files name is confined: a scene folder that is itself a link (datasets spread over
    # disks) is the data the user pointed at.
    moved = tmp_path / "other_disk" / scannetpp.scene.name
    moved.parent.mkdir()
    shutil.move(scannetpp.scene, moved)
    scannetpp.scene.symlink_to(moved, target_is_directory=True)
    outputs = _parse_scannetpp(scannetpp.scene)
    assert len(outputs.image_filenames) > 0


def test_replica_frame_symlink_leading_out_is_refused(tiny_demo_root: Path, tmp_path: Path) -> None:
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    root = tmp_path / "replica"
    shutil.copytree(tiny_demo_root, root, symlinks=True)
    frame = root / "demo" / "depth" / "0.png"
    outside = tmp_path / "elsewhere.png"
    shutil.move(frame, outside)
    os.symlink(outside, frame)
    with pytest.raises(UserInputError) as err:
        ReplicaDataParserConfig(data=root, sequence="demo", cache_dir=tmp_path / "points").setup() \
            .get_dataparser_outputs("train")
    assert str(err.value) == (
        f"{frame}: depth map of the scene leads outside {root / 'demo'} (it resolves to {outside.resolve()}); "
        "only files inside it are read"
    )


# ----------------------------------------------------------------------------------------------------------------
# config.yml: PyYAML's python tags build only what a run config holds
# ----------------------------------------------------------------------------------------------------------------

_HOSTILE_CONFIGS = {
    "a call": "!!python/object/apply:os.system ['touch {marker}']\n",
    "a call in a field": "!!python/object:nvsmask3d.trainer.NVSMask3DTrainerConfig\n"
                         "method_name: !!python/object/apply:subprocess.check_call [['touch', '{marker}']]\n",
    "a function as a class": "!!python/object:nvsmask3d.trainer.NVSMask3DTrainerConfig\n"
                             "_target: !!python/name:os.system\n",
    "a new object": "!!python/object/new:subprocess.Popen [['touch', '{marker}']]\n",
    "a module": "!!python/module:antigravity\n",
}


@pytest.mark.parametrize("case", sorted(_HOSTILE_CONFIGS))
def test_a_config_yml_that_names_code_is_refused_without_running_it(tmp_path: Path, case: str) -> None:
    from nvsmask3d.console import UserInputError
    from nvsmask3d.scene import read_run_config

    marker = tmp_path / "ran"
    config = tmp_path / "config.yml"
    config.write_text(_HOSTILE_CONFIGS[case].format(marker=marker))
    with pytest.raises(UserInputError) as err:
        read_run_config(config)
    assert str(err.value).startswith(f"{config}: not a readable nerfstudio config.yml (ConstructorError")
    assert "pass the config.yml that ns-train nvsmask3d wrote" in str(err.value)
    assert not marker.exists()


def test_a_real_run_config_still_loads(tiny_trained_demo) -> None:
    import yaml

    from nvsmask3d.data.run_config_yaml import load_run_config_text
    from nvsmask3d.scene import read_run_config

    path = tiny_trained_demo[1]
    config = read_run_config(path)
    assert config.method_name == "nvsmask3d"
    assert repr(load_run_config_text(path.read_text())) == repr(yaml.load(path.read_text(), Loader=yaml.Loader))
