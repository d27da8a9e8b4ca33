"""ScanNet dataparser (``nvsmask3d-scannet``): ScanNet v2 scenes, labelled with ScanNet20 or ScanNet200.

``--data`` is a folder of scene folders (``<root>/<scene>`` or ``<root>/scans/<scene>``) or one scene folder,
``--sequence`` the scene (``scene0011_00``). World = the mesh frame in metres, untouched, so sensor depth, mesh
vertices and cameras agree; poses (camera-to-world, OpenCV axes) are converted once to nerfstudio's OpenGL axes.

Layouts, detected per scene folder (docs/scannet.md):

- ``sens``: the ``.sens`` export (ScanNet's SensReader; what nerfstudio's ``scannet-data`` reads):
  ``color/<i>.jpg``, ``depth/<i>.png`` (uint16 mm), ``pose/<i>.txt``, ``intrinsic/intrinsic_color.txt`` and
  ``intrinsic/intrinsic_depth.txt``; OpenMask3D's copy keeps ``pose/``, ``intrinsic/`` under ``data/`` and
  ``color/``, ``depth/`` under ``data_compressed/`` (layout ``openmask3d``).
- ``openyolo3d``: Open-YOLO 3D's preprocessed ScanNet200: ``color/<i>.jpg``, ``depth/<i>.png``, ``poses/<i>.txt``,
  ``intrinsics.txt`` (the colour camera), ground truth in ``<root>/ground_truth/<scene>.txt``.

Colour (1296x968) and depth (640x480) are two cameras with one pose: with ``intrinsic_depth.txt`` the scene carries
the depth camera (``SceneMetadata.depth_K``) and visibility reads depth in its geometry; without it (Open-YOLO 3D)
the colour camera scaled to the depth size stands for it. Intrinsics are ScanNet's integer-centre K, converted once
to the continuous convention. Frames whose pose is -inf/NaN (ScanNet has them) are dropped with one warning naming
them. nerfstudio's ``scannet-data`` reader is not reused: it re-centres and rescales the world, pairs colour,
depth and pose files by position, drops invalid poses silently and knows only the colour camera.

Points: the vertices of ``<scene>_vh_clean_2.ply`` in file order (the benchmark's vertex order). Ground truth:
``gt_path``, else (ScanNet200) ``<root>/ground_truth/<scene>.txt``, else converted from ScanNet's annotation
(:mod:`nvsmask3d.datasets.scannet.scannet_gt`). Proposals: ``proposals_path``, else
``<root>/scannet_masks/<scene>.pt`` or ``<scene>/<scene>_masks.pt`` (the formats of
:mod:`nvsmask3d.data.proposals`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Literal, Optional, Tuple, Type

import numpy as np
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data import io as dio
from nvsmask3d.data.depth import check_depth_maps
from nvsmask3d.data.images import check_listed_size
from nvsmask3d.data.intrinsics import integer_centre_to_continuous, scale_intrinsics
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.data.untrusted import resolve_listed
from nvsmask3d.datasets import scannet
from nvsmask3d.datasets.base import (
    ParsedScene,
    SceneDataParser,
    SceneDataParserConfig,
    check_sizes,
    check_split_options,
    checked_split,
    is_file,
    optional_file,
    require,
    stride_positions,
    valid_poses,
)
from nvsmask3d.datasets.scannet.scannet_gt import gt_from_annotation

DEPTH_UNITS_PER_METRE = 1000.0
"""ScanNet depth PNGs hold millimetres."""
CENTRE_TOLERANCE = 0.1
"""How far (a fraction of the image's width and height) the principal point may lie from the image centre.
ScanNet's colour and depth cameras have theirs within 1 % of it; intrinsics of another resolution put it at
centre x (their size / the images' size), e.g. 25 % off for 640x480 intrinsics of 1296x968 images."""
COLOUR_SIZE: Tuple[int, int] = (1296, 968)
"""(width, height) of ScanNet's colour camera, which ``intrinsic_color.txt`` describes (the scene's ``<scene>.txt``
says ``colorWidth`` / ``colorHeight`` where it is there). OpenMask3D's copy of ScanNet saves the colour frames at
640x480 with that file unchanged, and its code scales the intrinsics to the size it finds; so does this parser."""


@dataclass
class ScanNetDataParserConfig(SceneDataParserConfig):
    """ScanNet v2 scenes (.sens export, OpenMask3D or Open-YOLO 3D copies), world = mesh frame in metres. The frame
    stride counts positions 0, N, 2N, ... of the numbered frames, before dropping invalid poses (the profile's: as
    OpenMask3D and Open-YOLO 3D sample ScanNet's 30 fps stream)."""

    _target: Type = field(default_factory=lambda: ScanNetDataParser)
    """Target class to instantiate."""
    data: Path = Path("data/scannet")
    """Folder of scene folders (<root>/<scene> or <root>/scans/<scene>), or one scene folder."""
    sequence: Optional[str] = None
    """Scene name, e.g. scene0011_00 (may be omitted when --data is a scene folder)."""
    classes: Literal["scannet20", "scannet200"] = "scannet200"
    """Label space of the ground truth and the labelling: ScanNet20 (the 18 evaluated NYU40 classes) or ScanNet200
    (198 evaluated, with head / common / tail AP); selects the dataset profile the scene carries."""
    intrinsics_size: Optional[Tuple[int, int]] = None
    """(width, height) the colour intrinsics are given for, when the colour images were saved at another size;
    None: the colour images' size, or, where the intrinsics are not for it, ScanNet's colour camera (1296x968, or
    the colorWidth / colorHeight of <scene>.txt) scaled per axis to the images' size, with one note (OpenMask3D's
    640x480 copy)."""
    depth_scale: float = DEPTH_UNITS_PER_METRE
    """Depth PNG value per metre (ScanNet: millimetres)."""
    gt_from_annotation: bool = True
    """Without a GT file, convert <scene>_vh_clean_2.0.010000.segs.json, <scene>.aggregation.json and
    scannetv2-labels.combined.tsv (cached under cache_dir)."""
    labels_tsv: Optional[Path] = None
    """scannetv2-labels.combined.tsv. None: looked up in the scene folder, the root and the root's parent."""


@dataclass
class ScanNetFiles:
    """Where one scene's files are, for its layout."""

    layout: str
    color: Path
    depth: Path
    poses: Path
    pose_pattern: str
    intrinsics: Path
    depth_intrinsics: Optional[Path]


def _first_dir(*candidates: Path) -> Optional[Path]:
    return next((c for c in candidates if c.is_dir()), None)


def detect_layout(scene_dir: Path) -> Optional[ScanNetFiles]:
    """The scene folder's layout (see the module docstring), or None when it holds none."""
    if (scene_dir / "poses").is_dir() and (scene_dir / "color").is_dir():
        return ScanNetFiles("openyolo3d", scene_dir / "color", scene_dir / "depth", scene_dir / "poses",
                            r"(\d+)\.txt", scene_dir / "intrinsics.txt", None)
    pose = _first_dir(scene_dir / "pose", scene_dir / "data" / "pose")
    color = _first_dir(scene_dir / "color", scene_dir / "data_compressed" / "color", scene_dir / "data" / "color")
    if pose is None or color is None:
        return None
    intrinsic = pose.parent / "intrinsic"
    depth = _first_dir(color.parent / "depth", pose.parent / "depth") or color.parent / "depth"
    layout = "sens" if pose.parent == scene_dir else "openmask3d"
    return ScanNetFiles(layout, color, depth, pose, r"(\d+)\.txt", intrinsic / "intrinsic_color.txt",
                        intrinsic / "intrinsic_depth.txt")


def _is_scene(folder: Path) -> bool:
    return folder.is_dir() and detect_layout(folder) is not None


def _base(root: Path) -> Path:
    return root / "scans" if (root / "scans").is_dir() else root


def list_scenes(root: Path) -> List[str]:
    """Scene names under a root (``<root>/<scene>`` or ``<root>/scans/<scene>``), sorted."""
    base = _base(Path(root))
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if _is_scene(p))


def resolve_scene_dir(data: Path, sequence: Optional[str]) -> Path:
    """The scene folder for ``--data`` and ``--sequence`` (see :class:`ScanNetDataParserConfig`)."""
    data = Path(data)
    if not data.is_dir():
        raise UserInputError(f"{data}: dataset folder not found (expected ScanNet scene folders, or one of them)")
    if _is_scene(data) and (sequence is None or sequence == data.name):
        return data
    scenes = list_scenes(data)
    if sequence is None:
        if scenes:
            raise UserInputError(f"{data}: is a dataset root; pass --sequence, e.g. one of: "
                                 f"{dio.format_frames(scenes, 8)}")
        raise UserInputError(f"{data}: no ScanNet scene here (expected <scene>/ with color/, depth/ and pose/ "
                             "(the .sens export) or poses/ (Open-YOLO 3D))")
    scene = _base(data) / sequence
    if not _is_scene(scene):
        found = dio.format_frames(scenes, 8) if scenes else "none"
        raise UserInputError(f"{scene}: no such ScanNet scene; scenes in {_base(data)}: {found}")
    return scene


def _centre_off(K: np.ndarray, size: Tuple[int, int]) -> float:
    """How far K's principal point lies from the centre of an image of ``size``, as a fraction of its sides."""
    return max(abs(K[0, 2] / size[0] - 0.5), abs(K[1, 2] / size[1] - 0.5))


def colour_camera_size(scene_dir: Path) -> Tuple[int, int]:
    """ScanNet's colour camera size of a scene: ``colorWidth`` / ``colorHeight`` of ``<scene>.txt`` (the scan's
    metadata) when it is there and names both, else :data:`COLOUR_SIZE`."""
    meta = scene_dir / f"{scene_dir.name}.txt"
    values = {}
    if is_file(meta):
        for line in meta.read_text(errors="replace").splitlines():
            key, _, value = line.partition("=")
            if key.strip() in ("colorWidth", "colorHeight"):
                try:
                    values[key.strip()] = int(float(value))
                except ValueError:
                    pass
    if values.get("colorWidth", 0) > 0 and values.get("colorHeight", 0) > 0:
        return values["colorWidth"], values["colorHeight"]
    return COLOUR_SIZE


def _checked_K(path: Path, size: Tuple[int, int], given_for: Optional[Tuple[int, int]], what: str,
               first: Path, camera_size: Optional[Tuple[int, int]] = None) -> np.ndarray:
    """A camera matrix in the continuous convention at ``size`` (that of ``first`` and the other images), scaled
    from ``given_for`` (``--intrinsics-size``) when that is given, which must be a rescaled size of the images.
    Without it, intrinsics whose principal point is off the images' centre but at the centre of ``camera_size``
    (ScanNet's colour camera, for the colour images) are that camera's: scaled per axis to ``size`` with one note
    naming both sizes, as OpenMask3D reads its 640x480 copy; a size of another aspect is refused
    (:func:`~nvsmask3d.data.images.check_listed_size`). Otherwise a principal point off the image centre by more
    than :data:`CENTRE_TOLERANCE` (intrinsics of another resolution) is one line naming the size they look made
    for and what to pass."""
    K_file = integer_centre_to_continuous(dio.read_intrinsics_txt(path))
    claimed = tuple(size) if given_for is None else tuple(int(v) for v in given_for)
    if (given_for is None and camera_size is not None and tuple(camera_size) != tuple(size)
            and _centre_off(K_file, size) > CENTRE_TOLERANCE >= _centre_off(K_file, camera_size)):
        claimed = tuple(int(v) for v in camera_size)
        check_listed_size(claimed, size, f"{path} (ScanNet's {claimed[0]}x{claimed[1]} colour camera)", first)
        CONSOLE.log(f"note: {escape(str(path))} describes the {claimed[0]}x{claimed[1]} colour camera and the "
                    f"colour images are {size[0]}x{size[1]}: the intrinsics are scaled to {size[0]}x{size[1]} "
                    f"(per axis, as OpenMask3D reads its copy of ScanNet)", highlight=False)
        return scale_intrinsics(K_file, claimed, size)
    if claimed != tuple(size):
        check_listed_size(claimed, size, f"--intrinsics-size {claimed[0]} {claimed[1]}", first)
    off = _centre_off(K_file, claimed)
    if off > CENTRE_TOLERANCE:
        made_for = (round(2 * K_file[0, 2]), round(2 * K_file[1, 2]))  # the principal point sits at the centre
        if min(made_for) < 1:
            about, hint = "another resolution", "check the file"
        else:
            about = f"about {made_for[0]}x{made_for[1]}"
            hint = (f"pass --intrinsics-size {made_for[0]} {made_for[1]} if the images were resized from that size"
                    if what == "colour images" else f"give the {what} the intrinsics of their own camera")
        of = "--intrinsics-size" if given_for is not None else what
        raise UserInputError(
            f"{path}: principal point ({K_file[0, 2]:.1f}, {K_file[1, 2]:.1f}) is {100 * off:.0f} % off the centre "
            f"of the {claimed[0]}x{claimed[1]} {of} (at most {100 * CENTRE_TOLERANCE:.0f} %): the intrinsics are "
            f"for {about}; {hint}"
        )
    return K_file if claimed == tuple(size) else scale_intrinsics(K_file, claimed, size)


@dataclass
class ScanNetScene:
    """A scanned, validated scene: the frames after the stride with finite poses."""

    scene_dir: Path
    files: ScanNetFiles
    frame_indices: List[int]
    image_paths: List[Path]
    depth_paths: List[Path]
    c2w_cv: np.ndarray
    """[F, 4, 4] camera-to-world, OpenCV axes, mesh frame."""
    K: np.ndarray
    """[3, 3] the colour camera at ``image_size``, continuous convention."""
    image_size: Tuple[int, int]
    depth_size: Tuple[int, int]
    depth_K: Optional[np.ndarray]
    """[3, 3] the depth camera at ``depth_size`` (None: K scaled stands for it)."""


def _frames(folder: Path, pattern: str, what: str) -> List[Tuple[int, Path]]:
    require(folder, f"the scene's {what}", is_dir=True)
    return dio.numbered_files(folder, pattern)


def scan_scene(scene_dir: Path, config: ScanNetDataParserConfig) -> ScanNetScene:
    """Find, validate and read the frames, poses and both cameras of one scene."""
    files = detect_layout(scene_dir)
    if files is None:
        raise UserInputError(f"{scene_dir}: not a ScanNet scene folder (no color/ with pose/ or poses/)")
    images = _frames(files.color, r"(\d+)\.(?:jpg|jpeg|png)", "colour images")
    depths = dict(_frames(files.depth, r"(\d+)\.png", "depth maps"))
    poses = dict(_frames(files.poses, files.pose_pattern, "poses"))
    if not images:
        raise UserInputError(f"{files.color}: no images (expected <frame number>.jpg)")
    stride = config.stride(scannet.profile_for(config.classes))
    images = [images[i] for i in stride_positions(len(images), stride)]
    for label, found, folder in (("depth map", depths, files.depth), ("pose", poses, files.poses)):
        missing = [str(n) for n, _ in images if n not in found]
        if missing:
            raise UserInputError(f"{folder}: no {label} for {len(missing)} selected frame(s): "
                                 f"{dio.format_frames(missing, 10)}")
    for n, path in images:
        for p in (path, depths[n], poses[n]):
            resolve_listed(p, scene_dir, "frame file of the scene")
    c2w = np.stack([dio.read_pose_txt(poses[n]) for n, _ in images])
    names = [f"{files.poses.name}/{poses[n].name}" for n, _ in images]
    finite, c2w = valid_poses(c2w, names, files.poses)  # -inf rows: dropped with their names; non-rigid: refused
    keep = [images[k] for k in np.flatnonzero(finite)]
    image_paths = [p for _, p in keep]
    depth_paths = [depths[n] for n, _ in keep]
    size = check_sizes(image_paths, "image")
    depth_size = check_sizes(depth_paths, "depth map")
    require(files.intrinsics, "the colour camera's intrinsics")
    K = _checked_K(files.intrinsics, size, config.intrinsics_size, "colour images", image_paths[0],
                   colour_camera_size(scene_dir))
    depth_K = None
    if files.depth_intrinsics is not None and files.depth_intrinsics.is_file():
        depth_K = _checked_K(files.depth_intrinsics, depth_size, None, "depth maps", depth_paths[0])
    if not (config.depth_scale > 0 and np.isfinite(config.depth_scale)):
        raise UserInputError(f"{scene_dir}: depth_scale must be a positive number, got {config.depth_scale}")
    check_depth_maps(depth_paths, config.depth_scale)
    return ScanNetScene(scene_dir, files, [n for n, _ in keep], image_paths, depth_paths, c2w[finite], K, size,
                        depth_size, depth_K)


def _scene_root(scene_dir: Path) -> Path:
    """The dataset root of a scene folder (the parent of ``scans/`` when the scene lies there)."""
    parent = scene_dir.parent
    return parent.parent if parent.name == "scans" else parent


def _ground_truth(cfg: ScanNetDataParserConfig, scene_dir: Path, root: Path, num_points: int) -> Optional[Path]:
    """The scene's GT file (see :class:`ScanNetDataParserConfig`), checked for one line per vertex."""
    scene = scene_dir.name
    default = root / "ground_truth" / f"{scene}.txt"  # Open-YOLO 3D's, in ScanNet200 ids
    if cfg.gt_path is not None:
        path = optional_file(cfg.gt_path, cfg.gt_path, "ground-truth file")
    else:
        path = default if cfg.classes == "scannet200" and is_file(default) else None
        if path is not None:
            resolve_listed(path, default.parent, "ground-truth file of the dataset")
    if path is None and cfg.gt_from_annotation:
        path = gt_from_annotation(scene_dir, scene, cfg.classes, cfg.labels_tsv, cfg.cache_folder(scene), num_points)
    if path is not None:
        data = path.read_bytes().rstrip()
        lines = data.count(b"\n") + 1 if data else 0
        if lines != num_points:
            raise UserInputError(f"{path}: {lines} lines, expected {num_points} (one per vertex of "
                                 f"{scene}_vh_clean_2.ply)")
    return path


@dataclass
class ScanNetDataParser(SceneDataParser):
    """ScanNet dataparser: see the module docstring."""

    config: ScanNetDataParserConfig
    profile = scannet.PROFILE

    def __init__(self, config: ScanNetDataParserConfig):
        super().__init__(config=config)

    def parse_scene(self) -> ParsedScene:
        cfg = self.config
        profile = scannet.profile_for(cfg.classes)
        check_split_options(cfg.data, cfg.eval_interval, cfg.frame_stride)
        scene_dir = resolve_scene_dir(cfg.data, cfg.sequence)
        name, root = scene_dir.name, _scene_root(scene_dir)
        mesh = require(scene_dir / f"{name}_vh_clean_2.ply", "the scene mesh whose vertices are the points")
        resolve_listed(mesh, scene_dir, "mesh of the scene")
        scene = scan_scene(scene_dir, cfg)
        n = len(scene.frame_indices)
        train, evals = checked_split(scene_dir, n, cfg.eval_interval)
        xyz, rgb = dio.read_ply_points(mesh)
        if len(xyz) == 0:
            raise UserInputError(f"{mesh}: mesh has no vertices (expected the scene point cloud)")
        if cfg.proposals_path is not None:
            proposals = optional_file(cfg.proposals_path, cfg.proposals_path, "proposals file")
        else:
            candidates = [root / "scannet_masks" / f"{name}.pt", scene_dir / f"{name}_masks.pt"]
            proposals = next((p for p in candidates if is_file(p)), None)
        gt = _ground_truth(cfg, scene_dir, root, len(xyz))
        depth_cam = "own intrinsics" if scene.depth_K is not None else "colour camera scaled"
        CONSOLE.log(
            f"ScanNet scene {escape(name)} ({scene.files.layout}, {cfg.classes}): {n} frames ({len(train)} train, "
            f"{len(evals)} eval), colour {scene.image_size[0]}x{scene.image_size[1]}, depth "
            f"{scene.depth_size[0]}x{scene.depth_size[1]} ({depth_cam}), {len(xyz)} mesh vertices"
        )
        meta = SceneMetadata(
            dataset=profile.name,
            defaults=profile.defaults,
            scene_name=name,
            layout=scene.files.layout,
            points_path=mesh,
            points_source="mesh",
            proposals_path=proposals,
            gt_path=gt,
            frame_indices=list(scene.frame_indices),
            depth_filenames=list(scene.depth_paths),
            depth_unit_scale_factor=1.0 / cfg.depth_scale,
            depth_size=scene.depth_size,
            depth_K=None if scene.depth_K is None else tuple(tuple(float(v) for v in row) for row in scene.depth_K),
            depth_origin="sensor",
        )
        return ParsedScene(meta=meta, image_paths=scene.image_paths, c2w_cv=scene.c2w_cv,
                           K=np.repeat(scene.K[None], n, axis=0), image_size=scene.image_size, xyz=xyz, rgb=rgb,
                           train=train, evals=evals)


scannet_dataparser = DataParserSpecification(config=ScanNetDataParserConfig(), description=scannet.PROFILE.description)
"""The ``nvsmask3d-scannet`` entry point (``nerfstudio.dataparser_configs``)."""
