"""Replica dataparser (``nvsmask3d-replica``): the OpenYOLO3D and NICE-SLAM releases, detected automatically.

World frame = the mesh frame in metres, untouched (no auto-orientation, centring or scaling), so sensor depth,
mesh points and cameras agree. Poses are converted once from OpenCV to nerfstudio's OpenGL camera-to-world; frames
whose pose is non-finite are dropped with a warning, rotations are re-orthonormalised and clearly non-rigid poses
refused (:mod:`nvsmask3d.datasets.base`).

Intrinsics: both releases give K with integer pixel centres (``cx = 599.5`` for a width of 1200: pixel j centred on
u = j). They are converted once, on reading, to the project's continuous convention (pixel j covers [j, j + 1)):
``cx + 0.5``, ``cy + 0.5`` (``docs/method.md#conventions``).

Layouts (``<scene>`` is the scene folder, ``<root>`` its parent):

- OpenYOLO3D: ``<scene>/color/<i>.jpg``, ``depth/<i>.png``, ``poses/<i>.txt`` (4x4 camera-to-world, OpenCV),
  ``intrinsics.txt`` (3x3 or 4x4), ``<scene>_mesh.ply``; frame numbers without zero padding, sorted numerically.
- NICE-SLAM: ``<scene>/results/frame%06d.jpg``, ``depth%06d.png``, ``<scene>/traj.txt`` (row-major 4x4 per line,
  line k = k-th frame), ``cam_params.json`` in the scene folder or its parent, ``<scene>_mesh.ply`` in either.

Points: the mesh vertices in file order; without a mesh, the training frames fused into a voxel-averaged cloud
that is cached as PLY under ``cache_dir`` (:func:`nvsmask3d.data.rgbd_fusion.ply_or_fused_points`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Tuple, Type

import numpy as np
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data import io as dio
from nvsmask3d.data.depth import check_depth_maps
from nvsmask3d.data.images import check_listed_size
from nvsmask3d.data.intrinsics import integer_centre_to_continuous, scale_intrinsics
from nvsmask3d.data.rgbd_fusion import FusionSettings, RGBDFrame, ply_or_fused_points
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.data.untrusted import resolve_listed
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
from nvsmask3d.datasets.replica import PROFILE

LAYOUT_OPENYOLO3D = "openyolo3d"
LAYOUT_NICESLAM = "nice-slam"
DEFAULT_DEPTH_SCALE = 6553.5


@dataclass
class ReplicaDataParserConfig(SceneDataParserConfig):
    """Replica scenes (OpenYOLO3D or NICE-SLAM release, detected automatically), world = mesh frame in metres."""

    _target: Type = field(default_factory=lambda: ReplicaDataParser)
    """Target class to instantiate."""
    data: Path = Path("data/replica")
    """Dataset root holding scene folders (then pass --sequence), or one scene folder directly."""
    sequence: Optional[str] = None
    """Scene name under the dataset root (office0..4, room0..2); may be omitted when --data is a scene folder."""
    depth_scale: Optional[float] = None
    """Depth PNG value per metre. None: the dataset's own (cam_params.json 'scale' for NICE-SLAM, else 6553.5)."""
    voxel_size: float = 0.01
    """Voxel side in metres for fusing RGB-D frames into a point cloud (only used when the scene has no mesh);
    1 cm is about the vertex density of the Replica meshes."""
    fusion_pixel_stride: int = 1
    """Back-project every N-th depth pixel in both directions when fusing (1: every pixel)."""
    fusion_max_depth: Optional[float] = None
    """Ignore depths beyond this many metres when fusing; None keeps all."""


@dataclass
class ReplicaScene:
    """A scanned, validated Replica scene (frames after stride with finite poses)."""

    scene_dir: Path
    scene_name: str
    root: Path
    layout: str
    frame_indices: List[int]
    """Dataset frame number of each kept frame."""
    image_paths: List[Path]
    depth_paths: List[Path]
    c2w_cv: np.ndarray
    """[N, 4, 4] camera-to-world, OpenCV axes."""
    K: np.ndarray
    """[3, 3] camera matrix at the colour image resolution, continuous pixel convention."""
    image_size: Tuple[int, int]
    """(width, height) of the colour images."""
    depth_size: Tuple[int, int]
    """(width, height) of the depth maps."""
    depth_scale: float
    mesh_path: Optional[Path]


def detect_layout(folder: Path) -> Optional[str]:
    """The Replica layout of a scene folder, or None when it does not look like one."""
    folder = Path(folder)
    if (folder / "color").is_dir() or (folder / "poses").is_dir():
        return LAYOUT_OPENYOLO3D
    if (folder / "results").is_dir() or (folder / "traj.txt").is_file():
        return LAYOUT_NICESLAM
    return None


def list_scenes(root: Path) -> List[str]:
    """Names of the sub-folders of ``root`` that look like Replica scenes, sorted."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.is_dir() and detect_layout(p) is not None)


def resolve_scene_dir(data: Path, sequence: Optional[str]) -> Path:
    """The scene folder for ``--data`` and ``--sequence`` (see :class:`ReplicaDataParserConfig`)."""
    data = Path(data)
    if not data.is_dir():
        raise UserInputError(f"{data}: dataset folder not found (expected a Replica root or a scene folder)")
    if detect_layout(data) is not None and (sequence is None or sequence == data.name):
        return data
    if sequence is None:
        scenes = list_scenes(data)
        if scenes:
            raise UserInputError(
                f"{data}: is a dataset root, not a scene folder; pass --sequence, one of: {', '.join(scenes)}"
            )
        raise UserInputError(
            f"{data}: no Replica scene here (expected color/, depth/, poses/ (OpenYOLO3D) or results/, traj.txt "
            "(NICE-SLAM), or scene folders holding them)"
        )
    scene = data / sequence
    if not scene.is_dir() or detect_layout(scene) is None:
        scenes = list_scenes(data)
        found = ", ".join(scenes) if scenes else "none"
        raise UserInputError(f"{scene}: no such Replica scene; scenes in {data}: {found}")
    return scene


def _check_frame_sets(scene: Path, named: List[Tuple[str, List[Tuple[int, Path]]]]) -> None:
    """All lists must hold the same frame numbers; else one line naming the counts and a mismatch."""
    sets = [set(n for n, _ in items) for _, items in named]
    if all(s == sets[0] for s in sets[1:]):
        return
    counts = ", ".join(f"{len(items)} {label}" for label, items in named)
    union = set().union(*sets)
    for (label, _), s in zip(named, sets):
        missing = sorted(union - s)
        if missing:
            raise UserInputError(
                f"{scene}: frame counts differ ({counts}); "
                f"{label} lacks frame(s) {dio.format_frames(map(str, missing), 10)}"
            )


def frames_inside(scene_dir: Path, paths: List[Path], what: str) -> List[Path]:
    """``paths`` (as given) when every one stays inside the scene folder once links are resolved; a frame file that
    links out of it is one UserInputError line (see :func:`nvsmask3d.data.untrusted.resolve_listed`)."""
    for path in paths:
        resolve_listed(path, scene_dir, f"{what} of the scene")
    return paths


def scan_scene(scene_dir: Path, frame_stride: int = 1, depth_scale: Optional[float] = None) -> ReplicaScene:
    """Find, validate and read the frames, poses and intrinsics of one Replica scene.

    The stride is applied to the sorted frame list first; frames among those whose pose is not finite are
    then dropped with one warning naming them.
    """
    scene_dir = Path(scene_dir)
    layout = detect_layout(scene_dir)
    name = scene_dir.name
    if frame_stride < 1:
        raise UserInputError(f"{scene_dir}: frame_stride must be >= 1, got {frame_stride}")

    if layout == LAYOUT_OPENYOLO3D:
        color_dir, depth_dir, pose_dir = scene_dir / "color", scene_dir / "depth", scene_dir / "poses"
        intr_path = scene_dir / "intrinsics.txt"
        expected = "an OpenYOLO3D Replica scene needs color/, depth/, poses/ and intrinsics.txt"
        for path, is_dir in ((color_dir, True), (depth_dir, True), (pose_dir, True), (intr_path, False)):
            require(path, expected, is_dir)
        images = dio.numbered_files(color_dir, r"(\d+)\.(?:jpg|jpeg|png)")
        depths = dio.numbered_files(depth_dir, r"(\d+)\.png")
        poses = dio.numbered_files(pose_dir, r"(\d+)\.txt")
        if not images:
            raise UserInputError(f"{color_dir}: no images (expected <frame number>.jpg)")
        _check_frame_sets(scene_dir, [("images", images), ("depth maps", depths), ("poses", poses)])
        K = integer_centre_to_continuous(dio.read_intrinsics_txt(intr_path))
        K_size: Optional[Tuple[int, int]] = None  # intrinsics are for the colour images
        dataset_scale = DEFAULT_DEPTH_SCALE
        positions = stride_positions(len(images), frame_stride)
        frames_inside(scene_dir, [poses[i][1] for i in positions], "pose file")
        c2w = np.stack([dio.read_pose_txt(poses[i][1]) for i in positions])
        pose_names = [f"poses/{poses[i][1].name}" for i in positions]
        mesh_candidates = [scene_dir / f"{name}_mesh.ply"]
    elif layout == LAYOUT_NICESLAM:
        results, traj_path = scene_dir / "results", scene_dir / "traj.txt"
        expected = "a NICE-SLAM Replica scene needs results/ and traj.txt"
        require(results, expected, True)
        require(traj_path, expected, False)
        images = dio.numbered_files(results, r"frame(\d+)\.(?:jpg|jpeg|png)")
        depths = dio.numbered_files(results, r"depth(\d+)\.png")
        if not images:
            raise UserInputError(f"{results}: no images (expected frame%06d.jpg)")
        _check_frame_sets(scene_dir, [("images", images), ("depth maps", depths)])
        traj = dio.read_trajectory_txt(traj_path)
        if len(traj) != len(images):
            raise UserInputError(
                f"{traj_path}: {len(traj)} poses but {len(images)} images in {results} (expected one line per frame)"
            )
        cam_candidates = [scene_dir / "cam_params.json", scene_dir.parent / "cam_params.json"]
        cam_path = next((p for p in cam_candidates if p.is_file()), None)
        if cam_path is None:
            raise UserInputError(f"{cam_candidates[0]}: missing (also looked in {cam_candidates[1]})")
        cam = dio.read_cam_params_json(cam_path)
        K = integer_centre_to_continuous([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])
        K_size = (int(round(cam["w"])), int(round(cam["h"])))
        dataset_scale = cam.get("scale", DEFAULT_DEPTH_SCALE)
        positions = stride_positions(len(images), frame_stride)
        c2w = traj[positions]
        pose_names = [f"traj.txt line {i + 1} (frame {images[i][0]})" for i in positions]
        mesh_candidates = [scene_dir / f"{name}_mesh.ply", scene_dir.parent / f"{name}_mesh.ply"]
    else:
        raise UserInputError(f"{scene_dir}: not a Replica scene folder (no color/ + poses/, nor results/ + traj.txt)")

    finite, c2w = valid_poses(c2w, pose_names, scene_dir)  # non-finite: dropped; non-rigid: refused
    keep = [p for p, ok in zip(positions, finite) if ok]
    c2w = c2w[finite]

    image_paths = frames_inside(scene_dir, [images[i][1] for i in keep], "image")
    depth_paths = frames_inside(scene_dir, [depths[i][1] for i in keep], "depth map")
    frame_indices = [images[i][0] for i in keep]

    # Sizes from the headers; every used image and depth map must be readable and share its kind's size.
    size = check_sizes(image_paths, "image")
    depth_size = check_sizes(depth_paths, "depth map")
    if K_size is not None and K_size != size:
        check_listed_size(K_size, size, str(cam_path), image_paths[0])  # another aspect would stretch one axis
        CONSOLE.log(
            f"{escape(str(scene_dir))}: intrinsics are for {K_size[0]}x{K_size[1]}, "
            f"images are {size[0]}x{size[1]}: rescaled"
        )
        K = scale_intrinsics(K, K_size, size)

    scale = float(depth_scale) if depth_scale is not None else float(dataset_scale)
    if not (scale > 0 and np.isfinite(scale)):
        raise UserInputError(f"{scene_dir}: depth scale must be a positive number, got {scale}")
    check_depth_maps(depth_paths, scale)  # 8-bit, empty or mis-scaled depth: refused before any training
    mesh_path = next((p for p in mesh_candidates if is_file(p)), None)
    return ReplicaScene(
        scene_dir=scene_dir,
        scene_name=name,
        root=scene_dir.parent,
        layout=layout,
        frame_indices=frame_indices,
        image_paths=image_paths,
        depth_paths=depth_paths,
        c2w_cv=c2w,
        K=K,
        image_size=size,
        depth_size=depth_size,
        depth_scale=scale,
        mesh_path=mesh_path,
    )


def scene_points(scene: ReplicaScene, train_pos: List[int],
                 config: ReplicaDataParserConfig) -> Tuple[np.ndarray, np.ndarray, Path, str]:
    """The scene's points: mesh vertices, or the (cached) fusion of the training frames.

    Returns:
        xyz [N, 3] float32, rgb [N, 3] uint8, the PLY they come from, and "mesh" or "fused".
    """
    frames = [RGBDFrame(scene.image_paths[i], scene.depth_paths[i], scene.K, scene.c2w_cv[i]) for i in train_pos]
    fusion = FusionSettings(scene.depth_scale, config.voxel_size, config.fusion_pixel_stride, config.fusion_max_depth)
    return ply_or_fused_points(scene.mesh_path, "mesh", frames, fusion, config.cache_folder(scene.scene_name),
                               scene.scene_name, scene.scene_dir, f"depth_scale={scene.depth_scale}")


@dataclass
class ReplicaDataParser(SceneDataParser):
    """Replica dataparser: see the module docstring."""

    config: ReplicaDataParserConfig
    profile = PROFILE  # a subclass with another profile is another dataset of the same layout

    def __init__(self, config: ReplicaDataParserConfig):
        super().__init__(config=config)

    def parse_scene(self) -> ParsedScene:
        cfg = self.config
        check_split_options(cfg.data, cfg.eval_interval, cfg.frame_stride)
        scene_dir = resolve_scene_dir(cfg.data, cfg.sequence)
        scene = scan_scene(scene_dir, frame_stride=cfg.stride(self.profile), depth_scale=cfg.depth_scale)
        n = len(scene.frame_indices)
        train, evals = checked_split(scene_dir, n, cfg.eval_interval)
        proposals = optional_file(cfg.proposals_path, scene.root / "replica_masks" / f"{scene.scene_name}.pt")
        gt = optional_file(cfg.gt_path, scene.root / "ground_truth" / f"{scene.scene_name}.txt")
        xyz, rgb, points_path, source = scene_points(scene, train, cfg)
        CONSOLE.log(
            f"Replica scene {escape(scene.scene_name)} ({scene.layout}): {n} frames "
            f"({len(train)} train, {len(evals)} eval), {scene.image_size[0]}x{scene.image_size[1]}, "
            f"{len(xyz)} points from {source}"
        )
        meta = SceneMetadata(
            dataset=self.profile.name,
            defaults=self.profile.defaults,
            scene_name=scene.scene_name,
            layout=scene.layout,
            points_path=points_path,
            points_source=source,
            proposals_path=proposals,
            gt_path=gt,
            frame_indices=list(scene.frame_indices),
            depth_filenames=list(scene.depth_paths),
            depth_unit_scale_factor=1.0 / scene.depth_scale,
            depth_size=scene.depth_size,
            depth_origin="sensor",
        )
        return ParsedScene(
            meta=meta,
            image_paths=scene.image_paths,
            c2w_cv=scene.c2w_cv,
            K=np.repeat(scene.K[None], n, axis=0),
            image_size=scene.image_size,
            xyz=xyz,
            rgb=rgb,
            train=train,
            evals=evals,
        )


__all__ = ["ReplicaDataParser", "ReplicaDataParserConfig"]


replica_dataparser = DataParserSpecification(config=ReplicaDataParserConfig(), description=PROFILE.description)
"""The ``nvsmask3d-replica`` entry point (``nerfstudio.dataparser_configs``)."""
