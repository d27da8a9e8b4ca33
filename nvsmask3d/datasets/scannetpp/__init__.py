"""ScanNet++ (``nvsmask3d-scannetpp``): DSLR or iPhone captures. The profile is here; the dataparser and its readers,
which import nerfstudio, are the other modules of this folder."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

from nvsmask3d.data.classes import ClassListFiles
from nvsmask3d.data.scene_metadata import DatasetDefaults
from nvsmask3d.datasets.profile import DatasetProfile

DEFAULTS = DatasetDefaults(depth_tolerance=0.05, top_k=5, class_list="scannetpp", export_format="scannetpp")
"""The paper's ScanNet++ settings (docs/method.md#visibility): delta 0.05 m, 5 reference views, the benchmark's RLE
format."""

VAL_SPLIT = Path("splits") / "nvs_sem_val.txt"
"""ScanNet++'s validation split list, relative to its root (the paper's 50 scenes)."""

# The dataparser module imports nerfstudio: it is imported when a profile function is called, not with the profile.


def _dataparser_config(data: Path, scene: str, cache_dir: Path):
    from nvsmask3d.datasets.scannetpp.dataparser import ScanNetppDataParserConfig

    return ScanNetppDataParserConfig(data=Path(data), sequence=scene, cache_dir=Path(cache_dir))


def _list_scenes(root: Path) -> List[str]:
    from nvsmask3d.datasets.scannetpp.dataparser import list_scenes

    return list_scenes(root)


def _resolve_scene_dir(root: Path, scene: str) -> Path:
    from nvsmask3d.datasets.scannetpp.dataparser import resolve_scene_dir

    return resolve_scene_dir(root, scene)[0]


def _default_scenes(root: Path, found: List[str]) -> Optional[List[str]]:
    """The validation split (the paper's 50 scenes) when the root has splits/nvs_sem_val.txt."""
    split = Path(root) / VAL_SPLIT
    if not split.is_file():
        return None
    return [ln.strip() for ln in split.read_text().splitlines() if ln.strip()]


PROFILE = DatasetProfile(
    name="scannetpp",
    description="ScanNet++ (DSLR undistorted images or iPhone RGB-D); world = mesh frame in metres, points = "
    "mesh_aligned_0.05.ply vertices in file order",
    defaults=DEFAULTS,
    dataparser_config=_dataparser_config,
    list_scenes=_list_scenes,
    resolve_scene_dir=_resolve_scene_dir,
    default_scenes=_default_scenes,
    frame_stride=5,
    aliases=("scannet++", "scannet_pp", "scannet-pp"),
    headline="scene-mean",  # the NVSMask3D paper averages the per-scene APs
    # The top-100 semantic classes (label id = 0-based line), of which the instance benchmark scores 84.
    class_lists={"scannetpp": ClassListFiles(__name__, "scannetpp_top100.txt", "scannetpp_top100_instance.txt")},
)
