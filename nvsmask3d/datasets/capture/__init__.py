"""Own captures (``nvsmask3d-capture``): what ``ns-process-data`` writes from phone images, COLMAP, Record3D,
Polycam, ... The profile is here; the dataparser, which imports nerfstudio, is
:mod:`nvsmask3d.datasets.capture.dataparser`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import List

from nvsmask3d.datasets import scannetpp
from nvsmask3d.datasets.profile import DatasetProfile

DEFAULTS = replace(scannetpp.DEFAULTS, export_format="scannet")
"""A phone capture is closest to ScanNet++'s iPhone scenes: ScanNet++'s delta (in scene units) and reference views;
without ``--vocabulary`` the proposals are labelled with ScanNet++'s indoor classes; exports in ScanNet's text
format."""

# The dataparser module imports nerfstudio: it is imported when a profile function is called, not with the profile.


def _dataparser_config(data: Path, scene: str, cache_dir: Path):
    from nvsmask3d.datasets.capture.dataparser import CaptureDataParserConfig

    return CaptureDataParserConfig(data=Path(data), sequence=scene, cache_dir=Path(cache_dir))


def _list_scenes(root: Path) -> List[str]:
    from nvsmask3d.datasets.capture.dataparser import list_scenes

    return list_scenes(root)


def _resolve_scene_dir(root: Path, scene: str) -> Path:
    from nvsmask3d.datasets.capture.dataparser import resolve_scene_dir

    return resolve_scene_dir(root, scene)


PROFILE = DatasetProfile(
    name="capture",
    description="Own captures processed by ns-process-data (transforms.json); world = the poses' frame, points = "
    "ply_file_path vertices in file order, or fused from the depth maps",
    defaults=DEFAULTS,
    dataparser_config=_dataparser_config,
    list_scenes=_list_scenes,
    resolve_scene_dir=_resolve_scene_dir,
    frame_stride=1,
    headline="scene-mean",  # one scene at a time, as the paper reports its own scenes
)
