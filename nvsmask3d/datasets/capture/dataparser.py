"""Own-capture dataparser (``nvsmask3d-capture``): the folder ``ns-process-data`` writes (``transforms.json``,
images, optional depth maps, ``ply_file_path``), read as the other nvsmask3d dataparsers read their datasets.

World frame = the frame of ``transforms.json`` (ns-process-data's, after its ``applied_transform``), untouched: no
re-orientation, centring or scaling (nerfstudio's own dataparser does those; here poses, depth and points must keep
agreeing). Poses go from nerfstudio's OpenGL camera axes to OpenCV once
(:func:`~nvsmask3d.datasets.capture.transforms.nerfstudio_c2w_to_opencv`); non-rigid poses are refused, rotations
re-orthonormalised (:mod:`nvsmask3d.datasets.base`). Lens distortion is not modelled: frames with distortion
coefficients are used as pinhole frames, with one note.

Points: the vertices of ``ply_file_path`` in file order (COLMAP's ``sparse_pc.ply``, a Polycam mesh), or, without
a PLY, the depth maps of the training frames fused into a voxel-averaged cloud cached under ``cache_dir``. A capture
with neither is refused in one line. Proposals: ``proposals_path``, else the built-in geometric generator
(:mod:`nvsmask3d.data.geometric_proposals`), written once as ``.npz`` under ``cache_dir`` and read from there like
any proposals file. Ground truth: ``gt_path`` (one label_id*1000+instance per point), when you have one, in the
label ids of ``classes`` (a packaged class list), which also names the classes the proposals are labelled with.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import List, Literal, Optional, Tuple, Type

import numpy as np
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data import io as dio
from nvsmask3d.data.benchmark_io import read_ground_truth
from nvsmask3d.data.depth import check_depth_maps
from nvsmask3d.data.geometric_proposals import GeometricProposalConfig, geometric_proposals, write_proposals_npz
from nvsmask3d.data.images import check_listed_size, image_size
from nvsmask3d.data.intrinsics import scale_intrinsics
from nvsmask3d.data.rgbd_fusion import FusionSettings, RGBDFrame, depth_sample_points, ply_or_fused_points
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.data.scene_scale import REFERENCE_DISTANCE_M, SceneUnit, scaled_length, units_per_metre
from nvsmask3d.datasets.base import (
    ParsedScene,
    SceneDataParser,
    SceneDataParserConfig,
    check_sizes,
    check_split_options,
    checked_split,
    stride_positions,
    valid_poses,
)
from nvsmask3d.datasets.capture import PROFILE
from nvsmask3d.datasets.capture.transforms import (
    TRANSFORMS_NAME,
    CaptureListing,
    nerfstudio_c2w_to_opencv,
    read_transforms,
)
from nvsmask3d.datasets.registry import class_list_names, get_class_list
from nvsmask3d.settings.identity import digest

LAYOUT = "nerfstudio"
_CACHE_VERSION = 1

VOXEL_SIZE_M = 0.01
"""Voxel side of a fused cloud in metres; ``--voxel-size`` left unset is this, in the scene's unit."""


@dataclass
class CaptureDataParserConfig(SceneDataParserConfig):
    """Own captures processed by ns-process-data (transforms.json), world = the poses' frame, untouched."""

    _target: Type = field(default_factory=lambda: CaptureDataParser)
    """Target class to instantiate."""
    data: Path = Path("capture")
    """The folder ns-process-data wrote (holding transforms.json), or a folder of such folders (then --sequence)."""
    sequence: Optional[str] = None
    """Capture folder under --data; may be omitted when --data is the capture folder."""
    downscale_factor: int = 1
    """Read the images from images_<factor>/ (ns-process-data writes images_2, _4, _8); 1: the listed ones."""
    depth_unit_scale_factor: float = 1e-3
    """Scene units per stored depth value (nerfstudio's convention: 1e-3, depth PNGs in millimetres)."""
    scene_unit: Literal["auto", "metres", "arbitrary"] = "auto"
    """Unit of the poses, points and depth maps. metres: the lengths given in metres (eval's δ, the fusion voxel)
    are used as they are. arbitrary: they are scaled to the scene, by its median camera-to-point distance over
    3 m (docs/capture.md#scene-units). auto: arbitrary for COLMAP's poses (frames with colmap_im_id) and for a
    capture without depth maps, metres for one with depth maps (Record3D, Polycam: devices that track in
    metres)."""
    voxel_size: Optional[float] = None
    """Voxel side (scene units) of the cloud fused from the depth maps (only without ply_file_path). None: 0.01 m
    in the scene's unit (--scene-unit)."""
    fusion_pixel_stride: int = 2
    """Back-project every N-th depth pixel in both directions when fusing."""
    fusion_max_depth: Optional[float] = None
    """Ignore depths beyond this (scene units) when fusing; None keeps all."""
    generator: GeometricProposalConfig = field(default_factory=GeometricProposalConfig)
    """Settings of the built-in proposal generator (used without proposals_path)."""
    classes: Optional[str] = None
    """The registered class list the capture is labelled with (without --vocabulary) and its ground truth is scored
    against (replica, scannetpp, scannet20, scannet200, or a plugin's). None: the capture profile's."""


def is_capture(folder: Path) -> bool:
    return (Path(folder) / TRANSFORMS_NAME).is_file()


def list_scenes(root: Path) -> List[str]:
    """Names of the sub-folders of ``root`` holding a transforms.json, sorted."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.is_dir() and is_capture(p))


def resolve_scene_dir(data: Path, sequence: Optional[str]) -> Path:
    """The capture folder for ``--data`` and ``--sequence`` (see :class:`CaptureDataParserConfig`)."""
    data = Path(data)
    if not data.is_dir():
        raise UserInputError(f"{data}: capture folder not found (expected the folder ns-process-data wrote)")
    if is_capture(data) and (sequence is None or sequence == data.name):
        return data
    if sequence is None:
        found = list_scenes(data)
        if found:
            raise UserInputError(f"{data}: holds several captures; pass --sequence, one of: {', '.join(found)}")
        raise UserInputError(
            f"{data}: no {TRANSFORMS_NAME} here; process the images first: ns-process-data images --data <photos> "
            f"--output-dir {data}"
        )
    scene = data / sequence
    if not is_capture(scene):
        found = list_scenes(data)
        raise UserInputError(f"{scene}: no {TRANSFORMS_NAME}; captures in {data}: {', '.join(found) or 'none'}")
    return scene


def given_file(path: Optional[Path], option: str) -> Optional[Path]:
    """``path`` when it is a file, None when not given; a missing one is one line naming the option."""
    if path is None:
        return None
    if not Path(path).is_file():
        raise UserInputError(f"{option} {path}: file not found")
    return Path(path)


@dataclass
class CaptureFrames:
    """The usable frames of a capture (after the stride, with finite poses)."""

    image_paths: List[Path]
    depth_paths: Optional[List[Path]]
    c2w_cv: np.ndarray
    """[F, 4, 4] camera-to-world, OpenCV axes."""
    K: np.ndarray
    """[F, 3, 3] at ``size``, continuous pixel convention."""
    size: Tuple[int, int]
    positions: List[int]
    """Index of each frame in the path-sorted listing (time order for the top-k views)."""


def usable_frames(folder: Path, listing: CaptureListing, stride: int) -> CaptureFrames:
    """The frames of ``listing`` to train on: strided, finite and rigid poses, one image size, intrinsics at it."""
    picked = [listing.frames[i] for i in stride_positions(len(listing.frames), stride)]
    has_depth = [f.depth_path is not None for f in picked]
    if any(has_depth) and not all(has_depth):
        missing = next(f.name for f in picked if f.depth_path is None)
        raise UserInputError(
            f"{listing.path}: {has_depth.count(True)} of {len(picked)} frames have a depth_file_path, {missing} has "
            "none; give every frame a depth map or none"
        )
    c2w = nerfstudio_c2w_to_opencv(np.stack([f.c2w_gl for f in picked]))
    finite, c2w = valid_poses(c2w, [f.name for f in picked], listing.path)
    kept = [f for f, ok in zip(picked, finite) if ok]
    positions = [p for p, ok in zip(stride_positions(len(listing.frames), stride), finite) if ok]
    images = [f.image_path for f in kept]
    size = check_sizes(images, "image")
    for f in kept:  # intrinsics of another aspect (a turned frame) would be stretched to fit the image
        check_listed_size(f.size, size, f"{listing.path} frame {f.name}", f.image_path)
    K = np.stack([scale_intrinsics(f.K, f.size, size) if f.size != size else f.K for f in kept])
    distorted = [f for f in kept if f.distortion]
    if distorted:
        coeffs = ", ".join(f"{k}={v:.3g}" for k, v in distorted[0].distortion.items())
        CONSOLE.print(f"{escape(str(listing.path))}: lens distortion ({coeffs}) is not modelled; the "
                      f"{len(distorted)} frame(s) are used as pinhole images", soft_wrap=True, highlight=False)
    depths = [f.depth_path for f in kept] if all(has_depth) else None
    return CaptureFrames(images, depths, c2w[finite], K, size, positions)


def rgbd_frames(frames: CaptureFrames, train: List[int]) -> List[RGBDFrame]:
    """The training frames as RGB-D frames to fuse (none without depth maps)."""
    if frames.depth_paths is None:
        return []
    return [RGBDFrame(frames.image_paths[i], frames.depth_paths[i], frames.K[i], frames.c2w_cv[i]) for i in train]


def capture_unit(option: str, listing: CaptureListing, frames: CaptureFrames) -> Tuple[SceneUnit, str]:
    """The capture's unit under ``--scene-unit`` and why, in words (see :class:`CaptureDataParserConfig`)."""
    if option != "auto":
        return option, f"--scene-unit {option}"  # type: ignore[return-value]
    if listing.colmap:
        return "arbitrary", "COLMAP poses (colmap_im_id)"
    if frames.depth_paths is None:
        return "arbitrary", "no depth maps"
    return "metres", "depth maps"


def capture_points(folder: Path, listing: CaptureListing, frames: CaptureFrames, train: List[int],
                   config: CaptureDataParserConfig, name: str,
                   voxel_size: float) -> Tuple[np.ndarray, np.ndarray, Path, str]:
    """The points: ``ply_file_path``'s vertices, or the (cached) fusion of the training frames' depth maps
    (``voxel_size``: the voxel side in scene units).

    Returns:
        xyz [N, 3] float32, rgb [N, 3] uint8, the PLY they come from, and "ply" or "fused".
    """
    if listing.ply_path is None and frames.depth_paths is None:
        raise UserInputError(
            f"{listing.path}: no ply_file_path and no depth maps, so no scene points; process the capture with "
            "COLMAP (ns-process-data writes sparse_pc.ply) or from a device with depth"
        )
    rgbd = rgbd_frames(frames, train)
    fusion = FusionSettings(1.0 / config.depth_unit_scale_factor, voxel_size, config.fusion_pixel_stride,
                            config.fusion_max_depth)
    return ply_or_fused_points(listing.ply_path, "ply", rgbd, fusion, config.cache_folder(name), name, folder,
                               f"depth_unit_scale_factor={config.depth_unit_scale_factor}")


def checked_ground_truth(path: Optional[Path], classes: str) -> Tuple[Optional[Path], int]:
    """``--gt-path`` when given, and its number of ids (one per point, checked by the caller once the points are
    known). Every labelled id's class (``id // 1000`` of the ids from 1000 up) must be one of the ``classes``
    list, else one line names the first foreign class id and the packaged lists that hold them all (ground truth
    of another label space would be scored as void, or as other classes)."""
    path = given_file(path, "--gt-path")
    if path is None:
        return None, 0
    class_list = get_class_list(classes)
    ids = read_ground_truth(path)
    labels = set(np.unique(ids[ids >= 1000] // 1000).tolist())
    foreign = sorted(labels - set(class_list.ids))
    if foreign:
        fits = [name for name in class_list_names() if labels <= set(get_class_list(name).ids)]
        more = f" (and {len(foreign) - 1} more)" if len(foreign) > 1 else ""
        hint = (f"pass the --classes it was labelled with (lists that hold all its ids: {', '.join(fits)})" if fits
                else "no packaged class list holds all its ids")
        raise UserInputError(
            f"--gt-path {path}: label id {foreign[0]}{more} is not a class of --classes {classes}; {hint}"
        )
    return path, len(ids)


def generated_proposals(xyz: np.ndarray, points_path: Path, config: CaptureDataParserConfig, name: str) -> Path:
    """The built-in generator's proposals of the points, written once under ``cache_dir`` (keyed by the points
    and the settings) in the ``.npz`` form every proposals reader takes."""
    key = {"version": _CACHE_VERSION, "points": hashlib.sha256(np.ascontiguousarray(xyz).tobytes()).hexdigest(),
           "generator": asdict(config.generator)}
    path = dio.cache_file(config.cache_folder(name), name, "proposals", digest(key), ".npz")
    if path.is_file():
        return path
    start = time.perf_counter()
    found = geometric_proposals(xyz, config.generator)
    if len(found.masks) == 0:
        raise UserInputError(
            f"{points_path}: the geometric proposal generator found no object (every cluster is under "
            f"min_cluster_points={config.generator.min_cluster_points} points); pass --proposals-path or lower it"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    write_proposals_npz(path, found.masks)
    CONSOLE.log(f"Geometric proposals: {len(found.masks)} clusters after removing {len(found.planes)} plane(s), "
                f"{time.perf_counter() - start:.1f} s: {escape(str(path))}")
    return path


@dataclass
class CaptureDataParser(SceneDataParser):
    """Own-capture dataparser: see the module docstring."""

    config: CaptureDataParserConfig
    profile = PROFILE

    def __init__(self, config: CaptureDataParserConfig):
        super().__init__(config=config)

    def parse_scene(self) -> ParsedScene:
        cfg = self.config
        check_split_options(cfg.data, cfg.eval_interval, cfg.frame_stride)
        if cfg.downscale_factor < 1 or not cfg.depth_unit_scale_factor > 0:
            raise UserInputError(f"{cfg.data}: downscale_factor must be >= 1 and depth_unit_scale_factor > 0, got "
                                 f"{cfg.downscale_factor}, {cfg.depth_unit_scale_factor}")
        classes = cfg.classes if cfg.classes is not None else self.profile.defaults.class_list
        get_class_list(classes)  # an unknown name is one line, before any work
        folder = resolve_scene_dir(cfg.data, cfg.sequence)
        name = folder.resolve().name
        listing = read_transforms(folder, cfg.downscale_factor)
        frames = usable_frames(folder, listing, cfg.stride(self.profile))
        n = len(frames.image_paths)
        train, evals = checked_split(folder, n, cfg.eval_interval)
        if frames.depth_paths is not None:
            check_sizes(frames.depth_paths, "depth map")
            check_depth_maps(frames.depth_paths, 1.0 / cfg.depth_unit_scale_factor)
        gt, gt_count = checked_ground_truth(cfg.gt_path, classes)  # before fusing or generating anything
        unit, why = capture_unit(cfg.scene_unit, listing, frames)
        centres = frames.c2w_cv[train, :3, 3]
        unit_scale = median = None
        fused = listing.ply_path is None and frames.depth_paths is not None
        if unit == "arbitrary" and fused:  # the voxel needs the scale before the points exist
            sample = depth_sample_points(rgbd_frames(frames, train), 1.0 / cfg.depth_unit_scale_factor, frames.size,
                                         max_depth=cfg.fusion_max_depth)
            if len(sample) == 0:
                raise UserInputError(f"{folder}: no valid depth in the sampled depth maps, so no scene scale (check "
                                     f"the depth maps and depth_unit_scale_factor={cfg.depth_unit_scale_factor})")
            unit_scale, median = units_per_metre(sample, centres)
        voxel = cfg.voxel_size if cfg.voxel_size is not None else scaled_length(VOXEL_SIZE_M, unit_scale)
        xyz, rgb, points_path, source = capture_points(folder, listing, frames, train, cfg, name, voxel)
        if unit == "arbitrary" and unit_scale is None:
            unit_scale, median = units_per_metre(xyz, centres)
        if unit_scale is not None:
            CONSOLE.log(f"Scene unit of {escape(name)}: not metres ({why}); 1 m = {unit_scale:.4g} units (median "
                        f"camera-to-point distance {median:.4g} / {REFERENCE_DISTANCE_M:g} m): the lengths in metres "
                        "(eval's δ, the fusion voxel) are scaled by it; --scene-unit metres keeps them as given")
        if gt is not None and gt_count != len(xyz):
            raise UserInputError(f"--gt-path {gt}: {gt_count} lines, expected {len(xyz)} (one per point of "
                                 f"{points_path})")
        proposals = given_file(cfg.proposals_path, "--proposals-path")
        if proposals is None:
            proposals = generated_proposals(xyz, points_path, cfg, name)
        CONSOLE.log(f"Capture {escape(name)}: {n} frames ({len(train)} train, {len(evals)} eval), "
                    f"{frames.size[0]}x{frames.size[1]}, {len(xyz)} points from {source}")
        depth_size = image_size(frames.depth_paths[0], "depth map") if frames.depth_paths else None
        meta = SceneMetadata(
            dataset=self.profile.name,
            defaults=replace(self.profile.defaults, class_list=classes),
            scene_name=name,
            layout=LAYOUT,
            points_path=points_path,
            points_source=source,
            proposals_path=proposals,
            gt_path=gt,
            frame_indices=list(frames.positions),
            depth_filenames=list(frames.depth_paths) if frames.depth_paths else None,
            depth_unit_scale_factor=cfg.depth_unit_scale_factor,
            depth_size=depth_size,
            depth_origin="sensor" if frames.depth_paths else None,
            unit_scale=unit_scale,
        )
        return ParsedScene(meta=meta, image_paths=frames.image_paths, c2w_cv=frames.c2w_cv, K=frames.K,
                           image_size=frames.size, xyz=xyz, rgb=rgb, train=train, evals=evals)


__all__ = ["CaptureDataParser", "CaptureDataParserConfig"]


capture_dataparser = DataParserSpecification(config=CaptureDataParserConfig(), description=PROFILE.description)
"""The ``nvsmask3d-capture`` entry point (``nerfstudio.dataparser_configs``)."""
