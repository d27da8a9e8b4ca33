"""ScanNet++ dataparser (``nvsmask3d-scannetpp``): DSLR (default) or iPhone frames of one scene, mesh-vertex points.

``--data`` is the ScanNet++ root (``<root>/data/<scene>/{dslr,iphone,scans}``, ``<root>/metadata``, ...; ``<root>/data``
or a scene folder are accepted too), ``--sequence`` the scene id. World frame = the mesh frame in metres, untouched
(no re-orientation, centring or scaling), so depth, mesh points and cameras agree. Poses are converted once to
nerfstudio's OpenGL camera-to-world.

DSLR (``--device dslr``, the paper's setting):

- images: ``dslr/undistorted_images/<name>`` (the toolkit's ``dslr.undistort`` output), intrinsics (PINHOLE) from
  ``dslr/nerfstudio/transforms_undistorted.json``; its ``frames`` (and, with ``include_test_frames``, the
  ``test_frames`` whose images exist), sorted by name; frames flagged ``is_bad`` are skipped; of that list every
  5th frame is kept by default (positions 0, 5, 10, ...), as the paper samples (``frame_stride``).
- poses: ``dslr/colmap/images.txt`` (COLMAP world-to-camera, inverted) or, with ``--pose-source nerfstudio``, the
  JSON's ``transform_matrix`` with ScanNet++'s world permutation undone (see :mod:`nvsmask3d.datasets.scannetpp.scannetpp_io`).
  Both give the same cameras (tested). Frames whose pose is non-finite are dropped with a warning; non-rigid
  poses are refused.
- depth: the DSLR has no sensor depth. The toolkit's ``common.render`` renders the mesh into
  ``dslr/render_depth/<stem>.png`` (uint16 mm, 0 invalid) with the *distorted* COLMAP camera
  (``dslr/colmap/cameras.txt``, OPENCV_FISHEYE), i.e. in the geometry of ``resized_images``, not of the undistorted
  images we train on. Pairing them directly (as the authors do) misaligns depth and image everywhere but near the
  principal point. We **remap** each rendered depth map into the undistorted pinhole geometry with exactly the
  transform the toolkit applies to the images (``cv2.fisheye.initUndistortRectifyMap(K, D, I, K_new)`` with the
  COLMAP camera's K, D and the undistorted K_new), but with nearest-neighbour sampling so that depths are never
  blended across object edges (0 stays invalid; pixels outside the fisheye view get 0). The remap does not change
  depth values: both cameras share the same centre and axes, so a pixel's camera-z is the same in both (the
  COLMAP camera may even have another resolution than the undistorted images: the tables map between the two). The
  remapped maps are written once to a cache folder (``cache_dir``) and reused. Without ``render_depth/``
  (or with ``--dslr-depth gaussians``), the scene record has no ``depth_filenames`` (its ``depth_source`` is
  ``"rendered"``): the visibility stage then renders depth from the trained Gaussians. The remap itself is
  :mod:`nvsmask3d.datasets.scannetpp.scannetpp_depth`.

iPhone (``--device iphone``): ``iphone/rgb/frame_%06d.jpg``, ``iphone/depth/frame_%06d.png`` (uint16 mm, 256x192;
the intrinsics are for the RGB size, the visibility stage scales them to ``depth_size``), poses and intrinsics from
``iphone/pose_intrinsic_imu.json`` (``aligned_pose``: camera-to-world, OpenCV axes, mesh frame; ``intrinsic``).
Every 5th frame by default (``frame_stride``).

Points: ``scans/mesh_aligned_0.05.ply`` vertices in file order. ``scans/mesh_aligned_0.05_mask.txt`` (vertices the
evaluation ignores) is validated against the vertex count and passed on as ``ignore_mask_path``.
Ground truth: ``gt_path``, else ``<root>/ground_truth/<scene>.txt`` or ``<root>/gt/<scene>.txt`` when present, else
(``gt_from_annotation``) converted once from ``scans/segments_anno.json`` + ``segments.json`` +
``metadata/semantic_benchmark/map_benchmark.csv`` exactly as the toolkit does (see
:mod:`nvsmask3d.datasets.scannetpp.scannetpp_gt`). Proposals: ``proposals_path``, else
``<root>/mask3d_processed/<scene>.pt``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Literal, Optional, Sequence, Tuple, Type

import numpy as np
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError
from nvsmask3d.data import io as dio
from nvsmask3d.data.benchmark_io import read_ignore
from nvsmask3d.data.depth import check_depth_maps
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.data.untrusted import resolve_listed
from nvsmask3d.datasets.base import (
    ParsedScene,
    SceneDataParser,
    SceneDataParserConfig,
    check_sizes,
    check_split_options,
    checked_split,
    optional_file,
    require,
    stride_positions,
    valid_poses,
)
from nvsmask3d.datasets.scannetpp import PROFILE
from nvsmask3d.datasets.scannetpp import scannetpp_io as sio
from nvsmask3d.datasets.scannetpp.scannetpp_depth import remap_dslr_depths
from nvsmask3d.datasets.scannetpp.scannetpp_gt import resolve_gt

DEPTH_SCALE_MM = 1000.0
"""ScanNet++ depth PNGs (iPhone and rendered) hold millimetres."""
MESH_NAME = "mesh_aligned_0.05.ply"
IGNORE_NAME = "mesh_aligned_0.05_mask.txt"
_SCENE_PARTS = ("dslr", "iphone", "scans")


@dataclass
class ScanNetppDataParserConfig(SceneDataParserConfig):
    """ScanNet++ scenes (DSLR or iPhone), world = mesh frame in metres, points = mesh vertices in file order. The
    frame stride picks frames 0, N, 2N, ... of the name-sorted usable DSLR frames (is_bad ones already dropped) or
    of the decoded iPhone video frames; the profile's stride is the paper's protocol ("uniformly sample one frame
    out of every five"), 1 uses every frame (about 5x the training and visibility time)."""

    _target: Type = field(default_factory=lambda: ScanNetppDataParser)
    """Target class to instantiate."""
    data: Path = Path("data/scannetpp")
    """ScanNet++ root (holding data/<scene>/, metadata/, splits/); <root>/data or a scene folder also work."""
    sequence: Optional[str] = None
    """Scene id, e.g. 0d2ee665be (may be omitted when --data is a scene folder)."""
    device: Literal["dslr", "iphone"] = "dslr"
    """Which capture to use: the undistorted DSLR images (the paper's setting) or the iPhone RGB-D video."""
    pose_source: Literal["colmap", "nerfstudio"] = "colmap"
    """DSLR poses from dslr/colmap/images.txt, or from transforms_undistorted.json (ScanNet++'s permuted world
    undone); both agree."""
    dslr_depth: Literal["auto", "remap", "gaussians"] = "auto"
    """DSLR depth: 'remap' the toolkit's fisheye dslr/render_depth/ into the undistorted geometry (an error when it
    is missing), 'gaussians' (depth rendered from the trained Gaussians at evaluation), 'auto' (remap when
    dslr/render_depth/ exists, else gaussians)."""
    include_test_frames: bool = True
    """DSLR: also use the JSON's test_frames (the NVS benchmark's held-out views) whose undistorted images exist."""
    gt_from_annotation: bool = True
    """Without a GT file, convert scans/segments_anno.json + segments.json with
    metadata/semantic_benchmark/map_benchmark.csv as the toolkit does (cached under cache_dir)."""
    ignore_mask_path: Optional[Path] = None
    """Vertices the evaluation ignores. None: scans/mesh_aligned_0.05_mask.txt if it exists."""


@dataclass
class ScanNetppScene:
    """A scanned, validated ScanNet++ scene for one device (frames after stride, bad and non-finite ones dropped)."""

    scene_dir: Path
    scene_id: str
    root: Path
    device: str
    frame_names: List[str]
    """Image name of each kept frame (DSLR: as in the JSON; iPhone: frame_%06d)."""
    frame_indices: List[int]
    """DSLR: position in the name-sorted list of all JSON frames; iPhone: the video frame number."""
    image_paths: List[Path]
    c2w_cv: np.ndarray
    """[N, 4, 4] camera-to-world, OpenCV axes, mesh frame."""
    K: np.ndarray
    """[N, 3, 3] camera matrices at the image resolution."""
    image_size: Tuple[int, int]
    """(width, height) of the images."""
    depth_paths: Optional[List[Path]]
    """Depth maps aligned with the images (None: depth is to be rendered from the Gaussians)."""
    depth_size: Tuple[int, int]
    """(width, height) of the depth maps (the image size when there are none)."""
    depth_origin: str
    """'iphone' (LiDAR), 'mesh-remapped' (toolkit mesh render, remapped) or 'none'."""
    mesh_path: Path


# ----------------------------------------------------------------------------------------------------------------
# Scene folders
# ----------------------------------------------------------------------------------------------------------------


def _is_scene(folder: Path) -> bool:
    return folder.is_dir() and any((folder / part).is_dir() for part in _SCENE_PARTS)


def list_scenes(folder: Path) -> List[str]:
    """Scene ids under a ScanNet++ root (``<root>/data/*``) or its ``data`` folder, sorted."""
    folder = Path(folder)
    base = folder / "data" if (folder / "data").is_dir() else folder
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if _is_scene(p))


def _some(names: Sequence[str], limit: int = 8) -> str:
    if not names:
        return "none"
    return dio.format_frames(list(names), limit)


def resolve_scene_dir(data: Path, sequence: Optional[str]) -> Tuple[Path, Path]:
    """(scene folder, dataset root) for ``--data`` and ``--sequence`` (see :class:`ScanNetppDataParserConfig`)."""
    data = Path(data)
    if not data.is_dir():
        raise UserInputError(f"{data}: dataset folder not found (expected the ScanNet++ root holding data/<scene>/)")
    if _is_scene(data) and (sequence is None or sequence == data.name):
        scene = data
    elif sequence is None:
        scenes = list_scenes(data)
        if scenes:
            raise UserInputError(f"{data}: is a dataset root; pass --sequence, e.g. one of: {_some(scenes)}")
        raise UserInputError(f"{data}: no ScanNet++ scene here (expected data/<scene>/ with dslr/, iphone/ or scans/)")
    else:
        candidates = [data / "data" / sequence, data / sequence]
        scene = next((c for c in candidates if _is_scene(c)), None)
        if scene is None:
            where = data / "data" if (data / "data").is_dir() else data
            raise UserInputError(
                f"{where / sequence}: no such ScanNet++ scene; scenes in {where}: {_some(list_scenes(data))}"
            )
    root = scene.parent.parent if scene.parent.name == "data" else scene.parent
    return scene, root


# ----------------------------------------------------------------------------------------------------------------
# Device scans
# ----------------------------------------------------------------------------------------------------------------


def _colmap_images_by_name(images_txt: Path) -> Dict[str, sio.ColmapImage]:
    """COLMAP images by name, also by base name (``DSC01752.JPG`` listed as ``.../DSC01752.JPG``)."""
    images = sio.read_colmap_images_txt(images_txt)
    by_name = {im.name: im for im in images}
    for im in images:
        by_name.setdefault(Path(im.name).name, im)
    return by_name


def scan_dslr(scene_dir: Path, root: Path, config: ScanNetppDataParserConfig) -> ScanNetppScene:
    """Frames, poses, intrinsics and (remapped) depth of a scene's DSLR capture."""
    dslr = require(scene_dir / "dslr", "the scene's DSLR capture", is_dir=True)
    tf_path = dslr / "nerfstudio" / "transforms_undistorted.json"
    require(tf_path, "run the ScanNet++ toolkit's dslr.undistort first, or use --device iphone")
    image_dir = require(dslr / "undistorted_images", "run the ScanNet++ toolkit's dslr.undistort first", is_dir=True)
    tf = sio.read_transforms_json(tf_path)
    if tf.camera_model and tf.camera_model.upper() not in ("PINHOLE", "SIMPLE_PINHOLE"):
        raise UserInputError(f"{tf_path}: camera_model is {tf.camera_model}, expected PINHOLE (undistorted images)")
    if any(abs(v) > 0 for v in tf.distortion.values()):
        raise UserInputError(f"{tf_path}: has non-zero distortion coefficients, expected an undistorted PINHOLE camera")

    for f in tf.frames:  # every listed image, used or not: a listing that points out of the scene is refused
        resolve_listed(image_dir / f.file_path, scene_dir, f"file_path {f.file_path!r} of {tf_path.name}")
    all_frames = sorted(tf.frames, key=lambda f: f.file_path)
    index_of = {f.file_path: i for i, f in enumerate(all_frames)}
    if len(index_of) != len(all_frames):
        raise UserInputError(f"{tf_path}: some file_path is listed twice")
    frames = [f for f in all_frames if config.include_test_frames or not f.is_test]

    # Hidden test views of test-set scenes have no images: skip test frames without one (train frames must exist).
    test_missing = [f for f in frames if f.is_test and not (image_dir / f.file_path).is_file()]
    if test_missing:
        CONSOLE.log(f"{escape(str(tf_path))}: {len(test_missing)} test frame(s) have no undistorted image; not used")
        frames = [f for f in frames if not (f.is_test and not (image_dir / f.file_path).is_file())]
    bad = [f for f in frames if f.is_bad]
    if bad:
        listed = dio.format_frames([f.file_path for f in bad], 10)
        CONSOLE.log(f"{escape(str(tf_path))}: skipping {len(bad)} frame(s) flagged is_bad: {escape(listed)}")
        frames = [f for f in frames if not f.is_bad]
    if not frames:
        raise UserInputError(f"{tf_path}: no usable frames (all flagged is_bad or without images)")
    stride = config.stride(PROFILE)
    frames = [frames[i] for i in stride_positions(len(frames), stride)]  # frames 0, stride, 2·stride, ... of the list

    images_txt = dslr / "colmap" / "images.txt"
    colmap_images = _colmap_images_by_name(images_txt) if config.pose_source == "colmap" else None

    for f in frames:
        path = image_dir / f.file_path
        if not path.is_file():
            listed = f" and {images_txt}" if colmap_images is not None and f.file_path in colmap_images else ""
            raise UserInputError(f"{path}: image missing (listed in {tf_path.name}{listed})")

    names = [f.file_path for f in frames]
    if config.pose_source == "colmap":
        assert colmap_images is not None
        missing = [n for n in names if n not in colmap_images and Path(n).name not in colmap_images]
        if missing:
            raise UserInputError(
                f"{images_txt}: no pose for {len(missing)} frame(s) of {tf_path.name}: {dio.format_frames(missing, 5)}"
            )
        c2w = np.stack([colmap_images.get(n, colmap_images.get(Path(n).name)).c2w() for n in names])
    elif config.pose_source == "nerfstudio":
        c2w = sio.nerfstudio_to_opencv_c2w(np.stack([f.transform_matrix for f in frames]), tf.applied_transform)
    else:
        raise UserInputError(f"{tf_path}: unknown pose_source {config.pose_source!r} (expected colmap or nerfstudio)")

    finite, c2w = valid_poses(c2w, names, images_txt if config.pose_source == "colmap" else tf_path)
    frames = [f for f, ok in zip(frames, finite) if ok]
    c2w = c2w[finite]
    names = [f.file_path for f in frames]
    image_paths = [image_dir / n for n in names]
    size = check_sizes(image_paths, "image")
    if size != (tf.width, tf.height):
        raise UserInputError(
            f"{image_paths[0]}: image is {size[0]}x{size[1]}, but {tf_path.name} says {tf.width}x{tf.height}"
        )

    # Depth: remap the toolkit's fisheye renders, or leave it to the Gaussians.
    depth_dir = dslr / "render_depth"
    mode = config.dslr_depth
    if mode == "auto":
        mode = "remap" if depth_dir.is_dir() and any(depth_dir.glob("*.png")) else "gaussians"
    depth_paths: Optional[List[Path]] = None
    origin = "none"
    if mode == "remap":
        require(depth_dir, "depth rendered by the ScanNet++ toolkit's common.render; or use --dslr-depth gaussians",
                 is_dir=True)
        cams_txt = dslr / "colmap" / "cameras.txt"
        cameras = sio.read_colmap_cameras_txt(cams_txt)
        if len(cameras) == 1:
            cam_of = [next(iter(cameras.values()))] * len(names)
        else:
            if colmap_images is None:  # nerfstudio poses: images.txt is only needed to tell the cameras apart
                colmap_images = _colmap_images_by_name(images_txt)
            absent = [n for n in names if n not in colmap_images and Path(n).name not in colmap_images]
            if absent:
                raise UserInputError(f"{images_txt}: {absent[0]} is not listed (its camera is unknown)")
            cam_ids = [colmap_images.get(n, colmap_images.get(Path(n).name)).camera_id for n in names]
            unknown = sorted({c for c in cam_ids if c not in cameras})
            if unknown:
                raise UserInputError(f"{cams_txt}: no camera {unknown[0]} (used in {images_txt})")
            cam_of = [cameras[c] for c in cam_ids]
        sources = [depth_dir / f"{n.split('.')[0]}.png" for n in names]  # the toolkit's naming
        for source in sources:
            resolve_listed(source, scene_dir, "depth render of the scene")
        absent = [p for p in sources if not p.is_file()]
        if absent:
            raise UserInputError(
                f"{absent[0]}: missing depth render ({len(absent)} of {len(sources)} frames lack one); re-run the "
                "toolkit's common.render or pass --dslr-depth gaussians"
            )
        check_depth_maps(sources, DEPTH_SCALE_MM)
        cache = config.cache_folder(scene_dir.name)
        depth_paths = remap_dslr_depths(sources, cam_of, tf.K, (tf.width, tf.height), cache)
        origin = "mesh-remapped"
    elif mode != "gaussians":
        raise UserInputError(f"{dslr}: unknown dslr_depth {config.dslr_depth!r} (expected auto, remap or gaussians)")

    return ScanNetppScene(
        scene_dir=scene_dir,
        scene_id=scene_dir.name,
        root=root,
        device="dslr",
        frame_names=names,
        frame_indices=[index_of[n] for n in names],
        image_paths=image_paths,
        c2w_cv=c2w,
        K=np.repeat(tf.K[None], len(names), axis=0),
        image_size=size,
        depth_paths=depth_paths,
        depth_size=size,
        depth_origin=origin,
        mesh_path=scene_dir / "scans" / MESH_NAME,
    )


def scan_iphone(scene_dir: Path, root: Path, config: ScanNetppDataParserConfig) -> ScanNetppScene:
    """Frames, poses, intrinsics and depth maps of a scene's iPhone capture."""
    iphone = require(scene_dir / "iphone", "the scene's iPhone capture", is_dir=True)
    expected = "decode the iPhone video with the ScanNet++ toolkit's iphone.prepare_iphone_data"
    rgb_dir = require(iphone / "rgb", expected, is_dir=True)
    depth_dir = require(iphone / "depth", expected, is_dir=True)
    json_path = require(iphone / "pose_intrinsic_imu.json", "per-frame poses and intrinsics of the iPhone capture")
    images = dio.numbered_files(rgb_dir, r"frame_(\d+)\.(?:jpg|jpeg|png)")
    if not images:
        raise UserInputError(f"{rgb_dir}: no images (expected frame_%06d.jpg)")
    stride = config.stride(PROFILE)
    images = [images[i] for i in stride_positions(len(images), stride)]
    poses = sio.read_pose_intrinsic_imu_json(json_path)

    names = [path.stem for _, path in images]
    missing = [n for n in names if n not in poses]
    if missing:
        raise UserInputError(
            f"{json_path}: no entry for {len(missing)} frame(s) of {rgb_dir.name}/: {dio.format_frames(missing, 5)}"
        )
    depth_paths = [depth_dir / f"{n}.png" for n in names]
    for path in [p for _, p in images] + depth_paths:  # folder entries may be links: none may lead out of the scene
        resolve_listed(path, scene_dir, "frame file of the scene")
    absent = [p for p in depth_paths if not p.is_file()]
    if absent:
        raise UserInputError(f"{absent[0]}: depth map missing ({len(absent)} of {len(names)} selected frames lack one)")
    c2w = np.stack([poses[n].c2w for n in names])
    finite, c2w = valid_poses(c2w, names, json_path)
    keep = np.flatnonzero(finite)
    names = [names[k] for k in keep]
    image_paths = [images[k][1] for k in keep]
    depth_paths = [depth_paths[k] for k in keep]
    c2w = c2w[finite]

    size = check_sizes(image_paths, "image")
    depth_size = check_sizes(depth_paths, "depth map")
    # The LiDAR depth is a downscaled view of the same camera (256x192 for 1920x1440): same aspect ratio.
    if abs(depth_size[0] * size[1] - depth_size[1] * size[0]) > 0.01 * size[0] * depth_size[1]:
        raise UserInputError(
            f"{depth_paths[0]}: depth map is {depth_size[0]}x{depth_size[1]}, not a scaled copy of the "
            f"{size[0]}x{size[1]} RGB frames (expected the same aspect ratio, e.g. 256x192 for 1920x1440)"
        )
    check_depth_maps(depth_paths, DEPTH_SCALE_MM)
    return ScanNetppScene(
        scene_dir=scene_dir,
        scene_id=scene_dir.name,
        root=root,
        device="iphone",
        frame_names=names,
        frame_indices=[images[k][0] for k in keep],
        image_paths=image_paths,
        c2w_cv=c2w,
        K=np.stack([poses[n].K for n in names]),
        image_size=size,
        depth_paths=depth_paths,
        depth_size=depth_size,
        depth_origin="iphone",
        mesh_path=scene_dir / "scans" / MESH_NAME,
    )


# ----------------------------------------------------------------------------------------------------------------
# The dataparser
# ----------------------------------------------------------------------------------------------------------------


@dataclass
class ScanNetppDataParser(SceneDataParser):
    """ScanNet++ dataparser: see the module docstring."""

    config: ScanNetppDataParserConfig
    profile = PROFILE

    def __init__(self, config: ScanNetppDataParserConfig):
        super().__init__(config=config)

    def parse_scene(self) -> ParsedScene:
        cfg = self.config
        check_split_options(cfg.data, cfg.eval_interval, cfg.frame_stride)
        scene_dir, root = resolve_scene_dir(cfg.data, cfg.sequence)
        mesh = require(scene_dir / "scans" / MESH_NAME, "the scene mesh whose vertices are the points")
        if cfg.device == "dslr":
            scene = scan_dslr(scene_dir, root, cfg)
        elif cfg.device == "iphone":
            scene = scan_iphone(scene_dir, root, cfg)
        else:
            raise UserInputError(f"{scene_dir}: unknown device {cfg.device!r} (expected dslr or iphone)")
        n = len(scene.frame_names)
        train, evals = checked_split(scene_dir, n, cfg.eval_interval)
        xyz, rgb = dio.read_ply_points(mesh)
        if len(xyz) == 0:
            raise UserInputError(f"{mesh}: mesh has no vertices (expected the scene point cloud)")
        ignore = optional_file(cfg.ignore_mask_path, scene_dir / "scans" / IGNORE_NAME, "ignore-mask file")
        if ignore is not None:
            read_ignore(ignore, len(xyz))  # indices beyond the mesh: one line naming the file
        proposals = optional_file(cfg.proposals_path, root / "mask3d_processed" / f"{scene.scene_id}.pt",
                                  "proposals file")
        gt = resolve_gt(cfg.gt_path, root, scene_dir, cfg.gt_from_annotation, cfg.cache_folder(scene.scene_id),
                        len(xyz), MESH_NAME)
        depth = (
            f"depth {scene.depth_size[0]}x{scene.depth_size[1]} ({scene.depth_origin})"
            if scene.depth_paths is not None
            else "no depth files (depth rendered from the Gaussians)"
        )
        CONSOLE.log(
            f"ScanNet++ scene {escape(scene.scene_id)} ({scene.device}): {n} frames ({len(train)} train, {len(evals)} eval), "
            f"{scene.image_size[0]}x{scene.image_size[1]}, {depth}, {len(xyz)} mesh vertices"
        )
        meta = SceneMetadata(
            dataset=self.profile.name,
            defaults=self.profile.defaults,
            scene_name=scene.scene_id,
            layout=f"scannetpp-{scene.device}",
            points_path=scene.mesh_path,
            points_source="mesh",
            proposals_path=proposals,
            gt_path=gt,
            frame_indices=list(scene.frame_indices),
            depth_filenames=None if scene.depth_paths is None else list(scene.depth_paths),
            depth_unit_scale_factor=1.0 / DEPTH_SCALE_MM,
            depth_size=scene.depth_size,
            depth_origin=scene.depth_origin,
            ignore_mask_path=ignore,
            frame_names=list(scene.frame_names),
            device=scene.device,
        )
        return ParsedScene(
            meta=meta,
            image_paths=scene.image_paths,
            c2w_cv=scene.c2w_cv,
            K=scene.K,
            image_size=scene.image_size,
            xyz=xyz,
            rgb=rgb,
            train=train,
            evals=evals,
        )


scannetpp_dataparser = DataParserSpecification(config=ScanNetppDataParserConfig(), description=PROFILE.description)
"""The ``nvsmask3d-scannetpp`` entry point (``nerfstudio.dataparser_configs``)."""
