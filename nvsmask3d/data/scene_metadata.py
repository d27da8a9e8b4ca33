"""The one record a dataparser hands to the evaluation side: :class:`SceneMetadata`.

Every nvsmask3d dataparser writes ``metadata["dataset"]`` (``"replica"`` or ``"scannetpp"``) and
``metadata["scene"]`` (a :class:`SceneMetadata`) into its ``DataparserOutputs``, beside nerfstudio's own
``points3D_xyz`` / ``points3D_rgb``. Consumers read ``SceneMetadata.of(outputs.metadata)`` and never parse string
keys or sniff the dataparser's class name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Literal, Mapping, Optional, Tuple

from nvsmask3d.console import UserInputError

Dataset = Literal["replica", "scannetpp"]
DATASETS: Tuple[str, ...] = ("replica", "scannetpp")


@dataclass(frozen=True)
class SceneMetadata:
    """What the views, prompts and evaluation need to know about a scene, besides its cameras and points."""

    dataset: Dataset
    """Which dataset's paper defaults apply (top-k, depth tolerance, class list)."""
    scene_name: str
    """Scene name (results, exports, cache keys)."""
    layout: str
    """The on-disk layout that was read, e.g. 'openyolo3d', 'nice-slam', 'scannetpp-dslr'."""
    points_path: Optional[Path]
    """The file the points (one Gaussian each, in file order) were read from."""
    points_source: str
    """How the points were made: 'mesh', 'ply' or 'fused' (from the RGB-D frames)."""
    proposals_path: Optional[Path]
    """Class-agnostic 3D mask proposals of the scene (None: none found)."""
    gt_path: Optional[Path]
    """Instance ground truth, one label_id·1000+instance per point (None: none)."""
    frame_indices: List[int]
    """Dataset frame index of every training camera (time order for the top-k views)."""
    depth_filenames: Optional[List[Path]] = None
    """One sensor (or mesh-rendered) depth PNG per training camera; None: the dataset has no depth."""
    depth_unit_scale_factor: float = 1.0
    """Metres per stored depth unit."""
    depth_size: Optional[Tuple[int, int]] = None
    """(width, height) of the depth maps when they differ from the images; None: read from the first file."""
    depth_origin: Optional[str] = None
    """Where the depth maps came from ('sensor', 'remap', ...); None: the dataset's sensor."""
    ignore_mask_path: Optional[Path] = None
    """ScanNet++: points the evaluation ignores (None: none)."""
    frame_names: Optional[List[str]] = None
    """Dataset frame name of every training camera, when the dataset names frames."""
    device: Optional[str] = None
    """ScanNet++ capture device ('dslr' or 'iphone'); None elsewhere."""

    def __post_init__(self) -> None:
        if self.dataset not in DATASETS:
            raise ValueError(f"SceneMetadata.dataset must be one of {DATASETS}, got {self.dataset!r}")

    @property
    def has_sensor_depth(self) -> bool:
        return bool(self.depth_filenames)

    @property
    def depth_source(self) -> Literal["sensor", "rendered"]:
        """Where the visibility stage gets depth: the listed maps, or rendered from the trained Gaussians."""
        return "sensor" if self.has_sensor_depth else "rendered"

    @staticmethod
    def of(metadata: Mapping) -> "SceneMetadata":
        """The record a dataparser wrote into ``DataparserOutputs.metadata``."""
        scene = metadata.get("scene")
        if not isinstance(scene, SceneMetadata):
            raise UserInputError(
                "the dataparser of this run wrote no nvsmask3d scene metadata; train with the nvsmask3d-replica or "
                "nvsmask3d-scannetpp dataparser"
            )
        return scene
