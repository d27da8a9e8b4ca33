"""Writers of the OpenYOLO3D Replica layout: frames, poses, intrinsics, PLY mesh, ground truth, proposals.

All writers are byte-deterministic: fixed number formats, no timestamps.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict

import numpy as np

DEPTH_SCALE = 6553.5
"""Depth PNG units per metre (Replica)."""


def matrix_text(m: np.ndarray) -> str:
    """A matrix as text rows of space-separated numbers with 9 decimals."""
    return "".join(" ".join(f"{v:.9f}" for v in row) + "\n" for row in np.asarray(m, dtype=np.float64))


def parse_matrix(text: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()] for line in text.strip().splitlines()], dtype=np.float64)


def write_jpeg(path: Path, rgb: np.ndarray, quality: int) -> None:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for {path}")
    path.write_bytes(buf.tobytes())


def depth_to_uint16(depth: np.ndarray) -> np.ndarray:
    """Metres to Replica depth units (0 = no depth), rounded, clipped to the uint16 range."""
    return np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def write_depth_png(path: Path, depth: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", depth_to_uint16(depth))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    path.write_bytes(buf.tobytes())


def write_ply(path: Path, vertices: np.ndarray, colours: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY: vertex x, y, z float32, red, green, blue uchar; face list uchar int vertex_indices."""
    header = (
        "ply\n"
        "format binary_little_endian 1.0\n"
        "comment nvsmask3d demo scene\n"
        f"element vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\n"
        "property list uchar int vertex_indices\n"
        "end_header\n"
    )
    v = np.empty(len(vertices), dtype=[("xyz", "<f4", (3,)), ("rgb", "u1", (3,))])
    v["xyz"], v["rgb"] = vertices, colours
    f = np.empty(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    f["n"], f["idx"] = 3, faces
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def write_ground_truth(path: Path, gt: np.ndarray) -> None:
    path.write_text("".join(f"{int(c)}\n" for c in gt))


def write_proposals(path: Path, masks: np.ndarray, scores: np.ndarray) -> None:
    """OpenYOLO3D proposals: ``torch.save((masks bool [N, M], scores float32 [M]))``."""
    import torch

    torch.save((torch.from_numpy(np.ascontiguousarray(masks, dtype=bool)),
                torch.from_numpy(np.asarray(scores, dtype=np.float32))), path)


def write_json(path: Path, data: Dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=1) + "\n")
