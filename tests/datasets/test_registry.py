"""The registry of dataset profiles: the class lists each profile names, found by name (nvsmask3d.datasets.registry)."""

from __future__ import annotations

import dataclasses
import json
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "nvsmask3d"

TOY_PACKAGE = '''
"""A dataset outside the package that brings its own class list (toy.json beside this file)."""

from nvsmask3d.data.classes import ClassListFiles
from nvsmask3d.data.scene_metadata import DatasetDefaults
from nvsmask3d.datasets import replica
from nvsmask3d.datasets.profile import DatasetProfile

PROFILE = DatasetProfile(
    name="toyclasses",
    description="Replica's layout with a class list of its own",
    defaults=DatasetDefaults(depth_tolerance=0.3, top_k=2, class_list="toy"),
    dataparser_config=replica.PROFILE.dataparser_config,
    list_scenes=replica.PROFILE.list_scenes,
    resolve_scene_dir=replica.PROFILE.resolve_scene_dir,
    class_lists={"toy": ClassListFiles(__name__, "toy.json")},
)
'''


@pytest.fixture
def fresh_registry(monkeypatch):
    from nvsmask3d.datasets import registry

    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "PROFILES", dict(registry.PROFILES))
    monkeypatch.delenv("NVSMASK3D_DATASETS", raising=False)
    return registry


def test_every_class_list_is_read_from_its_datasets_folder(fresh_registry):
    """The class lists lie beside the dataset that names them; data/ holds none and names no dataset."""
    names = {}
    for profile in fresh_registry.PROFILES.values():
        for name, files in profile.class_lists.items():
            folder = PACKAGE.joinpath(*files.package.split(".")[1:])
            assert folder.parent == PACKAGE / "datasets", (name, files.package)
            for filename in filter(None, (files.labels, files.evaluated)):
                assert (folder / filename).is_file(), (name, filename)
            names[name] = profile.name
    assert names == {"replica": "replica", "scannetpp": "scannetpp", "scannet200": "scannet200",
                     "scannet20": "scannet", "scannet": "scannet"}
    assert fresh_registry.class_list_names() == ["replica", "scannetpp", "scannet200", "scannet20", "scannet"]
    assert sorted(p.name for p in (PACKAGE / "data" / "classes").iterdir()) == ["scannet_colours.json"]  # a palette
    text = (PACKAGE / "data" / "classes.py").read_text()
    assert not [name for name in names if f'"{name}"' in text]


def test_the_lists_are_the_same_as_before(fresh_registry):
    sizes = {name: (len(c.names), len(c.eval_names), c.eval_names[0], c.eval_names[-1], sorted(c.groups))
             for name in fresh_registry.class_list_names() for c in [fresh_registry.get_class_list(name)]}
    assert sizes == {
        "replica": (48, 48, "basket", "rug", []),
        "scannetpp": (100, 84, "table", "marker", []),
        "scannet200": (200, 198, "chair", "mattress", ["common", "head", "tail"]),
        "scannet20": (18, 18, "cabinet", "otherfurniture", []),
        "scannet": (18, 18, "cabinet", "otherfurniture", []),
    }
    assert fresh_registry.get_class_list("scannet20").name == "scannet20"
    assert fresh_registry.get_class_list("replica") is fresh_registry.get_class_list("replica")  # read once


def test_an_unknown_class_list_is_one_line_naming_the_registered_ones(fresh_registry):
    from nvsmask3d.console import UserInputError

    with pytest.raises(UserInputError) as err:
        fresh_registry.get_class_list("nyu40")
    assert str(err.value) == ("unknown class list 'nyu40': choose one of replica, scannetpp, scannet200, scannet20, "
                              "scannet")


def test_a_plugin_profile_brings_its_own_class_list(fresh_registry, tmp_path: Path, monkeypatch):
    package = tmp_path / "plugin" / "toy_classes"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(textwrap.dedent(TOY_PACKAGE))
    (package / "toy.json").write_text(json.dumps({"classes": [{"id": 1, "name": "mug"}, {"id": 7, "name": "floor"}],
                                                  "not_evaluated": ["floor"]}))
    monkeypatch.syspath_prepend(str(tmp_path / "plugin"))
    monkeypatch.setenv("NVSMASK3D_DATASETS", "toy_classes:PROFILE")

    toy = fresh_registry.get_class_list("toy")
    assert (toy.name, toy.names, toy.ids, toy.eval_names, toy.eval_ids) == ("toy", ("mug", "floor"), (1, 7),
                                                                            ("mug",), (1,))
    assert fresh_registry.class_list_names()[-1] == "toy"
    assert fresh_registry.get_profile("toyclasses").defaults.class_list == "toy"
    # a profile that names no headline (written before there was one) leads with the scene mean
    toy_profile = fresh_registry.get_profile("toyclasses")
    assert toy_profile.headline == toy_profile.defaults.headline == "scene-mean"


def test_dataset_defaults_come_only_from_a_profile_and_are_range_checked():
    """DatasetDefaults gives no dataset's values; a profile's defaults meet the options' ranges."""
    from nvsmask3d.console import UserInputError
    from nvsmask3d.data.scene_metadata import DatasetDefaults
    from nvsmask3d.datasets import replica
    from nvsmask3d.datasets.registry import DEFAULT_DATASET, fallback_profile

    required = [f.name for f in dataclasses.fields(DatasetDefaults) if f.default is dataclasses.MISSING]
    assert required == ["depth_tolerance", "top_k", "class_list"]
    assert fallback_profile().name == DEFAULT_DATASET == "replica"
    cases = [
        (dict(defaults=DatasetDefaults(depth_tolerance=0.4, top_k=0, class_list="replica")),
         "--top-k must be in [1, 100], got 0"),
        (dict(defaults=DatasetDefaults(depth_tolerance=0.0, top_k=15, class_list="replica")),
         "--depth-threshold must be in (0, 10], got 0.0"),
        (dict(frame_stride=0), "--frame-stride must be in [1, 10000], got 0"),
    ]
    for change, line in cases:
        with pytest.raises(UserInputError) as err:
            dataclasses.replace(replica.PROFILE, **change)
        assert str(err.value) == line


def test_a_frame_stride_left_unset_is_the_profiles(tiny_demo_root: Path, tmp_path: Path):
    from nvsmask3d.data.scene_metadata import SceneMetadata
    from nvsmask3d.datasets import replica
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParser, ReplicaDataParserConfig

    class EveryThird(ReplicaDataParser):
        profile = dataclasses.replace(replica.PROFILE, frame_stride=3)

    def frames(target, **options):
        config = ReplicaDataParserConfig(_target=target, data=tiny_demo_root, sequence="demo",
                                         cache_dir=tmp_path / "cache", **options)
        return SceneMetadata.of(config.setup().get_dataparser_outputs().metadata).frame_indices

    every = frames(ReplicaDataParser)
    assert replica.PROFILE.frame_stride == 1 and len(every) >= 4
    assert frames(EveryThird) == every[::3]
    assert frames(EveryThird, frame_stride=2) == every[::2]
