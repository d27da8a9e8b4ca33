"""ScanNet (``nvsmask3d-scannet``): ScanNet v2 scenes labelled with ScanNet200 (profile ``scannet200``) or ScanNet20
(profile ``scannet``). The profiles are here; the dataparser and the ground-truth converter, which import nerfstudio,
are the other modules of this folder.

The paper does not evaluate ScanNet: the defaults are OpenMask3D's ScanNet200 settings (docs/scannet.md): 5 reference
views, depth tolerance 0.2 m, every 10th frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

from nvsmask3d.data.classes import ClassListFiles
from nvsmask3d.data.scene_metadata import DatasetDefaults
from nvsmask3d.datasets.profile import DatasetProfile

TOP_K = 5
"""OpenMask3D's ``top_k`` on ScanNet200 (also the paper's ScanNet++ value)."""
DEPTH_TOLERANCE = 0.2
"""OpenMask3D's ``vis_threshold`` on ScanNet200, in metres: ScanNet's structured-light depth, its colour-to-depth
registration and its poses are coarser than ScanNet++'s, for which the paper uses 0.05."""
FRAME_STRIDE = 10
"""Every 10th frame of the ~30 fps stream (OpenMask3D's and Open-YOLO 3D's ``frequency``)."""

VAL_SPLITS = ("scannetv2_val.txt", "splits/scannetv2_val.txt", "val_scenes_scannet200.txt")
"""The official validation list (ScanNet's Tasks/Benchmark/scannetv2_val.txt; OpenMask3D ships the same 312
scenes as val_scenes_scannet200.txt), looked up under the dataset root in this order."""

# The dataparser module imports nerfstudio: it is imported when a profile function is called, not with the profile.


def _config(classes: str):
    def make(data: Path, scene: str, cache_dir: Path):
        from nvsmask3d.datasets.scannet.dataparser import ScanNetDataParserConfig

        return ScanNetDataParserConfig(data=Path(data), sequence=scene, classes=classes, cache_dir=Path(cache_dir))

    return make


def _list_scenes(root: Path) -> List[str]:
    from nvsmask3d.datasets.scannet.dataparser import list_scenes

    return list_scenes(root)


def _resolve_scene_dir(root: Path, scene: str) -> Path:
    from nvsmask3d.datasets.scannet.dataparser import resolve_scene_dir

    return resolve_scene_dir(root, scene)


def _default_scenes(root: Path, found: List[str]) -> Optional[List[str]]:
    """The official validation scenes when the root has a split file (:data:`VAL_SPLITS`)."""
    split = next((Path(root) / s for s in VAL_SPLITS if (Path(root) / s).is_file()), None)
    if split is None:
        return None
    return [ln.strip() for ln in split.read_text().splitlines() if ln.strip()]


CLASS_LISTS = {
    "scannet200": ClassListFiles(__name__, "scannet200.json"),
    "scannet20": ClassListFiles(__name__, "scannet.json"),
    "scannet": ClassListFiles(__name__, "scannet.json"),
}
"""ScanNet200's 200 classes (label ids of the ``id`` column of ``scannetv2-labels.combined.tsv``), 198 evaluated (all
but wall and floor) with the head / common / tail split of ``scannet200_splits.py`` (docs/scannet.md); ScanNet20's
18 evaluated NYU40 classes (the benchmark's 20 less wall and floor), also named ``scannet``."""


def _profile(name: str, classes: str, description: str, aliases=()) -> DatasetProfile:
    return DatasetProfile(
        name=name,
        description=description,
        defaults=DatasetDefaults(depth_tolerance=DEPTH_TOLERANCE, top_k=TOP_K, class_list=classes,
                                 export_format="scannet"),
        dataparser_config=_config(classes),
        list_scenes=_list_scenes,
        resolve_scene_dir=_resolve_scene_dir,
        default_scenes=_default_scenes,
        frame_stride=FRAME_STRIDE,
        aliases=tuple(aliases),
        headline="pooled",  # ScanNet's benchmark script, OpenMask3D and Open-YOLO 3D pool every scene
        class_lists={n: f for n, f in CLASS_LISTS.items() if (n == "scannet200") == (classes == "scannet200")},
    )


PROFILE = _profile("scannet200", "scannet200", "ScanNet v2 with ScanNet200's 200 classes (.sens export, OpenMask3D "
                   "or Open-YOLO 3D copies); world = mesh frame in metres, points = <scene>_vh_clean_2.ply vertices",
                   aliases=("scannet-200", "scannet_200"))
"""ScanNet200: the dataparser's default (``--classes scannet200``)."""
SCANNET20 = _profile("scannet", "scannet20", "ScanNet v2 with the 18 evaluated ScanNet20 classes (the dataparser "
                     "with --classes scannet20)", aliases=("scannet20", "scannet-20", "scannetv2"))
"""ScanNet20: the same scenes and dataparser with ``--classes scannet20``."""


def profile_for(classes: str) -> DatasetProfile:
    """The profile of a ``--classes`` value of the dataparser."""
    return SCANNET20 if classes == "scannet20" else PROFILE
