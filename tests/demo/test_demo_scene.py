"""The embedded demo scene: layout on disk, exact geometry, poses, determinism, proposal defects, safe writes."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from plyfile import PlyData
from scipy.spatial import cKDTree

from nvsmask3d.console import UserInputError
from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene

REPLICA_JSON = Path(__file__).resolve().parents[2] / "nvsmask3d" / "datasets" / "replica" / "replica.json"
W, H, F = 64, 48, 60  # the shared tiny_demo_root fixture (tests/conftest.py)


def _read_intrinsics(path: Path) -> np.ndarray:
    """The camera of intrinsics.txt as the dataparser reads it: the file has Replica's integer pixel centres,
    cx + 0.5 and cy + 0.5 give the continuous convention the demo is rendered in."""
    K = np.loadtxt(path)
    K[:2, 2] += 0.5
    return K


def _config(root: Path, **kw) -> DemoSceneConfig:
    return DemoSceneConfig(output=root, **{"width": W, "height": H, "num_frames": F, "seed": 0, **kw})


@pytest.fixture(scope="module")
def scene(tiny_demo_root):
    root = tiny_demo_root
    d = root / "demo"
    ply = PlyData.read(str(d / "demo_mesh.ply"))
    v = ply["vertex"]
    meta = json.loads((d / "demo_scene.json").read_text())
    masks, scores = torch.load(root / "replica_masks" / "demo.pt")
    return {
        "root": root,
        "dir": d,
        "xyz": np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64),
        "rgb": np.stack([v["red"], v["green"], v["blue"]], 1).astype(np.float64),
        "faces": np.stack(ply["face"]["vertex_indices"]),
        "gt": np.loadtxt(root / "ground_truth" / "demo.txt", dtype=np.int64),
        "K": _read_intrinsics(d / "intrinsics.txt"),
        "meta": meta,
        "masks": masks,
        "scores": scores,
    }


def _frame(scene, i):
    d = scene["dir"]
    c2w = np.loadtxt(d / "poses" / f"{i}.txt")
    depth = cv2.imread(str(d / "depth" / f"{i}.png"), cv2.IMREAD_UNCHANGED)
    rgb = cv2.imread(str(d / "color" / f"{i}.jpg"))[..., ::-1]
    return c2w, depth, rgb


def test_layout_and_counts(scene):
    root, d, meta = scene["root"], scene["dir"], scene["meta"]
    assert sorted(p.name for p in root.iterdir()) == ["demo", "ground_truth", "replica_masks"]  # no temp folder
    for sub, ext in (("color", "jpg"), ("depth", "png"), ("poses", "txt")):
        assert sorted(p.name for p in (d / sub).iterdir()) == sorted(f"{i}.{ext}" for i in range(F))
    n = len(scene["xyz"])
    assert len(scene["gt"]) == n == meta["num_vertices"]
    assert 40_000 <= n <= 80_000
    assert scene["masks"].shape[0] == n and scene["masks"].dtype == torch.bool
    assert scene["scores"].shape == (scene["masks"].shape[1],) and scene["scores"].dtype == torch.float32
    assert scene["faces"].shape[1] == 3 and scene["faces"].min() == 0 and scene["faces"].max() < n

    K = scene["K"]
    assert K.shape == (4, 4)
    assert K[0, 0] == pytest.approx(K[1, 1]) and K[0, 2] == W / 2 and K[1, 2] == H / 2
    assert 2 * np.degrees(np.arctan(W / 2 / K[0, 0])) == pytest.approx(70.0, abs=1e-6)
    c2w, depth, rgb = _frame(scene, 0)
    assert rgb.shape == (H, W, 3) and depth.shape == (H, W) and depth.dtype == np.uint16
    assert depth[depth > 0].min() / 6553.5 > 0.3 and depth.max() / 6553.5 < 7.5

    gt = scene["gt"]
    replica = {c["id"]: c["name"] for c in json.loads(REPLICA_JSON.read_text())["classes"]}
    codes = np.unique(gt[gt > 0])
    assert (gt[gt > 0] >= 1000).all() and (codes % 1000 >= 1).all()
    labels = codes // 1000
    assert len(codes) >= 10 and len(np.unique(labels)) >= 6
    assert set(labels.tolist()) <= set(replica)
    for lab in np.unique(labels):  # instances numbered per class from 1
        assert sorted(codes[labels == lab] % 1000) == list(range(1, (labels == lab).sum() + 1))
    inst = {i["id"]: i for i in meta["instances"]}
    assert set(inst) == set(codes.tolist())
    for c in codes:
        assert inst[c]["num_vertices"] == (gt == c).sum() >= 100
        assert replica[inst[c]["label_id"]] == inst[c]["class"] and inst[c]["label_id"] == c // 1000
        assert inst[c]["frames_visible"] >= 3, inst[c]
    assert (gt == 0).sum() == meta["num_structure_vertices"] > 10_000
    assert meta["seed"] == 0 and (meta["width"], meta["height"], meta["num_frames"]) == (W, H, F)
    assert meta["held_out"]["frames"] == list(range(0, F, meta["held_out"]["eval_every"]))


def test_depth_and_mesh_agree(scene):
    """Every depth pixel back-projects onto the mesh (within the vertex spacing), and no vertex floats in front
    of the rendered surfaces; visible vertices carry the frame's colours."""
    xyz, K = scene["xyz"], scene["K"][:3, :3]
    tree = cKDTree(xyz)
    room_spacing = scene["meta"]["spacing"]["room"]
    uu, vv = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    colour_err = []
    for i in range(0, F, 6):
        c2w, depth_png, rgb = _frame(scene, i)
        depth = depth_png / 6553.5
        assert (depth_png > 0).all()  # a closed room: every ray hits something
        cam = np.stack([(uu - K[0, 2]) / K[0, 0] * depth, (vv - K[1, 2]) / K[1, 1] * depth, depth], -1)
        world = cam.reshape(-1, 3) @ c2w[:3, :3].T + c2w[:3, 3]
        dist, _ = tree.query(world)
        assert dist.max() <= 0.75 * room_spacing, (i, dist.max())  # half a grid cell's diagonal, plus rounding

        q = (xyz - c2w[:3, 3]) @ c2w[:3, :3]
        z = q[:, 2]
        front = z > 0.05
        u = np.floor(K[0, 0] * q[:, 0] / np.where(front, z, 1) + K[0, 2]).astype(int)
        v = np.floor(K[1, 1] * q[:, 1] / np.where(front, z, 1) + K[1, 2]).astype(int)
        idx = np.flatnonzero(front & (u >= 0) & (u < W) & (v >= 0) & (v < H))
        # no vertex floats in front of the nearest surface around its pixel (away from the image border; at
        # 64x48 a few vertices of sub-pixel parts, chair legs or picture edges, fall between pixel centres)
        inner = idx[(u[idx] > 0) & (u[idx] < W - 1) & (v[idx] > 0) & (v[idx] < H - 1)]
        nearest = cv2.erode(depth.astype(np.float32), np.ones((3, 3), np.uint8))
        floating = z[inner] < nearest[v[inner], u[inner]] - 0.01
        assert floating.mean() <= 0.02, (i, floating.mean())
        visible = np.abs(z[idx] - depth[v[idx], u[idx]]) <= 0.01
        assert visible.sum() >= 500
        vis = idx[visible]
        colour_err.append(np.abs(scene["rgb"][vis] - rgb[v[vis], u[vis]]).mean(1))
    assert np.median(np.concatenate(colour_err)) <= 6.0


def test_poses_are_rigid_and_smooth(scene):
    centres, forwards = [], []
    for i in range(F):
        c2w = np.loadtxt(scene["dir"] / "poses" / f"{i}.txt")
        assert c2w.shape == (4, 4)
        np.testing.assert_array_equal(c2w[3], [0, 0, 0, 1])
        R = c2w[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-6)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-6)
        assert abs(R[2, 0]) < 1e-6  # no roll: the camera x axis stays horizontal (world +z up)
        assert R[2, 1] < 0  # image down is world down-ish
        centres.append(c2w[:3, 3])
        forwards.append(R[:, 2])
    centres, forwards = np.array(centres), np.array(forwards)
    assert (centres[:, 2] > 1.2).all() and (centres[:, 2] < 1.9).all()
    assert (np.abs(centres[:, :2]) < [2.3, 1.8]).all()  # inside the room, away from the walls
    step = np.linalg.norm(np.diff(centres, axis=0, append=centres[:1]), axis=1)  # a closed loop
    turn = np.degrees(np.arccos(np.clip((forwards * np.roll(forwards, -1, 0)).sum(1), -1, 1)))
    assert step.max() < 0.45 and turn.max() < 30.0
    # the loop looks all around the room
    heading = np.degrees(np.arctan2(forwards[:, 1], forwards[:, 0]))
    assert len(np.unique(np.floor((heading + 180) / 45))) == 8


def _analyse(gt, masks):
    """Per column: the instances it covers (>= 75 % of theirs), those it touches less, its structure fraction."""
    m = masks.numpy()
    codes = np.unique(gt[gt > 0])
    out = []
    for c in range(m.shape[1]):
        col = m[:, c]
        cov = {int(k): (col & (gt == k)).sum() / (gt == k).sum() for k in codes}
        out.append({
            "covered": {k: f for k, f in cov.items() if f >= 0.75},
            "partial": {k: f for k, f in cov.items() if 0.0 < f < 0.75},
            "structure": (col & (gt == 0)).sum() / col.sum(),
        })
    return out, codes


def test_proposals_have_the_recorded_defects(scene):
    gt, masks, scores, meta = scene["gt"], scene["masks"], scene["scores"], scene["meta"]
    defects = meta["proposals"]["defects"]
    assert ((scores > 0) & (scores < 1)).all() and len(torch.unique(scores)) == len(scores)
    cols, codes = _analyse(gt, masks)
    assert all(masks[:, c].sum() >= 100 for c in range(masks.shape[1]))

    merged = [c for c, a in enumerate(cols) if len(a["covered"]) == 2]
    assert len(merged) == 1 and all(f == 1.0 for f in cols[merged[0]]["covered"].values())
    assert defects["merged"][0]["column"] == merged[0] and len(defects["merged"]) == 1
    assert sorted(defects["merged"][0]["instances"]) == sorted(cols[merged[0]]["covered"])

    halves = [c for c, a in enumerate(cols) if a["partial"] and not a["covered"] and a["structure"] == 0]
    assert len(halves) == 2
    (inst_a,), (inst_b,) = cols[halves[0]]["partial"], cols[halves[1]]["partial"]
    assert inst_a == inst_b
    assert not (masks[:, halves[0]] & masks[:, halves[1]]).any()
    assert (masks[:, halves[0]] | masks[:, halves[1]]).sum() == (gt == inst_a).sum()
    assert defects["split"] == [{"instance": inst_a, "columns": halves}]

    spurious = [c for c, a in enumerate(cols) if a["structure"] == 1.0]
    assert len(spurious) == 2 and sorted(s["column"] for s in defects["spurious"]) == spurious

    missing = {next(iter(a["covered"])): (c, a["covered"]) for c, a in enumerate(cols)
               if len(a["covered"]) == 1 and 0.8 <= next(iter(a["covered"].values())) <= 0.95}
    assert len(missing) == len(defects["missing"]) >= 2
    for rec in defects["missing"]:
        c, cov = missing[rec["instance"]]
        assert c == rec["column"] and 1 - cov[rec["instance"]] == pytest.approx(rec["missing_fraction"], abs=1e-3)
        assert 0.05 <= rec["missing_fraction"] <= 0.2

    # everything else is one clean mask per instance, and every instance appears in some mask
    special = set(merged) | set(halves) | set(spurious) | {c for c, _ in missing.values()}
    clean = [c for c in range(len(cols)) if c not in special]
    assert all(list(cols[c]["covered"].values()) == [1.0] and cols[c]["structure"] == 0 for c in clean)
    seen = {k for a in cols for k in list(a["covered"]) + list(a["partial"])}
    assert seen == set(codes.tolist())
    assert len(clean) + 1 + 2 + 2 + len(missing) == masks.shape[1] == meta["proposals"]["num_masks"]


def test_same_seed_same_bytes_and_other_seed_differs(scene, tmp_path):
    generate_demo_scene(_config(tmp_path / "a"))
    ref, new = scene["root"], tmp_path / "a"
    files = sorted(p.relative_to(ref) for p in ref.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(new) for p in new.rglob("*") if p.is_file())
    for rel in files:
        assert (ref / rel).read_bytes() == (new / rel).read_bytes(), rel

    generate_demo_scene(_config(tmp_path / "b", seed=1, num_frames=4))
    other = tmp_path / "b"
    assert (other / "demo" / "demo_mesh.ply").read_bytes() != (ref / "demo" / "demo_mesh.ply").read_bytes()
    assert (other / "demo" / "poses" / "0.txt").read_text() != (ref / "demo" / "poses" / "0.txt").read_text()


def test_refuses_to_overwrite_and_cleans_up_after_failure(scene, tmp_path, monkeypatch):
    before = (scene["dir"] / "demo_scene.json").read_bytes()
    with pytest.raises(UserInputError, match="overwrite"):
        generate_demo_scene(_config(scene["root"]))
    assert (scene["dir"] / "demo_scene.json").read_bytes() == before

    from nvsmask3d.demo import writer

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    small = dict(width=16, height=16, num_frames=2)
    root = tmp_path / "fresh"
    monkeypatch.setattr(writer, "write_json", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        generate_demo_scene(_config(root, **small))
    assert not root.exists()  # nothing half-written, no temporary folder, not even the root we created
    root.mkdir()
    with pytest.raises(RuntimeError, match="disk full"):
        generate_demo_scene(_config(root, **small))
    assert list(root.iterdir()) == []  # a root that was there stays, empty

    monkeypatch.undo()
    generate_demo_scene(_config(root, **small))
    old = (root / "demo" / "demo_scene.json").read_bytes()
    monkeypatch.setattr(writer, "write_json", boom)
    with pytest.raises(RuntimeError):
        generate_demo_scene(_config(root, overwrite=True, seed=3, **small))
    assert sorted(p.name for p in root.iterdir()) == ["demo", "ground_truth", "replica_masks"]
    assert (root / "demo" / "demo_scene.json").read_bytes() == old  # the old scene survives a failed overwrite

    monkeypatch.undo()
    generate_demo_scene(_config(root, overwrite=True, seed=3, **small))
    assert json.loads((root / "demo" / "demo_scene.json").read_text())["seed"] == 3
    assert sorted(p.name for p in root.iterdir()) == ["demo", "ground_truth", "replica_masks"]


@pytest.mark.parametrize(
    "kw, match",
    [({"width": 8}, r"--width must be in \[16, 4096\], got 8"), ({"scene": "a/b"}, "scene name"),
     ({"num_frames": 1}, r"--num-frames must be in \[2, 10000\], got 1"),
     ({"jpeg_quality": 0}, r"--jpeg-quality must be in \[1, 100\], got 0"),
     ({"room_spacing": 0.0}, r"--room-spacing must be in \[0.002, 0.5\], got 0.0")],
)
def test_rejects_bad_options(tmp_path, kw, match):
    with pytest.raises(UserInputError, match=match):
        generate_demo_scene(_config(tmp_path / "root", **kw))
    assert not (tmp_path / "root").exists()


def test_clear_vertex_falls_back_to_the_farthest_one():
    from nvsmask3d.demo.synthetic_proposals import _clear_vertex

    candidates, clearance = np.array([10, 11, 12]), np.array([0.2, 0.5, 0.3])
    assert _clear_vertex(candidates, clearance, 0.9, np.random.default_rng(0)) == 11  # none clear: the farthest
    picks = {_clear_vertex(candidates, clearance, 0.25, np.random.default_rng(s)) for s in range(20)}
    assert picks == {11, 12}  # a random one of those clear enough


# The coarse tessellation of the benchmark tests (tests/helpers/benchmark_inputs.py): the floor grid of seed 2's room
# (also 7 and 11) has no vertex 0.9 m away from every object.
COARSE = dict(width=48, height=36, num_frames=4, room_spacing=0.25, object_spacing=0.08, texture_spacing=0.025,
              min_object_vertices=120)


@pytest.mark.parametrize("seed", [2, 7, 11])
def test_every_seed_makes_a_scene_at_a_coarse_room_spacing(tmp_path, seed):
    generate_demo_scene(DemoSceneConfig(output=tmp_path, scene="s", seed=seed, **COARSE))
    ply = PlyData.read(str(tmp_path / "s" / "s_mesh.ply"))["vertex"]
    xyz = np.stack([ply["x"], ply["y"], ply["z"]], 1).astype(np.float64)
    gt = np.loadtxt(tmp_path / "ground_truth" / "s.txt", dtype=np.int64)
    masks, _ = torch.load(tmp_path / "replica_masks" / "s.pt")
    masks = masks.numpy().astype(bool)
    meta = json.loads((tmp_path / "s" / "demo_scene.json").read_text())
    spurious = {s["what"]: s["column"] for s in meta["proposals"]["defects"]["spurious"]}
    assert len(spurious) == 2 and "floor blob" in spurious
    for column in spurious.values():
        assert masks[:, column].sum() > 0 and (gt[masks[:, column]] == 0).all()  # structure only
    # The floor blob is centred on the floor vertex farthest from the objects (none is 0.9 m away).
    floor = np.flatnonzero((gt == 0) & (np.abs(xyz[:, 2]) < 1e-4))
    clearance, _ = cKDTree(xyz[gt >= 1000]).query(xyz[floor], k=1)
    assert clearance.max() <= 0.9
    centre = xyz[floor[np.argmax(clearance)]]
    blob = xyz[masks[:, spurious["floor blob"]]]
    assert (np.abs(blob[:, 2]) < 1e-4).all() and np.linalg.norm(blob[:, :2] - centre[:2], axis=1).max() <= 0.57
