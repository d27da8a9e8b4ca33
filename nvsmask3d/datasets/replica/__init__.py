"""Replica (``nvsmask3d-replica``): the OpenYOLO3D and NICE-SLAM releases. The profile is here; the dataparser, which
imports nerfstudio, is :mod:`nvsmask3d.datasets.replica.dataparser`."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

from nvsmask3d.data.classes import ClassListFiles
from nvsmask3d.data.scene_metadata import DatasetDefaults
from nvsmask3d.datasets.profile import DatasetProfile

DEFAULTS = DatasetDefaults(depth_tolerance=0.4, top_k=15, class_list="replica", export_format="scannet")
"""The paper's Replica settings (docs/method.md#visibility): delta 0.4 m, 15 reference views; the 48 Replica instance
classes of OpenYOLO3D / OpenMask3D (``replica.json``, all evaluated: floor, ceiling, wall and undefined are not in
the list, hence void)."""

PAPER_SCENES = ("office0", "office1", "office2", "office3", "office4", "room0", "room1", "room2")
"""The 8 Replica scenes of the paper."""

# The dataparser module imports nerfstudio: it is imported when a profile function is called, not with the profile.


def _dataparser_config(data: Path, scene: str, cache_dir: Path):
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    return ReplicaDataParserConfig(data=Path(data), sequence=scene, cache_dir=Path(cache_dir))


def _list_scenes(root: Path) -> List[str]:
    from nvsmask3d.datasets.replica.dataparser import list_scenes

    return list_scenes(root)


def _resolve_scene_dir(root: Path, scene: str) -> Path:
    from nvsmask3d.datasets.replica.dataparser import resolve_scene_dir

    return resolve_scene_dir(root, scene)


def _default_scenes(root: Path, found: List[str]) -> Optional[List[str]]:
    """The paper's 8 scenes when the root has all of them."""
    return list(PAPER_SCENES) if all(s in found for s in PAPER_SCENES) else None


PROFILE = DatasetProfile(
    name="replica",
    description="Replica (OpenYOLO3D or NICE-SLAM release, detected automatically); world = mesh frame in metres, "
    "points = mesh vertices in file order, or fused from the RGB-D frames when there is no mesh",
    defaults=DEFAULTS,
    dataparser_config=_dataparser_config,
    list_scenes=_list_scenes,
    resolve_scene_dir=_resolve_scene_dir,
    default_scenes=_default_scenes,
    frame_stride=1,
    headline="scene-mean",  # the NVSMask3D paper's Table 1 averages the per-scene APs
    class_lists={"replica": ClassListFiles(__name__, "replica.json")},
)
