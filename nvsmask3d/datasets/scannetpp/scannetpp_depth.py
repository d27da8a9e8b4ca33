"""ScanNet++ DSLR depth: the toolkit's fisheye mesh renders remapped into the undistorted pinhole geometry.

The toolkit's ``common.render`` renders the mesh into ``dslr/render_depth/<stem>.png`` (uint16 mm, 0 invalid) with
the *distorted* COLMAP camera (``dslr/colmap/cameras.txt``, OPENCV_FISHEYE), i.e. in the geometry of
``resized_images``, not of the undistorted images we train on. Each map is remapped with exactly the transform the
toolkit applies to the images (``cv2.fisheye.initUndistortRectifyMap(K, D, I, K_new)``), with nearest-neighbour
sampling so that depths are never blended across object edges (``docs/method.md#datasets``). The remapped maps are
cached and reused.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np
from rich.markup import escape

from nvsmask3d.console import CONSOLE, UserInputError, progress_bar
from nvsmask3d.data import io as dio
from nvsmask3d.datasets.scannetpp.scannetpp_io import ColmapCamera
from nvsmask3d.settings.identity import digest, file_stamp

DEPTH_CACHE_VERSION = 1
"""Bumped whenever the remap changes (part of the cache folder's key)."""


def undistort_maps(
    camera: ColmapCamera, K_new: np.ndarray, size_new: Tuple[int, int]
) -> Tuple[np.ndarray, np.ndarray]:
    """OpenCV remap tables taking a ``camera`` image (distorted) to the pinhole camera ``K_new`` of ``size_new``.

    For OPENCV_FISHEYE this is exactly the toolkit's image undistortion (``cv2.fisheye.initUndistortRectifyMap``
    with R = I); the OpenCV/radial models use ``cv2.initUndistortRectifyMap``; pinhole models only change K.

    Returns:
        map_x, map_y: [H_new, W_new] float32 source pixel coordinates (OpenCV pixel convention).
    """
    import cv2

    K = camera.K()
    K_new = np.asarray(K_new, dtype=np.float64)
    size = (int(size_new[0]), int(size_new[1]))
    p = camera.distortion()
    if camera.model == "OPENCV_FISHEYE":
        return cv2.fisheye.initUndistortRectifyMap(K, p.reshape(4, 1), np.eye(3), K_new, size, cv2.CV_32FC1)
    if camera.model in ("PINHOLE", "SIMPLE_PINHOLE"):
        D = np.zeros(4)
    elif camera.model == "SIMPLE_RADIAL":
        D = np.array([p[0], 0.0, 0.0, 0.0])
    elif camera.model == "RADIAL":
        D = np.array([p[0], p[1], 0.0, 0.0])
    else:  # OPENCV (k1 k2 p1 p2), FULL_OPENCV (k1 k2 p1 p2 k3 k4 k5 k6): OpenCV's own order
        D = p
    return cv2.initUndistortRectifyMap(K, D, np.eye(3), K_new, size, cv2.CV_32FC1)


def remap_depth(depth: np.ndarray, maps: Tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Resample a depth map with remap tables, nearest neighbour (no blending across edges), 0 outside the view.

    Args:
        depth: [H, W] uint16 (0 = invalid).
        maps: from :func:`undistort_maps`.

    Returns:
        [H_new, W_new] uint16.
    """
    import cv2

    assert depth.ndim == 2, depth.shape
    return cv2.remap(depth, maps[0], maps[1], interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0)


def _write_png_atomic(path: Path, image: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode {path}")
    dio.atomic_write_bytes(path, buf.tobytes())


def remap_dslr_depths(
    sources: Sequence[Path],
    cameras: Sequence[ColmapCamera],
    K_new: np.ndarray,
    size_new: Tuple[int, int],
    cache_root: Path,
) -> List[Path]:
    """Remap the toolkit's fisheye depth renders into the undistorted geometry, cached; returns the new files.

    Every source must have its camera's size (one-line error naming the file otherwise). Outputs live in
    ``<cache_root>/dslr_depth_undistorted_<key>/<stem>.png`` (key: the cameras and target geometry); a source whose
    size and modification time match the recorded ones is not remapped again.
    """
    assert len(sources) == len(cameras)
    key = {
        "version": DEPTH_CACHE_VERSION,
        "cameras": sorted({(c.model, c.width, c.height, tuple(np.round(c.params, 12).tolist())) for c in cameras}),
        "K_new": np.round(np.asarray(K_new, dtype=np.float64), 12).tolist(),
        "size": list(size_new),
    }
    out_dir = Path(cache_root) / f"dslr_depth_undistorted_{digest(key)}"
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = out_dir / "sources.json"
    try:
        manifest: Dict[str, Any] = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    except (OSError, ValueError):
        manifest = {}

    outputs = [out_dir / f"{src.stem}.png" for src in sources]
    todo = [
        i for i, (src, out) in enumerate(zip(sources, outputs))
        if not (out.is_file() and manifest.get(src.name) == file_stamp(src))
    ]
    if todo:
        maps_of: Dict[int, Tuple[np.ndarray, np.ndarray]] = {}
        with progress_bar("remapping DSLR depth to the undistorted cameras", unit="maps") as progress:
            task = progress.add_task("depth", total=len(todo))
            for i in todo:
                src, cam = sources[i], cameras[i]
                depth = dio.read_depth_png(src)
                if depth.shape != (cam.height, cam.width):
                    raise UserInputError(
                        f"{src}: depth map is {depth.shape[1]}x{depth.shape[0]}, expected {cam.width}x{cam.height} "
                        f"(the size of COLMAP camera {cam.camera_id} it was rendered with)"
                    )
                if cam.camera_id not in maps_of:
                    maps_of[cam.camera_id] = undistort_maps(cam, K_new, size_new)
                _write_png_atomic(outputs[i], remap_depth(depth, maps_of[cam.camera_id]))
                manifest[src.name] = file_stamp(src)
                progress.advance(task)
        dio.atomic_write_bytes(manifest_path, json.dumps(manifest, sort_keys=True).encode("utf-8"))
        CONSOLE.log(f"Remapped {len(todo)} fisheye depth renders into the undistorted geometry: {escape(str(out_dir))}")
    else:
        CONSOLE.log(f"Reusing {len(outputs)} remapped DSLR depth maps from {escape(str(out_dir))}")
    return outputs
