"""Dataset profiles: the registry, defaults that travel with the scene, and a dataset added from outside the package
(a toy profile written by the test) through ``nvsmask3d eval`` and ``nvsmask3d benchmark``."""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import pytest
from helpers.benchmark_inputs import REPO, clip_args, make_scenes, run_cli

TOY_MODULE = '''
"""A dataset that is not in the package: Replica's layout under another name and other defaults."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Type

from nvsmask3d.data.scene_metadata import DatasetDefaults
from nvsmask3d.datasets import replica
from nvsmask3d.datasets.profile import DatasetProfile
from nvsmask3d.datasets.replica.dataparser import ReplicaDataParser, ReplicaDataParserConfig


class ToyDataParser(ReplicaDataParser):
    pass


@dataclass
class ToyDataParserConfig(ReplicaDataParserConfig):
    _target: Type = field(default_factory=lambda: ToyDataParser)


def _config(data: Path, scene: str, cache: Path) -> ToyDataParserConfig:
    return ToyDataParserConfig(data=Path(data), sequence=scene, cache_dir=Path(cache))


PROFILE = DatasetProfile(
    name="toy",
    description="the demo scenes as a dataset of their own",
    defaults=DatasetDefaults(depth_tolerance=0.3, top_k=2, class_list="replica", export_format="scannet"),
    dataparser_config=_config,
    list_scenes=replica.PROFILE.list_scenes,
    resolve_scene_dir=replica.PROFILE.resolve_scene_dir,
    default_scenes=lambda root, found: ["b"] if "b" in found else None,
)
ToyDataParser.profile = PROFILE
'''


@pytest.fixture
def toy_plugin(tmp_path: Path, monkeypatch):
    """The toy profile as a module on the path and in NVSMASK3D_DATASETS (what a plugin does)."""
    from nvsmask3d.datasets import registry

    folder = tmp_path / "plugin"
    folder.mkdir()
    (folder / "toy_dataset.py").write_text(textwrap.dedent(TOY_MODULE))
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("NVSMASK3D_DATASETS", "toy_dataset:PROFILE")
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "PROFILES", dict(registry.PROFILES))
    return folder


def test_registry_names_aliases_and_unknown_datasets():
    from nvsmask3d.console import UserInputError
    from nvsmask3d.datasets.registry import get_profile, profile_names

    assert profile_names()[:2] == ["replica", "scannetpp"]
    assert get_profile("ScanNet++") is get_profile("scannetpp")
    assert (get_profile("replica").defaults.top_k, get_profile("scannetpp").defaults.depth_tolerance) == (15, 0.05)
    with pytest.raises(UserInputError, match=r"^--dataset kitti: unknown dataset \(registered: replica, scannetpp"):
        get_profile("kitti")


def test_every_built_in_dataparser_names_the_folder_ns_train_puts_under_its_output_dir(tmp_path):
    """The files a dataparser derives go under the run's --output-dir: each built-in dataparser config names its
    cache folder (``cache_dir_field``), an optional path that the profile's config sets."""
    import dataclasses
    import typing

    from nvsmask3d.datasets.registry import PROFILES

    for name in ("replica", "scannetpp", "scannet200", "scannet", "capture"):
        config = PROFILES[name].dataparser_config(tmp_path, "scene", tmp_path / "cache")
        field_name = type(config).cache_dir_field
        hints = typing.get_type_hints(type(config))
        assert field_name in {f.name for f in dataclasses.fields(config)}, name
        assert hints[field_name] == typing.Optional[Path], name
        assert getattr(config, field_name) == tmp_path / "cache", name


def test_a_broken_plugin_is_one_line(monkeypatch):
    from nvsmask3d.console import UserInputError
    from nvsmask3d.datasets import registry

    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "PROFILES", dict(registry.PROFILES))
    monkeypatch.setenv("NVSMASK3D_DATASETS", "no_such_module_here:PROFILE")
    with pytest.raises(UserInputError, match=r"^NVSMASK3D_DATASETS no_such_module_here:PROFILE: cannot load the "
                                             r"dataset profile \(ModuleNotFoundError: No module named"):
        registry.get_profile("replica")
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setenv("NVSMASK3D_DATASETS", "json:dumps")
    with pytest.raises(UserInputError, match=r"^NVSMASK3D_DATASETS json:dumps: not a DatasetProfile \(found function\)"):
        registry.profile_names()


def test_the_dataparsers_write_their_profile_into_the_scene(tiny_demo_scene):
    from nvsmask3d.data.scene_metadata import SceneMetadata
    from nvsmask3d.datasets.registry import get_profile

    outputs = tiny_demo_scene[0]
    meta = SceneMetadata.of(outputs.metadata)
    assert outputs.metadata["dataset"] == meta.dataset == "replica"
    assert meta.defaults == get_profile("replica").defaults


@pytest.mark.slow
def test_a_dataset_from_outside_the_package_runs_eval_and_benchmark(tmp_path: Path, toy_plugin, tiny_clip):
    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.nvs.views import views_config
    from nvsmask3d.scene import load_trained_scene, run_settings
    from nvsmask3d.scripts.eval import Eval
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.train_run import build_trainer_config, train

    profile = get_profile("toy")
    data = make_scenes(tmp_path / "data", {"a": 0, "b": 1})

    # eval: trained with the profile's dataparser; the scene carries the toy defaults (top-k 2, delta 0.3).
    parser = profile.dataparser_config(data, "a", tmp_path / "cache")
    config = build_trainer_config(data, "a", tmp_path / "runs", steps=10, rasterizer="torch", device_type="cpu",
                                  timestamp="t", dataparser=parser)
    train(config)
    config_yml = config.get_base_dir() / "config.yml"
    trained = load_trained_scene(config_yml)
    assert (trained.dataset, trained.metadata.defaults) == ("toy", profile.defaults)
    visibility = views_config(run_settings(trained, EvalConfig())).visibility
    assert (visibility.top_k, visibility.delta) == (2, 0.3)
    out = tmp_path / "eval" / "results.json"
    clip = ClipConfig(model=tiny_clip["name"], pretrained=None, checkpoint=tiny_clip["weights"], device="cpu")
    Eval(load_config=[config_yml], clip=clip, output=out).main()
    report = json.loads(out.read_text())
    assert report["results"]["AP"] >= 0.0 and "a" in json.dumps(report["scenes"])

    # benchmark: --dataset toy in a subprocess whose workers find the plugin through the environment; its default
    # scenes (["b"]) come from the profile.
    bench = tmp_path / "bench"
    env = {"NVSMASK3D_DATASETS": "toy_dataset:PROFILE",
           "PYTHONPATH": os.pathsep.join([str(REPO), str(toy_plugin), os.environ.get("PYTHONPATH", "")])}
    proc = run_cli(["benchmark", "--dataset", "toy", "--data", str(data), "--output", str(bench), "--steps", "10",
                    "--save-every", "10", "--device", "cpu", "--no-live", *clip_args(tiny_clip)], cwd=tmp_path, env=env)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    summary = json.loads((bench / "summary.json").read_text())
    assert summary["dataset"] == "toy" and summary["scenes"] == ["b"] and summary["missing"] == {}
    assert json.loads((bench / "scenes" / "b" / "status.json").read_text())["stage"] == "done"
    assert "# nvsmask3d benchmark: toy" in (bench / "tables.md").read_text()
