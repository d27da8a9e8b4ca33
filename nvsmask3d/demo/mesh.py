"""Tessellation of the demo scene into one vertex-coloured triangle mesh, vertex order = object order."""

from __future__ import annotations

from dataclasses import dataclass
from typing import List

import numpy as np

from nvsmask3d.demo.layout import SceneObject
from nvsmask3d.demo.textures import colour_at


@dataclass
class SceneMesh:
    vertices: np.ndarray  # [N, 3] float64, on the analytic surfaces
    colours: np.ndarray  # [N, 3] uint8, the texture at each vertex
    faces: np.ndarray  # [M, 3] int64
    object_index: np.ndarray  # [N] int64, index into the layout's objects (0 = room structure)
    part_index: np.ndarray  # [N] int64, index into the flat list of parts
    face_index: np.ndarray  # [N] int64, face of that part's primitive


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """[0, 1] floats to uint8 with rounding (the same quantisation for frames and vertex colours)."""
    return np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)


def _object_patches(obj: SceneObject, base: float, texture_spacing: float):
    out = []
    for part in obj.parts:
        def spacing_of(f, part=part):
            return texture_spacing if f in part.fine else base

        out.append(part.prim.tessellate(spacing_of, skip=part.skip))
    return out


def tessellate(objects: List[SceneObject], spacing: float, object_spacing: float, texture_spacing: float,
               min_object_vertices: int = 0) -> SceneMesh:
    """Tessellate every part: the room at ``spacing``, objects at ``object_spacing``, photo faces finer.

    An object that would get fewer than ``min_object_vertices`` vertices is tessellated finer until it has them
    (the evaluation ignores instances under 100 points).
    """
    verts, cols, faces, obj_ids, part_ids, face_ids = [], [], [], [], [], []
    start = 0
    part_k = 0
    for oi, obj in enumerate(objects):
        base = spacing if obj.name is None else object_spacing
        patches = _object_patches(obj, base, texture_spacing)
        for _ in range(6):
            count = sum(len(uv) for pp in patches for _, uv, _ in pp)
            if obj.name is None or count >= min_object_vertices:
                break
            base *= max(0.5, 0.97 * (count / min_object_vertices) ** 0.5)
            patches = _object_patches(obj, base, texture_spacing)
        for part, part_patches in zip(obj.parts, patches):
            for f, uv, tris in part_patches:
                fa = np.full(len(uv), f, dtype=np.int64)
                p, n = part.prim.surface(fa, uv)
                verts.append(p)
                cols.append(to_uint8(colour_at(part.material, fa, uv, p, n)))
                faces.append(tris + start)
                obj_ids.append(np.full(len(uv), oi, dtype=np.int64))
                part_ids.append(np.full(len(uv), part_k, dtype=np.int64))
                face_ids.append(fa)
                start += len(uv)
            part_k += 1
    return SceneMesh(
        vertices=np.concatenate(verts),
        colours=np.concatenate(cols),
        faces=np.concatenate(faces),
        object_index=np.concatenate(obj_ids),
        part_index=np.concatenate(part_ids),
        face_index=np.concatenate(face_ids),
    )
