"""The one record a dataparser hands to the evaluation side: :class:`SceneMetadata`.

Every nvsmask3d dataparser writes ``metadata["dataset"]`` (its dataset profile's name) and ``metadata["scene"]`` (a
:class:`SceneMetadata`) into its ``DataparserOutputs``, beside nerfstudio's own ``points3D_xyz`` / ``points3D_rgb``.
Consumers read ``SceneMetadata.of(outputs.metadata)`` and never parse string keys, sniff the dataparser's class
name or compare a dataset's name: what differs between datasets travels in :class:`DatasetDefaults`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Literal, Mapping, Optional, Tuple

from nvsmask3d.console import UserInputError
from nvsmask3d.settings.headline import Headline

ExportFormat = Literal["scannet", "scannetpp"]
"""The benchmark file formats (:mod:`nvsmask3d.data.benchmark_io`): ScanNet's text masks, ScanNet++'s RLE JSON."""


@dataclass(frozen=True)
class DatasetDefaults:
    """What differs between datasets on the evaluation side: the paper's settings for the dataset, its class list and
    its benchmark format. The dataset's profile (:mod:`nvsmask3d.datasets`) holds one, the only place the values
    are given (so no field has a default here); its dataparser copies it into every scene's :class:`SceneMetadata`.
    The profile checks the values against the options' ranges (:mod:`nvsmask3d.settings.ranges`)."""

    depth_tolerance: float
    """Visibility depth tolerance delta in metres (docs/method.md#visibility), what ``--depth-threshold`` left
    unset means."""
    top_k: int
    """Reference views per proposal, what ``--top-k`` left unset means."""
    class_list: str
    """The registered class list the scene is labelled with and scored against (a dataset profile's
    ``class_lists``)."""
    export_format: ExportFormat = "scannet"
    """The format ``--export-predictions`` writes."""
    headline: Optional[Headline] = None
    """Which AP the dataset's literature reports, what ``--headline`` left unset means
    (:mod:`nvsmask3d.settings.headline`). Not given here: the dataset profile fills in its ``headline`` (so None only
    in defaults no profile holds yet)."""


@dataclass(frozen=True)
class SceneMetadata:
    """What the views, prompts and evaluation need to know about a scene, besides its cameras and points."""

    dataset: str
    """The name of the scene's dataset profile (results, messages); its settings are in ``defaults``."""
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
    depth_K: Optional[Tuple[Tuple[float, float, float], ...]] = None
    """3x3 matrix of the depth camera at ``depth_size`` (continuous convention) when depth comes from a camera of
    its own sharing the colour camera's pose (ScanNet's ``intrinsic_depth.txt``); None: the colour camera scaled to
    ``depth_size``."""
    depth_origin: Optional[str] = None
    """Where the depth maps came from ('sensor', 'remap', ...); None: the dataset's sensor."""
    ignore_mask_path: Optional[Path] = None
    """ScanNet++: points the evaluation ignores (None: none)."""
    frame_names: Optional[List[str]] = None
    """Dataset frame name of every training camera, when the dataset names frames."""
    device: Optional[str] = None
    """ScanNet++ capture device ('dslr' or 'iphone'); None elsewhere."""
    unit_scale: Optional[float] = None
    """Scene units per metre when the scene's unit is not metres (a COLMAP capture: derived from its points and
    cameras, :mod:`nvsmask3d.data.scene_scale`); the lengths given in metres (δ, the fusion voxel) are multiplied
    by it. None: the scene is in metres (every scanned dataset, a depth device's capture)."""
    defaults: DatasetDefaults = field(kw_only=True)
    """The dataset's evaluation settings (top-k, depth tolerance, class list, export format): its profile's."""

    def __post_init__(self) -> None:
        if not self.dataset or not isinstance(self.defaults, DatasetDefaults):
            raise ValueError(f"SceneMetadata needs a dataset name and DatasetDefaults, got {self.dataset!r}, "
                             f"{type(self.defaults).__name__}")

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
                "the dataparser of this run wrote no nvsmask3d scene metadata; train with one of the nvsmask3d "
                "dataparsers (nvsmask3d-<dataset>, listed by ns-train nvsmask3d --help)"
            )
        return scene
