"""Tests for nvsmask3d.nvs.visibility: visibility scores, depth loading/rendering, top-k views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nvsmask3d.console import UserInputError
from nvsmask3d.data.depth import load_depth_maps, sensor_depth
from nvsmask3d.data.intrinsics import integer_centre_to_continuous, scale_intrinsics
from nvsmask3d.data.proposal_index import ProposalIndex
from nvsmask3d.data.proposals import proposals_from_ground_truth
from nvsmask3d.data.scene_metadata import SceneMetadata
from nvsmask3d.nvs.visibility import (
    default_max_elements,
    render_depth_maps,
    top_k_views,
    visibility_scores,
    visible_points,
)

REAL_ROOM0 = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "replica-room0"

# ----------------------------------------------------------------------------------------------------------
# Hand-made scene: an 8x6 image, fx = fy = 10, principal point (4, 3), delta 0.4.
# Camera 0: identity (OpenGL; looks down -z). Camera 1: turned 180 degrees about y (looks down +z).
# With camera 0, a world point (x, y, -z) lands on u = 10x/z + 4, v = -10y/z + 3 at depth z.
# Depth maps are constant on 2x2 blocks so that the half-resolution maps are exact subsamples.
# ----------------------------------------------------------------------------------------------------------

W, H = 8, 6
DELTA = 0.4
K1 = torch.tensor([[10.0, 0.0, 4.0], [0.0, 10.0, 3.0], [0.0, 0.0, 1.0]], dtype=torch.float64)

POINTS = {
    #      world xyz                  camera 0                      camera 1
    "A": (0.0, 0.0, -2.0),  # pixel (4, 3), z 2 = depth            visible | behind
    "B": (0.0, 0.0, -2.39),  # pixel (4, 3), |z - d| = 0.39          visible | behind
    "C": (0.0, 0.0, -2.41),  # pixel (4, 3), |z - d| = 0.41          hidden  | behind
    "D": (-0.9, 0.0, -2.0),  # u = -0.5, outside the image           hidden  | behind
    "G": (0.78, 0.5, -2.0),  # u = 7.9, v = 0.5: last column          visible | behind
    "G2": (0.82, 0.5, -2.0),  # u = 8.1: outside                      hidden  | behind
    "H": (0.398, -0.04, -2.0),  # u = 5.99 -> pixel 5 (depth 2)       visible | behind
    "I": (0.402, -0.04, -2.0),  # u = 6.01 -> pixel 6 (depth 0.1)     hidden  | behind
    "E": (-0.025, 0.0, 0.1),  # behind cam 0 (z = -0.1, |z - d| = 0.2 at pixel (6, 3)); cam 1: pixel (6, 3), z 0.1
    "F": (-0.06, 0.04, -0.2),  # pixel (1, 1) with depth 0 (invalid), z 0.2 within delta of 0: hidden | behind
}
NAMES = list(POINTS)
VISIBLE = {0: {"A", "B", "G", "H"}, 1: {"E"}}


def hand_scene():
    pts = torch.tensor([POINTS[n] for n in NAMES], dtype=torch.float64)
    c2w = torch.zeros(2, 3, 4, dtype=torch.float64)
    c2w[0, :3, :3] = torch.eye(3, dtype=torch.float64)
    c2w[1, :3, :3] = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64))
    K = K1.expand(2, 3, 3).clone()
    depth = torch.zeros(2, H, W, dtype=torch.float32)
    depth[0] = 2.0
    depth[0, 2:4, 6:8] = 0.1
    depth[0, 0:2, 0:2] = 0.0
    depth[1, 2:4, 6:8] = 0.1
    return pts, c2w, K, depth


def masks_of(groups):
    m = torch.zeros(len(groups), len(NAMES), dtype=torch.bool)
    for i, g in enumerate(groups):
        for name in g:
            m[i, NAMES.index(name)] = True
    return m


GROUPS = [
    {"A", "B", "C", "D"},
    {"G", "H", "I", "E"},
    {"E", "F"},
    set(),
    set(NAMES),
    {"G2", "C", "I", "F"},
]


def expected_scores(groups):
    return torch.tensor([[len(g & VISIBLE[c]) for c in (0, 1)] for g in groups], dtype=torch.long)


def test_visible_points_hand_scene():
    pts, c2w, K, depth = hand_scene()
    vis = visible_points(pts, c2w, K, (W, H), depth, DELTA)
    assert vis.dtype == torch.bool and vis.shape == (2, len(NAMES))
    for c in (0, 1):
        assert {n for n, v in zip(NAMES, vis[c].tolist()) if v} == VISIBLE[c], c


def test_scores_hand_scene_exact():
    pts, c2w, K, depth = hand_scene()
    masks = masks_of(GROUPS)
    scores = visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA)
    assert scores.dtype == torch.int64 and scores.shape == (len(GROUPS), 2)
    assert torch.equal(scores, expected_scores(GROUPS))
    assert scores.tolist() == [[2, 0], [2, 1], [0, 1], [0, 0], [4, 1], [0, 0]]


def test_scores_float32_inputs_and_4x4_poses():
    pts, c2w, K, depth = hand_scene()
    c2w44 = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    c2w44[:, :3, :] = c2w
    scores = visibility_scores(pts.float(), masks_of(GROUPS), c2w44.float(), K.float(), (W, H), depth, DELTA)
    assert torch.equal(scores, expected_scores(GROUPS))


def test_half_resolution_depth_same_scores():
    pts, c2w, K, depth = hand_scene()
    masks = masks_of(GROUPS)
    half = depth[:, ::2, ::2].contiguous()  # [2, 3, 4], exact since the maps are constant on 2x2 blocks
    assert half.shape == (2, H // 2, W // 2)
    full = visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA)
    scaled = visibility_scores(pts, masks, c2w, K, (W, H), half, DELTA)
    assert torch.equal(full, scaled)
    # the same as projecting with K scaled to the depth resolution and an image the size of the depth map
    Kd = scale_intrinsics(K, (W, H), (W // 2, H // 2))
    assert torch.allclose(Kd[0], torch.tensor([[5.0, 0, 2.0], [0, 5.0, 1.5], [0, 0, 1]], dtype=torch.float64))
    direct = visibility_scores(pts, masks, c2w, Kd, (W // 2, H // 2), half, DELTA)
    assert torch.equal(direct, full)
    # and without the scaling the answer would be wrong (the check has teeth)
    wrong = visibility_scores(pts, masks, c2w, K, (W // 2, H // 2), half, DELTA)
    assert not torch.equal(wrong, full)


def test_delta_boundary_and_depth_tolerance():
    pts, c2w, K, depth = hand_scene()
    masks = masks_of([{"A", "B", "C"}])
    assert visibility_scores(pts, masks, c2w, K, (W, H), depth, 0.0)[0, 0].item() == 1  # only A (exact)
    assert visibility_scores(pts, masks, c2w, K, (W, H), depth, 0.4)[0, 0].item() == 2
    assert visibility_scores(pts, masks, c2w, K, (W, H), depth, 0.42)[0, 0].item() == 3


def test_chunking_hand_scene():
    pts, c2w, K, depth = hand_scene()
    masks = masks_of(GROUPS)
    ref = expected_scores(GROUPS)
    for pc, cc in [(1, 1), (3, 1), (1, 2), (7, 1)]:
        got = visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA, point_chunk=pc, camera_chunk=cc)
        assert torch.equal(got, ref), (pc, cc)
    for budget in (1, 2, 5, 1000, 0, None):  # 0: the device's default budget, None: one chunk
        assert torch.equal(visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA, max_elements=budget), ref)
    with pytest.raises(ValueError, match="max_elements"):
        visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA, max_elements=-1)
    assert default_max_elements("cpu") == 2**20 and default_max_elements("cuda") == 2**24


def test_fully_occluded_object_has_no_views():
    # A wall at 1 m in front of camera 0 (depth 1 everywhere); the object sits 3 m away, behind it.
    pts, c2w, K, _ = hand_scene()
    g = torch.Generator().manual_seed(0)
    obj = torch.cat([(torch.rand(50, 2, generator=g, dtype=torch.float64) - 0.5), torch.full((50, 1), -3.0)], 1)
    depth = torch.ones(2, H, W)
    depth[1] = 0.0  # camera 1 looks the other way and has no depth anyway
    masks = torch.ones(1, 50, dtype=torch.bool)
    vis = visible_points(obj, c2w, K, (W, H), depth, DELTA)
    inside = visible_points(obj, c2w, K, (W, H), torch.full((2, H, W), 3.0), DELTA)
    assert inside[0].sum() == 50  # the object is inside camera 0's image: only the wall hides it
    assert not vis.any()
    scores = visibility_scores(obj, masks, c2w, K, (W, H), depth, DELTA)
    assert scores.tolist() == [[0, 0]]
    views, valid = top_k_views(scores, 15)
    assert views.shape == (1, 15) and not valid.any() and (views == -1).all()


# ----------------------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------------------


def test_empty_proposal_zero_row_and_no_views():
    pts, c2w, K, depth = hand_scene()
    masks = torch.zeros(3, len(NAMES), dtype=torch.bool)
    masks[1] = True
    scores = visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA)
    assert scores[0].tolist() == [0, 0] and scores[2].tolist() == [0, 0]
    assert scores[1].tolist() == [4, 1]
    top = top_k_views(scores, 2)
    assert top.valid.tolist() == [[False, False], [True, True], [False, False]]
    assert top.num_views.tolist() == [0, 2, 0]
    # all proposals empty: no projection at all, still zeros
    none = visibility_scores(pts, torch.zeros(2, len(NAMES), dtype=torch.bool), c2w, K, (W, H), depth, DELTA)
    assert none.tolist() == [[0, 0], [0, 0]]


def test_wrong_mask_length_names_shapes():
    pts, c2w, K, depth = hand_scene()
    with pytest.raises(ValueError, match=r"\(2, 11\).*\(10, 3\)"):
        visibility_scores(pts, torch.ones(2, 11, dtype=torch.bool), c2w, K, (W, H), depth, DELTA)
    with pytest.raises(ValueError, match="bool"):
        visibility_scores(pts, torch.ones(2, 10, dtype=torch.float32), c2w, K, (W, H), depth, DELTA)


def test_nan_pose_names_camera():
    pts, c2w, K, depth = hand_scene()
    c2w = c2w.clone()
    c2w[1, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="camera 1 "):
        visibility_scores(pts, masks_of(GROUPS), c2w, K, (W, H), depth, DELTA)
    with pytest.raises(ValueError, match="camera 1 "):
        visible_points(pts, c2w, K, (W, H), depth, DELTA)


def test_depth_shape_mismatch():
    pts, c2w, K, depth = hand_scene()
    with pytest.raises(ValueError, match="depth"):
        visibility_scores(pts, masks_of(GROUPS), c2w, K, (W, H), depth[:1], DELTA)


def test_sensor_depth_missing_is_user_error():
    with pytest.raises(UserInputError, match="rendered"):
        load_depth_maps([None, None], 1.0)
    with pytest.raises(UserInputError, match="rendered"):
        sensor_depth(_meta(depth_filenames=None), 2)


# ----------------------------------------------------------------------------------------------------------
# Depth loading and rendering
# ----------------------------------------------------------------------------------------------------------


def _meta(**fields) -> SceneMetadata:
    """A scene record with only the depth fields of interest."""
    from nvsmask3d.datasets.registry import fallback_profile

    base = dict(dataset="replica", scene_name="s", layout="nice-slam", points_path=None, points_source="fused",
                proposals_path=None, gt_path=None, frame_indices=[], defaults=fallback_profile().defaults)
    return SceneMetadata(**base, **fields)


def write_png(path: Path, raw: np.ndarray) -> Path:
    import cv2

    assert cv2.imwrite(str(path), raw)
    return path


def test_load_depth_maps_metres_and_sizes(tmp_path):
    g = np.random.default_rng(0)
    raws = [g.integers(0, 65535, size=(6, 8), dtype=np.uint16) for _ in range(5)]
    raws[2][0, 0] = 0
    paths = [write_png(tmp_path / f"d{i}.png", r) for i, r in enumerate(raws)]
    depth = load_depth_maps(paths, 1 / 6553.5, num_workers=3)
    assert depth.dtype == torch.float32 and depth.shape == (5, 6, 8)
    want = torch.from_numpy(np.stack(raws).astype(np.float32) * np.float32(1 / 6553.5))
    assert torch.equal(depth, want)
    assert depth[2, 0, 0].item() == 0.0
    # explicit expected size, and a file of another size is named
    assert torch.equal(load_depth_maps(paths, 1 / 6553.5, size=(8, 6)), want)
    odd = write_png(tmp_path / "odd.png", np.ones((3, 4), dtype=np.uint16))
    with pytest.raises(UserInputError, match=r"odd\.png.*4x3.*8x6"):
        load_depth_maps(paths[:2] + [odd] + paths[2:], 0.001)
    with pytest.raises(UserInputError, match=r"nope\.png"):
        load_depth_maps(paths + [tmp_path / "nope.png"], 0.001)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(UserInputError, match=r"bad\.png"):
        load_depth_maps([paths[0], bad], 0.001)
    # through the dataparser metadata
    meta = _meta(depth_filenames=paths, depth_unit_scale_factor=1 / 6553.5, depth_size=(8, 6))
    assert torch.equal(sensor_depth(meta, 5), want)
    with pytest.raises(UserInputError, match="5 depth maps for 4 cameras"):
        sensor_depth(meta, 4)


def test_rendered_depth_option_matches_sensor():
    pts, c2w, K, depth = hand_scene()
    calls = []

    def render_depth(c2w_chunk, K_chunk, w, h):  # test double: looks the maps up by camera pose
        calls.append((c2w_chunk.shape[0], w, h))
        idx = [0 if torch.equal(p, c2w[0]) else 1 for p in c2w_chunk]
        out = depth[idx].clone()
        out[out == 0] = float("nan")  # "nothing rendered" comes back as NaN: must become 0 (invalid)
        return out

    rendered = render_depth_maps(render_depth, c2w, K, (W, H), chunk=1)
    assert calls == [(1, W, H), (1, W, H)]
    assert torch.equal(rendered, depth)
    masks = masks_of(GROUPS)
    assert torch.equal(visibility_scores(pts, masks, c2w, K, (W, H), rendered, DELTA), expected_scores(GROUPS))

    def wrong_shape(c2w_chunk, K_chunk, w, h):
        return torch.zeros(c2w_chunk.shape[0], h + 1, w)

    with pytest.raises(ValueError, match="shape"):
        render_depth_maps(wrong_shape, c2w, K, (W, H))

    # rendering at half resolution receives K scaled to it
    seen = []

    def half(c2w_chunk, K_chunk, w, h):
        seen.append(K_chunk.clone())
        return torch.ones(c2w_chunk.shape[0], h, w)

    out = render_depth_maps(half, c2w, K, (W, H), size=(W // 2, H // 2))
    assert out.shape == (2, H // 2, W // 2)
    assert torch.allclose(seen[0][0], scale_intrinsics(K, (W, H), (W // 2, H // 2))[0])


# ----------------------------------------------------------------------------------------------------------
# Top-k
# ----------------------------------------------------------------------------------------------------------


def test_top_k_ties_zero_scores_and_frame_order():
    scores = torch.tensor(
        [
            [5, 3, 5, 0, 1],  # top 3: c0, c2 (tie, lower index first), c1
            [0, 0, 0, 0, 0],  # nobody sees it
            [2, 2, 2, 2, 2],  # all tied: the three lowest indices
            [0, 0, 7, 0, 0],  # one positive view only
            [1, 0, 0, 4, 4],  # c3, c4 tie, then c0
        ]
    )
    frames = [40, 10, 30, 20, 0]
    views, valid = top_k_views(scores, 3, frames)
    assert views.dtype == torch.long and valid.dtype == torch.bool
    assert views.tolist() == [[1, 2, 0], [-1, -1, -1], [1, 2, 0], [2, -1, -1], [4, 3, 0]]
    assert valid.tolist() == [[True] * 3, [False] * 3, [True] * 3, [True, False, False], [True] * 3]
    # without frame indices: camera order
    views, valid = top_k_views(scores, 3)
    assert views.tolist() == [[0, 1, 2], [-1, -1, -1], [0, 1, 2], [2, -1, -1], [0, 3, 4]]
    # k larger than the number of cameras: extra slots invalid
    views, valid = top_k_views(scores, 7, torch.tensor(frames))
    assert views.shape == (5, 7)
    assert views[0].tolist() == [4, 1, 2, 0, -1, -1, -1]  # c3 has score 0: never chosen
    assert valid.sum(1).tolist() == [4, 0, 5, 1, 3]
    # k = 1 is the best view
    assert top_k_views(scores, 1).views[:, 0].tolist() == [0, -1, 0, 2, 3]
    with pytest.raises(ValueError, match="frame_indices"):
        top_k_views(scores, 3, [0, 1])


def test_top_k_is_deterministic_on_large_ties():
    g = torch.Generator().manual_seed(0)
    scores = torch.randint(0, 3, (50, 300), generator=g)
    frames = torch.randperm(300, generator=g)
    a = top_k_views(scores, 15, frames)
    b = top_k_views(scores.clone(), 15, frames.clone())
    assert torch.equal(a.views, b.views) and torch.equal(a.valid, b.valid)
    for i in range(50):  # reference: sort by (-score, index), take 15 positive, order by frame
        order = sorted(range(300), key=lambda c: (-int(scores[i, c]), c))[:15]
        order = [c for c in order if scores[i, c] > 0]
        order.sort(key=lambda c: int(frames[c]))
        assert a.views[i, : len(order)].tolist() == order
        assert a.valid[i].sum().item() == len(order)


def test_config_for_dataset():
    from nvsmask3d.datasets.registry import get_profile
    from nvsmask3d.nvs.views import views_config
    from nvsmask3d.settings.eval_options import EvalConfig
    from nvsmask3d.settings.run import resolve_run_settings

    def visibility(name, has_depth=True, **options):
        settings = resolve_run_settings(EvalConfig(**options), get_profile(name).defaults, name, has_depth)
        return views_config(settings)

    r, s = visibility("replica"), visibility("ScanNet++")
    assert (r.visibility.delta, r.visibility.top_k) == (0.4, 15)
    assert (s.visibility.delta, s.visibility.top_k) == (0.05, 5)
    with pytest.raises(ValueError, match="unknown dataset"):
        get_profile("kitti")


# ----------------------------------------------------------------------------------------------------------
# Real data: 20 Replica room0 frames (NICE-SLAM layout), points fused from their depth
# ----------------------------------------------------------------------------------------------------------


def _room0_via_dataparser(points_dir: Path):
    """The scene as the Replica dataparser gives it (points fused from the 20 frames, 3 cm voxels)."""
    from nvsmask3d.datasets.replica.dataparser import ReplicaDataParserConfig

    out = ReplicaDataParserConfig(data=REAL_ROOM0, cache_dir=points_dir, voxel_size=0.03).setup()
    out = out.get_dataparser_outputs(split="train")
    cams = out.cameras
    c = cams.camera_to_worlds.shape[0]
    K = torch.zeros(c, 3, 3)
    K[:, 0, 0], K[:, 1, 1] = cams.fx[:, 0], cams.fy[:, 0]
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = cams.cx[:, 0], cams.cy[:, 0], 1.0
    size = (int(cams.width[0, 0]), int(cams.height[0, 0]))
    meta = SceneMetadata.of(out.metadata)
    depth = sensor_depth(meta, c)
    points = out.metadata["points3D_xyz"].float()
    return points, cams.camera_to_worlds.float(), K, size, depth, list(meta.frame_indices)


def _room0_via_fusion():
    """The same through the readers and fusion helpers (for machines without nerfstudio, e.g. the GPU one)."""
    from nvsmask3d.data import io as dio
    from nvsmask3d.data.rgbd_fusion import RGBDFrame, fuse_rgbd

    cam = dio.read_cam_params_json(REAL_ROOM0 / "cam_params.json")
    # Replica's K has integer pixel centres: converted once, as the dataparser does
    K1 = integer_centre_to_continuous([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    c2w_cv = dio.read_trajectory_txt(REAL_ROOM0 / "traj.txt")
    depths = dio.numbered_files(REAL_ROOM0 / "results", r"depth(\d+)\.png")
    images = dio.numbered_files(REAL_ROOM0 / "results", r"frame(\d+)\.jpg")
    frames = [i for i, _ in depths]
    c2w_cv = c2w_cv[frames]
    fused = [RGBDFrame(img, d, K1, pose) for (_, img), (_, d), pose in zip(images, depths, c2w_cv)]
    xyz, _ = fuse_rgbd(fused, depth_scale=cam["scale"], voxel_size=0.03, show_progress=False)
    c2w = torch.from_numpy(dio.opencv_c2w_to_opengl(c2w_cv)[:, :3, :]).float()
    K = torch.from_numpy(K1).float().expand(len(frames), 3, 3).clone()
    depth = load_depth_maps([d for _, d in depths], 1.0 / cam["scale"])
    return torch.from_numpy(xyz).float(), c2w, K, (int(cam["w"]), int(cam["h"])), depth, frames


@pytest.fixture(scope="module")
def room0(tmp_path_factory):
    if not (REAL_ROOM0 / "traj.txt").is_file():
        pytest.skip(f"{REAL_ROOM0} not available")
    try:
        import nerfstudio  # noqa: F401
    except ImportError:
        points, c2w, K, size, depth, frames = _room0_via_fusion()
    else:
        points, c2w, K, size, depth, frames = _room0_via_dataparser(tmp_path_factory.mktemp("room0_points"))
    # ~20 random proposals: axis-aligned boxes around random scene points (sizes 0.2 - 1.5 m), plus an empty one
    g = torch.Generator().manual_seed(0)
    centres = points[torch.randint(0, points.shape[0], (20,), generator=g)]
    half = 0.1 + 0.65 * torch.rand(20, 3, generator=g)
    masks = ((points[None] - centres[:, None]).abs() <= half[:, None]).all(-1)  # [20, N]
    masks = torch.cat([masks, torch.zeros(1, points.shape[0], dtype=torch.bool)])
    return dict(points=points, masks=masks, c2w=c2w, K=K, size=size, depth=depth, frames=frames)


def test_room0_scores_chunk_invariant_and_positive(room0):
    r = room0
    assert r["size"] == (1200, 680) and r["depth"].shape == (20, 680, 1200)
    args = (r["points"], r["masks"], r["c2w"], r["K"], r["size"], r["depth"], 0.4)
    one = visibility_scores(*args, max_elements=None)
    tiny = visibility_scores(*args, point_chunk=997, camera_chunk=3)
    budget = visibility_scores(*args, max_elements=20_000)
    assert one.shape == (21, 20)
    assert torch.equal(one, tiny) and torch.equal(one, budget)
    # reference: per proposal, sum of the per-point visibility
    vis = visible_points(r["points"], r["c2w"], r["K"], r["size"], r["depth"], 0.4)
    ref = torch.stack([vis[:, m].sum(1) for m in r["masks"]])
    assert torch.equal(one, ref)
    # every fused point was seen by some frame, so every non-empty proposal is seen
    counts = r["masks"].sum(1)
    assert (counts[:-1] > 0).all()
    assert (one[:-1].max(1).values > 0).all()
    assert (one <= counts[:, None]).all()
    assert one[-1].tolist() == [0] * 20
    # most fused points are visible from some frame (voxel averages at 3 cm, delta 0.4 m)
    assert vis.any(0).float().mean() > 0.95
    views, valid = top_k_views(one, 15, r["frames"])
    assert valid[:-1, 0].all() and not valid[-1].any()
    f = torch.tensor(r["frames"])
    for i in range(20):
        chosen = views[i][valid[i]]
        assert (one[i, chosen] > 0).all()
        assert torch.equal(f[chosen], f[chosen].sort().values)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_room0_cpu_gpu_identical(room0):
    r = room0
    args = (r["points"], r["masks"], r["c2w"], r["K"], r["size"], r["depth"], 0.4)
    cpu = visibility_scores(*args)
    cuda = torch.device("cuda")
    gpu_args = (r["points"].to(cuda), r["masks"].to(cuda), r["c2w"].to(cuda), r["K"].to(cuda), r["size"],
                r["depth"].to(cuda), 0.4)
    gpu = visibility_scores(*gpu_args)
    assert gpu.device.type == "cuda"
    assert torch.equal(cpu, gpu.cpu())
    # depth left on the CPU while computing on the GPU, and a tiny chunking
    mixed = visibility_scores(*gpu_args[:5], r["depth"], 0.4, point_chunk=4093, camera_chunk=7)
    assert torch.equal(cpu, mixed.cpu())
    assert torch.equal(top_k_views(cpu, 15, r["frames"]).views, top_k_views(gpu, 15, r["frames"]).views.cpu())


# ----------------------------------------------------------------------------------------------------------
# View score by distinct pixels (OpenMask3D) against points (the paper)
# ----------------------------------------------------------------------------------------------------------


def _tiny_camera():
    """A 4x2 image, f = 1, principal point (2, 1); camera 0 the identity (looks down -z), camera 1 turned to look
    down +z, so it sees none of the points (all at z < 0)."""
    c2w = torch.stack([torch.eye(4)[:3], torch.diag(torch.tensor([-1.0, 1.0, -1.0, 1.0]))[:3]])
    K = torch.tensor([[1.0, 0.0, 2.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]).expand(2, 3, 3).contiguous()
    # at depth 1: u = x + 2, v = -y + 1
    points = torch.tensor([
        [-1.9, 0.9, -1.0],  # u 0.1, v 0.1: pixel (0, 0)
        [-1.4, 0.6, -1.0],  # u 0.6, v 0.4: pixel (0, 0) too (shares it with the first)
        [0.5, -0.5, -1.0],  # u 2.5, v 1.5: pixel (2, 1)
        [1.5, 0.5, -1.0],   # u 3.5, v 0.5: pixel (3, 0)
        [1.5, 0.5, -3.0],   # behind the depth surface (z 3 against depth 1): not visible
    ], dtype=torch.float64)
    depth = torch.ones((2, 2, 4))
    masks = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 0, 0, 0], [0, 1, 0, 1, 1]], dtype=torch.bool)
    return points, masks, c2w, K, depth


@pytest.mark.parametrize("chunks", [{}, {"point_chunk": 1, "camera_chunk": 1}, {"point_chunk": 2}])
def test_view_score_pixels_counts_a_shared_pixel_once(chunks):
    points, masks, c2w, K, depth = _tiny_camera()
    by_points = visibility_scores(points, masks, c2w, K, (4, 2), depth, 0.1, **chunks)
    by_pixels = visibility_scores(points, masks, c2w, K, (4, 2), depth, 0.1, score="pixels", **chunks)
    assert by_points.tolist() == [[4, 0], [2, 0], [2, 0]]
    assert by_pixels.tolist() == [[3, 0], [1, 0], [2, 0]]  # points 0 and 1 share pixel (0, 0)


def test_view_score_pixels_on_depth_at_another_resolution_counts_rgb_pixels():
    points, masks, c2w, K, depth = _tiny_camera()
    half = depth[:, :1, :2]  # 2x1 depth map: the pixels counted are still the 4x2 image's
    assert visibility_scores(points, masks, c2w, K, (4, 2), half, 0.1, score="pixels").tolist() == [
        [3, 0], [1, 0], [2, 0]]


def test_view_score_is_checked():
    points, masks, c2w, K, depth = _tiny_camera()
    with pytest.raises(ValueError, match="score must be 'points' or 'pixels'"):
        visibility_scores(points, masks, c2w, K, (4, 2), depth, 0.1, score="area")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_view_score_pixels_on_gpu_equals_cpu():
    gen = torch.Generator().manual_seed(0)
    points = torch.rand((2000, 3), generator=gen, dtype=torch.float64) * 2 - torch.tensor([1.0, 1.0, 3.0],
                                                                                       dtype=torch.float64)
    masks = torch.rand((7, 2000), generator=gen) < 0.3
    c2w = torch.eye(4)[:3].expand(3, 3, 4).contiguous()
    K = torch.tensor([[8.0, 0.0, 8.0], [0.0, 8.0, 6.0], [0.0, 0.0, 1.0]]).expand(3, 3, 3).contiguous()
    depth = torch.full((3, 12, 16), 2.0)
    cpu = visibility_scores(points, masks, c2w, K, (16, 12), depth, 1.5, score="pixels", point_chunk=300)
    gpu = visibility_scores(points.cuda(), masks.cuda(), c2w.cuda(), K.cuda(), (16, 12), depth.cuda(), 1.5,
                            score="pixels")
    assert cpu.sum() > 0 and torch.equal(cpu, gpu.cpu())


# ----------------------------------------------------------------------------------------------------------
# The sparse count (over (proposal, point) pairs) against the dense product: the same integers everywhere
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("score", ["points", "pixels"])
@pytest.mark.parametrize("chunks", [{}, {"point_chunk": 1, "camera_chunk": 1}, {"point_chunk": 3},
                                    {"max_elements": 5}])
def test_hand_scene_sparse_equals_dense(score, chunks):
    pts, c2w, K, depth = hand_scene()
    masks = masks_of(GROUPS)
    dense = visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA, score=score, method="dense", **chunks)
    sparse = visibility_scores(pts, masks, c2w, K, (W, H), depth, DELTA, score=score, **chunks)
    by_index = visibility_scores(pts, ProposalIndex.from_dense(masks), c2w, K, (W, H), depth, DELTA, score=score,
                                 **chunks)
    assert torch.equal(sparse, dense) and torch.equal(by_index, dense)
    if score == "points":
        assert torch.equal(sparse, expected_scores(GROUPS))


def _random_scene(seed: int, n: int, m: int, c: int, density: float):
    g = torch.Generator().manual_seed(seed)
    points = torch.rand((n, 3), generator=g, dtype=torch.float64) * torch.tensor([4.0, 3.0, 2.0],
                                                                                 dtype=torch.float64)
    points -= torch.tensor([2.0, 1.5, 4.0], dtype=torch.float64)  # in front of cameras looking down -z
    # overlapping proposals of random sizes, some empty, some holding everything
    masks = torch.rand((m, n), generator=g) < density * torch.rand((m, 1), generator=g)
    masks[0] = False
    masks[-1] = True
    c2w = torch.eye(4)[:3].repeat(c, 1, 1)
    c2w[:, :3, 3] = (torch.rand((c, 3), generator=g) - 0.5) * 0.6
    K = torch.tensor([[12.0, 0.0, 8.0], [0.0, 12.0, 6.0], [0.0, 0.0, 1.0]]).repeat(c, 1, 1)
    depth = 2.0 + 3.0 * torch.rand((c, 12, 16), generator=g)
    depth[torch.rand((c, 12, 16), generator=g) < 0.1] = 0.0  # holes
    return points, masks, c2w, K, depth


@pytest.mark.parametrize("seed", range(6))
def test_random_scenes_sparse_equals_dense(seed):
    n, m, c = [(500, 9, 5), (2000, 40, 7), (64, 1, 3), (3000, 3, 11), (1500, 25, 1), (700, 60, 4)][seed]
    points, masks, c2w, K, depth = _random_scene(seed, n, m, c, density=0.6)
    for score in ("points", "pixels"):
        dense = visibility_scores(points, masks, c2w, K, (16, 12), depth, 1.0, score=score, method="dense")
        assert int(dense.sum()) > 0
        for chunks in ({}, {"point_chunk": 97, "camera_chunk": 2}, {"max_elements": 1000}, {"max_elements": None}):
            sparse = visibility_scores(points, masks, c2w, K, (16, 12), depth, 1.0, score=score, **chunks)
            assert torch.equal(sparse, dense), (score, chunks)
        # float32 projection and depth at half resolution: still the same integers either way
        half = depth[:, ::2, ::2].contiguous()
        for kw in ({"compute_dtype": torch.float32}, {}):
            d = visibility_scores(points, masks, c2w, K, (16, 12), half, 1.0, score=score, method="dense", **kw)
            s = visibility_scores(points, ProposalIndex.from_dense(masks), c2w, K, (16, 12), half, 1.0, score=score,
                                  **kw)
            assert torch.equal(s, d)


def test_demo_scene_sparse_equals_dense(tiny_demo_scene):
    outputs, points, gt = tiny_demo_scene
    cams = outputs.cameras
    meta = SceneMetadata.of(outputs.metadata)
    depth = sensor_depth(meta, num_cameras=len(cams))
    masks = proposals_from_ground_truth(gt).masks
    args = (points, masks, cams.camera_to_worlds.float(), cams.get_intrinsics_matrices().float(),
            (int(cams.width[0]), int(cams.height[0])), depth, 0.05)
    dense = visibility_scores(*args, method="dense")
    sparse = visibility_scores(*args)
    assert masks.shape[0] > 5 and int(dense.sum()) > 0
    assert torch.equal(sparse, dense)
    assert torch.equal(visibility_scores(*args, score="pixels"), visibility_scores(*args, score="pixels",
                                                                                   method="dense"))


def test_index_lists_over_another_point_count_are_refused():
    pts, c2w, K, depth = hand_scene()
    index = ProposalIndex.from_dense(torch.ones((2, pts.shape[0] + 1), dtype=torch.bool))
    with pytest.raises(ValueError, match="index lists are over 11 points, the scene has 10"):
        visibility_scores(pts, index, c2w, K, (W, H), depth, DELTA)
    with pytest.raises(ValueError, match="method must be 'sparse' or 'dense'"):
        visibility_scores(pts, masks_of(GROUPS), c2w, K, (W, H), depth, DELTA, method="csr")


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_sparse_on_gpu_equals_dense_on_cpu():
    points, masks, c2w, K, depth = _random_scene(3, 3000, 40, 9, density=0.6)
    cpu = visibility_scores(points, masks, c2w, K, (16, 12), depth, 1.0, method="dense")
    cuda = torch.device("cuda")
    for chunks in ({}, {"point_chunk": 211, "camera_chunk": 2}):
        gpu = visibility_scores(points.to(cuda), ProposalIndex.from_dense(masks).to(cuda), c2w.to(cuda),
                                K.to(cuda), (16, 12), depth.to(cuda), 1.0, **chunks)
        assert gpu.device.type == "cuda" and torch.equal(gpu.cpu(), cpu)
        pix = visibility_scores(points.to(cuda), masks.to(cuda), c2w.to(cuda), K.to(cuda), (16, 12), depth, 1.0,
                                score="pixels", **chunks)
        assert torch.equal(pix.cpu(), visibility_scores(points, masks, c2w, K, (16, 12), depth, 1.0, score="pixels",
                                                        method="dense"))
