"""The embedded demo scene: a seeded procedural room written in the OpenYOLO3D Replica layout.

```
<output>/<scene>/color/<i>.jpg, depth/<i>.png, poses/<i>.txt, intrinsics.txt, <scene>_mesh.ply, demo_scene.json
<output>/ground_truth/<scene>.txt
<output>/replica_masks/<scene>.pt
```

Frames are rendered exactly by analytic ray casting of the same primitives the mesh tessellates (see
:mod:`nvsmask3d.demo.raycast`), so sensor depth agrees with the mesh and vertex colours with the frames.
The work happens in :func:`generate_demo_scene`.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Dict

import numpy as np
import tyro
from rich.markup import escape
from typing_extensions import Annotated

from nvsmask3d.console import CONSOLE, UserInputError, progress_bar
from nvsmask3d.data.io import NAME_MAX, fits_file_name, staging_directory
from nvsmask3d.demo import writer
from nvsmask3d.demo.layout import build_layout
from nvsmask3d.demo.mesh import tessellate, to_uint8
from nvsmask3d.demo.raycast import intrinsics, render, trajectory
from nvsmask3d.demo.synthetic_proposals import make_proposals
from nvsmask3d.settings.ranges import check_options

GENERATOR_VERSION = 1
"""Bumped whenever the same seed would give different files."""


@dataclass
class DemoSceneConfig:
    """Write the embedded synthetic demo scene (a furnished room) in the OpenYOLO3D Replica layout."""

    output: Path = Path("data/demo")
    """Dataset root; the scene goes to <output>/<scene>, ground truth and proposals beside it."""
    scene: Annotated[str, tyro.conf.arg(aliases=("--name",))] = "demo"
    """Scene name (folder and file stem); also --name."""
    width: int = 320
    """Frame width in pixels."""
    height: int = 240
    """Frame height in pixels."""
    num_frames: int = 80
    """Number of posed RGB-D frames on the camera loop."""
    seed: int = 0
    """Seed of the layout jitter, colours, camera keyframes and proposal defects; same seed, same files."""
    hfov_deg: float = 70.0
    """Horizontal field of view of the pinhole camera (fx = fy, cx = W / 2, cy = H / 2)."""
    room_spacing: float = 0.06
    """Vertex spacing (metres) of floor, walls and ceiling."""
    object_spacing: float = 0.035
    """Vertex spacing (metres) of the objects (finer where an object would get too few vertices)."""
    texture_spacing: float = 0.01
    """Vertex spacing (metres) of photo-textured faces (pictures, tv screen): one vertex per texel."""
    min_object_vertices: int = 400
    """Objects are tessellated finer until they have at least this many vertices (AP ignores < 100)."""
    jpeg_quality: int = 95
    """JPEG quality of the colour frames."""
    eval_every: int = 8
    """Held-out suggestion recorded in demo_scene.json: every n-th frame (0, n, 2n, ...)."""
    overwrite: bool = False
    """Replace an existing scene of the same name (otherwise refuse)."""


def _validate(c: DemoSceneConfig) -> None:
    if not c.scene or c.scene.startswith(".") or any(ch in c.scene for ch in "/\\\0"):
        raise UserInputError(f"invalid scene name {c.scene!r}: use a plain folder name")
    if not fits_file_name(f"{c.scene}_mesh.ply"):  # the longest file named after the scene
        raise UserInputError(
            f"--scene: a name of {len(c.scene.encode('utf-8', 'surrogateescape'))} bytes is too long for the scene's "
            f"files (<scene>_mesh.ply must fit in {NAME_MAX} bytes); use at most {NAME_MAX - len('_mesh.ply')} bytes"
        )
    check_options(c)  # every numeric option within its range (nvsmask3d.settings.ranges)


def replica_class_ids() -> Dict[str, int]:
    """Replica class name -> label id, from the Replica class list beside its profile (read as a package file: the
    demo layer sits below ``datasets/``)."""
    data = json.loads(files("nvsmask3d.datasets.replica").joinpath("replica.json").read_text())
    return {c["name"]: int(c["id"]) for c in data["classes"]}


def scene_paths(output: Path, scene: str) -> Dict[str, Path]:
    """Where a scene's parts live under a dataset root."""
    output = Path(output)
    return {
        "scene": output / scene,
        "ground_truth": output / "ground_truth" / f"{scene}.txt",
        "proposals": output / "replica_masks" / f"{scene}.pt",
    }


def generate_demo_scene(config: DemoSceneConfig) -> Path:
    """Generate the demo scene; returns the scene folder ``<output>/<scene>``.

    Everything is written into a temporary sibling folder first and moved into place at the end, so a failure
    or Ctrl-C leaves nothing half-written. An existing scene is replaced only with ``overwrite``.
    """
    _validate(config)
    output = Path(config.output)
    paths = scene_paths(output, config.scene)
    existing = [p for p in paths.values() if p.exists()]
    if existing and not config.overwrite:
        raise UserInputError(f"{existing[0]} already exists; pass --overwrite to replace the scene")
    if output.exists() and not output.is_dir():
        raise UserInputError(f"output {output} exists and is not a folder")
    created = not output.exists()
    output.mkdir(parents=True, exist_ok=True)
    done = False
    try:
        with staging_directory(output, prefix=f".{config.scene}.partial-") as tmp:
            t0 = time.perf_counter()
            stats = _build(config, tmp)
            _commit(tmp, paths, config.scene)
            done = True
        CONSOLE.print(
            f"Demo scene [bold]{escape(config.scene)}[/bold]: {stats['num_vertices']} vertices, "
            f"{stats['num_instances']} instances of {stats['num_classes']} classes, "
            f"{config.num_frames} frames {config.width}x{config.height} in {time.perf_counter() - t0:.1f} s"
        )
    finally:
        if not done and created:
            try:
                output.rmdir()  # only when we made it and it is still empty
            except OSError:
                pass
    return paths["scene"]


def _commit(tmp: Path, paths: Dict[str, Path], scene: str) -> None:
    """Move the finished scene into place (replacing an old one); the scene folder moves last."""
    trash = tmp / ".old"
    trash.mkdir()
    for key, p in paths.items():
        if p.exists():
            os.replace(p, trash / key)
    for key in ("ground_truth", "proposals"):
        paths[key].parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp / paths[key].parent.name / paths[key].name, paths[key])
    os.replace(tmp / scene, paths["scene"])


def _build(config: DemoSceneConfig, root: Path) -> Dict[str, int]:
    class_ids = replica_class_ids()
    seq = np.random.SeedSequence(config.seed)
    layout_seed, proposal_seed = seq.spawn(2)
    layout = build_layout(np.random.default_rng(layout_seed), config.texture_spacing)
    unknown = sorted({o.name for o in layout.objects if o.name is not None} - set(class_ids))
    if unknown:
        raise RuntimeError(f"demo classes missing from replica.json: {unknown}")

    mesh = tessellate(layout.objects, config.room_spacing, config.object_spacing, config.texture_spacing,
                      config.min_object_vertices)
    n = len(mesh.vertices)

    # ground truth: label_id * 1000 + instance, instances numbered per class from 1 in layout order
    per_class: Dict[str, int] = {}
    object_code = np.zeros(len(layout.objects), dtype=np.int64)
    instances = []
    for oi, obj in enumerate(layout.objects):
        if obj.name is None:
            continue
        per_class[obj.name] = per_class.get(obj.name, 0) + 1
        object_code[oi] = class_ids[obj.name] * 1000 + per_class[obj.name]
        instances.append(
            {"id": int(object_code[oi]), "class": obj.name, "label_id": class_ids[obj.name],
             "instance": per_class[obj.name], "num_vertices": int((mesh.object_index == oi).sum())}
        )
    gt = object_code[mesh.object_index]
    structure_face = np.where(mesh.object_index == 0, mesh.face_index, -1)
    masks, scores, records, defects = make_proposals(gt, mesh.vertices, structure_face,
                                                     np.random.default_rng(proposal_seed))

    scene_dir = root / config.scene
    for sub in ("color", "depth", "poses"):
        (scene_dir / sub).mkdir(parents=True)
    (root / "ground_truth").mkdir()
    (root / "replica_masks").mkdir()

    K = writer.parse_matrix(writer.matrix_text(intrinsics(config.width, config.height, config.hfov_deg)))
    K4 = np.eye(4)
    K4[:3, :3] = K
    K4[:2, 2] -= 0.5  # the release's intrinsics.txt has integer pixel centres; the dataparser adds the 0.5 back
    (scene_dir / "intrinsics.txt").write_text(writer.matrix_text(K4))
    writer.write_ply(scene_dir / f"{config.scene}_mesh.ply", mesh.vertices.astype(np.float32), mesh.colours,
                     mesh.faces)
    writer.write_ground_truth(root / "ground_truth" / f"{config.scene}.txt", gt)
    writer.write_proposals(root / "replica_masks" / f"{config.scene}.pt", masks, scores)

    parts = [p for o in layout.objects for p in o.parts]
    verts32 = mesh.vertices.astype(np.float32).astype(np.float64)
    visible_frames = np.zeros(len(layout.objects), dtype=np.int64)
    poses = trajectory(layout.keyframes, config.num_frames)
    with progress_bar("rendering demo frames", unit="frames") as progress:
        task = progress.add_task("frames", total=len(poses))
        for i, c2w in enumerate(poses):
            text = writer.matrix_text(c2w)
            c2w = writer.parse_matrix(text)  # render exactly the pose that is written
            (scene_dir / "poses" / f"{i}.txt").write_text(text)
            rgb, depth, _ = render(parts, c2w, K, config.width, config.height)
            writer.write_jpeg(scene_dir / "color" / f"{i}.jpg", to_uint8(rgb), config.jpeg_quality)
            writer.write_depth_png(scene_dir / "depth" / f"{i}.png", depth)
            visible_frames += _visible_objects(verts32, mesh.object_index, len(layout.objects), c2w, K, depth)
            progress.advance(task)

    obj_of_code = {int(object_code[oi]): oi for oi in range(len(layout.objects)) if object_code[oi]}
    for inst in instances:
        inst["frames_visible"] = int(visible_frames[obj_of_code[inst["id"]]])
    meta = {
        "generator": "nvsmask3d.demo",
        "generator_version": GENERATOR_VERSION,
        "scene": config.scene,
        "seed": config.seed,
        "width": config.width,
        "height": config.height,
        "num_frames": config.num_frames,
        "hfov_deg": config.hfov_deg,
        "intrinsics": K.tolist(),
        "depth_scale": writer.DEPTH_SCALE,
        "pose_convention": "camera-to-world, OpenCV axes (x right, y down, z forward); world +z up, metres",
        "spacing": {"room": config.room_spacing, "object": config.object_spacing,
                    "texture": config.texture_spacing, "min_object_vertices": config.min_object_vertices},
        "jpeg_quality": config.jpeg_quality,
        "num_vertices": n,
        "num_faces": int(len(mesh.faces)),
        "num_structure_vertices": int((gt == 0).sum()),
        "instances": instances,
        "held_out": {"eval_every": config.eval_every,
                     "frames": list(range(0, config.num_frames, config.eval_every))},
        "proposals": {"num_masks": int(masks.shape[1]), "defects": defects, "masks": records},
    }
    writer.write_json(scene_dir / "demo_scene.json", meta)
    return {"num_vertices": n, "num_instances": len(instances), "num_classes": len(per_class)}


def _visible_objects(verts, object_index, num_objects, c2w, K, depth, tol=0.01, min_points=20):
    """[num_objects] 1 where at least ``min_points`` vertices of the object are seen in this frame, else 0."""
    pc = (verts - c2w[:3, 3]) @ c2w[:3, :3]
    z = pc[:, 2]
    h, w = depth.shape
    front = z > 1e-6
    u = np.floor(K[0, 0] * pc[:, 0] / np.where(front, z, 1) + K[0, 2]).astype(np.int64)
    v = np.floor(K[1, 1] * pc[:, 1] / np.where(front, z, 1) + K[1, 2]).astype(np.int64)
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    seen = np.zeros(len(verts), dtype=bool)
    idx = np.flatnonzero(inside)
    seen[idx] = np.abs(depth[v[idx], u[idx]] - z[idx]) <= tol
    counts = np.bincount(object_index[seen], minlength=num_objects)
    return (counts >= min_points).astype(np.int64)
