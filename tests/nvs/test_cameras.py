"""Tests for nvsmask3d.nvs.cameras: geometric median, look-at, aiming, interpolation, projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from nvsmask3d.nvs.cameras import (
    aim_cameras,
    geometric_median,
    interpolate_poses,
    interpolate_poses_batched,
    look_at,
    project_points,
)

# A camera matrix as used by the interpolation tests (320x240 image).
K_TEST = torch.tensor([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
PRINCIPAL = K_TEST[:2, 2]


# ----------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------


def scipy_median(p: np.ndarray) -> np.ndarray:
    """Float64 reference: minimise the mean distance with BFGS from the mean."""
    p = np.asarray(p, dtype=np.float64)

    def fun(x):
        diff = x[None] - p
        d = np.sqrt((diff**2).sum(1))
        return d.mean(), (diff / np.maximum(d, 1e-300)[:, None]).mean(0)

    res = minimize(fun, p.mean(0), jac=True, method="BFGS", options={"gtol": 1e-13, "maxiter": 10000})
    return res.x


def random_cloud(gen: torch.Generator, n: int) -> torch.Tensor:
    """An anisotropic, skewed cloud: a sheared Gaussian blob plus a denser off-centre cluster."""
    a = torch.randn(n, 3, generator=gen, dtype=torch.float64) * torch.tensor([0.5, 0.2, 0.1], dtype=torch.float64)
    shear = torch.tensor([[1.0, 0.3, 0.0], [0.0, 1.0, 0.5], [0.2, 0.0, 1.0]], dtype=torch.float64)
    a = a @ shear
    m = n // 3
    a[:m] = a[:m] * 0.2 + torch.tensor([0.4, 0.1, -0.05], dtype=torch.float64)
    return a + torch.randn(3, generator=gen, dtype=torch.float64) * 3


def extent(p: torch.Tensor) -> float:
    return float((p.max(0).values - p.min(0).values).norm())


def random_rotation(gen: torch.Generator) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def pose(R: torch.Tensor, eye: torch.Tensor) -> torch.Tensor:
    return torch.cat([R, eye[:, None]], dim=1)


def assert_rotations(R: torch.Tensor, atol: float = 1e-6) -> None:
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye, atol=atol)
    assert torch.allclose(torch.det(R), torch.ones(R.shape[:-2], dtype=R.dtype), atol=atol)


def target_pixels(poses: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel and depth of one target [3] (or one per camera, [C, 3]) in each camera."""
    c = poses.shape[0]
    pts = target.to(poses.dtype).reshape(-1, 1, 3).expand(c, 1, 3)
    uv, z = project_points(pts, poses, K_TEST.to(poses.dtype).expand(c, 3, 3))
    return uv[:, 0], z[:, 0]


# ----------------------------------------------------------------------------------------------------------
# geometric median
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_geometric_median_matches_scipy(seed):
    gen = torch.Generator().manual_seed(seed)
    p = random_cloud(gen, 2000)
    ref = torch.from_numpy(scipy_median(p.numpy()))
    got = geometric_median(p)
    assert got.shape == (1, 3) and got.dtype == torch.float64
    assert float((got[0] - ref).norm()) < 1e-4 * extent(p)
    # float32 input: float32 output, same answer to float32 precision of the coordinates.
    got32 = geometric_median(p.float())
    assert got32.dtype == torch.float32
    assert float((got32[0].double() - ref).norm()) < 1e-4 * extent(p)


def test_geometric_median_robust_to_outlier():
    gen = torch.Generator().manual_seed(3)
    p = random_cloud(gen, 1000)
    ext = extent(p)
    base = geometric_median(p)[0]
    outlier = p.mean(0) + torch.tensor([100.0 * ext, 0.0, 0.0], dtype=torch.float64)
    moved = geometric_median(torch.cat([p, outlier[None]]))[0]
    assert float((moved - base).norm()) < 0.01 * ext
    # The mean, for contrast, moves by about ext/10.
    assert float((torch.cat([p, outlier[None]]).mean(0) - p.mean(0)).norm()) > 0.05 * ext


def test_geometric_median_exact_cases():
    # Symmetric sets: the median is the centre of symmetry; a point on the estimate gets no weight.
    square = torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 0]], dtype=torch.float64)
    assert torch.allclose(geometric_median(square)[0], torch.zeros(3, dtype=torch.float64), atol=1e-12)
    # A single point, or all points identical: that point.
    one = torch.tensor([[0.3, -2.0, 5.0]])
    assert torch.equal(geometric_median(one)[0], one[0])
    same = one.expand(7, 3)
    assert torch.allclose(geometric_median(same)[0], one[0])
    # Collinear points: the median of the coordinate along the line (odd count → the middle point).
    line = torch.tensor([[0.0, 0, 0], [1, 1, 1], [2, 2, 2], [10, 10, 10], [11, 11, 11]], dtype=torch.float64)
    assert torch.allclose(geometric_median(line)[0], torch.tensor([2.0, 2, 2], dtype=torch.float64), atol=1e-4)


def _instances(seed: int, n: int = 6000, m: int = 7):
    gen = torch.Generator().manual_seed(seed)
    pts = torch.rand(n, 3, generator=gen, dtype=torch.float64) * 4
    masks = torch.zeros(m, n, dtype=torch.bool)
    for i in range(m):
        centre = torch.rand(3, generator=gen, dtype=torch.float64) * 4
        radius = 0.4 + 0.3 * i / m
        masks[i] = (pts - centre).norm(dim=1) < radius
        masks[i, torch.randint(0, n, (5,), generator=gen)] = True  # a few stray points
    return pts, masks


def test_geometric_median_batched_equals_one_by_one():
    pts, masks = _instances(4)
    got = geometric_median(pts, masks)
    assert got.shape == (masks.shape[0], 3)
    for i in range(masks.shape[0]):
        single = geometric_median(pts[masks[i]])[0]
        assert torch.allclose(got[i], single, atol=1e-12, rtol=0), i
    # The list and padded forms agree too.
    as_list = geometric_median([pts[mk] for mk in masks])
    assert torch.allclose(as_list, got, atol=1e-12, rtol=0)
    p_max = int(masks.sum(1).max())
    padded = torch.zeros(masks.shape[0], p_max, 3, dtype=torch.float64)
    pmask = torch.zeros(masks.shape[0], p_max, dtype=torch.bool)
    for i, mk in enumerate(masks):
        c = int(mk.sum())
        padded[i, :c] = pts[mk]
        pmask[i, :c] = True
        padded[i, c:] = 1e6  # padding must be ignored
    assert torch.allclose(geometric_median(padded, pmask), got, atol=1e-12, rtol=0)


def test_geometric_median_chunked_equals_unchunked():
    pts, masks = _instances(5)
    full = geometric_median(pts, masks, max_chunk_bytes=None)
    for budget in (1, 200 * 600, 200 * 3000):  # one instance per chunk, a few, most
        chunked = geometric_median(pts, masks, max_chunk_bytes=budget)
        assert torch.allclose(chunked, full, atol=1e-12, rtol=0), budget
    # float32 points give float32 medians.
    assert geometric_median(pts.float(), masks).dtype == torch.float32


def test_size_buckets_partition_and_bounds():
    from nvsmask3d.nvs.cameras import _size_buckets

    gen = torch.Generator().manual_seed(8)
    counts = torch.cat([torch.randint(2_000, 50_001, (150,), generator=gen), torch.randint(1, 50, (50,), generator=gen)])
    for max_pairs in (None, 120_000, 10):
        blocks = _size_buckets(counts, max_pairs=max_pairs)
        assert torch.equal(torch.cat(blocks).sort().values, torch.arange(counts.shape[0]))
        for blk in blocks:
            c = counts[blk]
            padded = blk.numel() * int(c.max())
            if max_pairs is not None and blk.numel() > 1:
                assert padded <= max_pairs
            # Past the small-block allowance (2^16 padded pairs before the last row), rows differ ≤ 20 %.
            if (blk.numel() - 1) * int(c.max()) >= 1 << 16:
                assert int(c.min()) >= 0.8 * int(c.max())


def test_geometric_median_empty_mask_raises():
    pts, masks = _instances(6)
    masks[2] = False
    with pytest.raises(ValueError, match="instance 2"):
        geometric_median(pts, masks)
    with pytest.raises(ValueError, match="instance 1"):
        geometric_median([pts[:3], pts[:0]])


def test_geometric_median_stops_at_max_iters():
    gen = torch.Generator().manual_seed(7)
    p = random_cloud(gen, 500)
    assert torch.allclose(geometric_median(p, max_iters=0)[0], p.mean(0))
    # One iteration is one Weiszfeld step from the mean.
    d = (p - p.mean(0)).norm(dim=1)
    w = 1 / d
    step1 = (w[:, None] * p).sum(0) / w.sum()
    assert torch.allclose(geometric_median(p, max_iters=1)[0], step1, atol=1e-12)


# ----------------------------------------------------------------------------------------------------------
# look-at and aiming
# ----------------------------------------------------------------------------------------------------------


def test_look_at_random_cameras():
    gen = torch.Generator().manual_seed(10)
    b = 256
    eyes = torch.randn(b, 3, generator=gen, dtype=torch.float64) * 3
    targets = torch.randn(b, 3, generator=gen, dtype=torch.float64)
    refs = torch.stack([random_rotation(gen) for _ in range(b)])
    ups = refs[:, :, 1]
    R, degenerate = look_at(eyes, targets, ups, ref_rotations=refs)
    assert not degenerate.any()
    assert_rotations(R)
    # −z looks at the target; the target lands on the principal point.
    f = (targets - eyes) / (targets - eyes).norm(dim=1, keepdim=True)
    assert torch.allclose(-R[:, :, 2], f, atol=1e-12)
    uv, z = target_pixels(torch.cat([R, eyes[:, :, None]], 2), targets)
    assert (z > 0).all()
    assert float((uv - PRINCIPAL).abs().max()) < 1e-4
    # No roll: the new +y lies in the plane of f and up_ref, on up_ref's side; x is horizontal w.r.t. up_ref.
    y_new = R[:, :, 1]
    assert ((y_new * ups).sum(1) > 0).all()
    normal = torch.cross(f, ups, dim=1)
    assert torch.allclose((y_new * normal).sum(1), torch.zeros(b, dtype=torch.float64), atol=1e-9)
    assert torch.allclose((R[:, :, 0] * ups).sum(1), torch.zeros(b, dtype=torch.float64), atol=1e-12)
    # Without reference rotations the non-degenerate result is identical.
    R2, _ = look_at(eyes, targets, ups * 3.0)
    assert torch.allclose(R2, R, atol=1e-12)
    # float32 in, float32 out, still orthonormal to 1e-6.
    R32, _ = look_at(eyes.float(), targets.float(), ups.float())
    assert R32.dtype == torch.float32
    assert_rotations(R32.double())


def test_look_at_is_identity_for_a_camera_already_facing_the_target():
    eyes = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    targets = eyes + torch.tensor([[0.0, 0.0, -5.0]], dtype=torch.float64)  # straight down −z
    R, deg = look_at(eyes, targets, torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64))
    assert not deg.any()
    assert torch.allclose(R[0], torch.eye(3, dtype=torch.float64), atol=1e-15)


def test_look_at_eye_at_target_keeps_reference_rotation():
    gen = torch.Generator().manual_seed(11)
    refs = torch.stack([random_rotation(gen) for _ in range(3)])
    eyes = torch.randn(3, 3, generator=gen, dtype=torch.float64)
    R, deg = look_at(eyes, eyes.clone(), refs[:, :, 1], ref_rotations=refs)
    assert deg.all()
    assert torch.equal(R, refs)
    # Without a reference: a valid rotation, deterministic, whose +y is the up vector.
    R1, deg1 = look_at(eyes, eyes.clone(), refs[:, :, 1])
    R2, _ = look_at(eyes, eyes.clone(), refs[:, :, 1])
    assert deg1.all() and torch.equal(R1, R2)
    assert_rotations(R1)
    assert torch.allclose(R1[:, :, 1], refs[:, :, 1], atol=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_look_at_forward_parallel_to_up(sign):
    gen = torch.Generator().manual_seed(12)
    refs = torch.stack([random_rotation(gen) for _ in range(4)])
    eyes = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    targets = eyes + sign * 2.0 * refs[:, :, 1]  # straight along the camera's ±y
    R, deg = look_at(eyes, targets, refs[:, :, 1], ref_rotations=refs)
    assert deg.all()
    assert_rotations(R)
    assert torch.allclose(-R[:, :, 2], sign * refs[:, :, 1], atol=1e-12)
    # Pitching ±90° without roll: x is kept, +y becomes ±(old +z).
    assert torch.allclose(R[:, :, 0], refs[:, :, 0], atol=1e-12)
    assert torch.allclose(R[:, :, 1], sign * refs[:, :, 2], atol=1e-12)
    # It is the limit of the non-degenerate case (continuity).
    # (a target slightly in front, −z: pitching not quite ±90° leaves +y near ±old +z)
    tilt = -1e-6 * refs[:, :, 2]
    R_near, deg_near = look_at(eyes, targets + tilt, refs[:, :, 1], ref_rotations=refs)
    assert not deg_near.any()
    assert torch.allclose(R_near, R, atol=1e-5)
    # Without references: still a valid, deterministic rotation looking at the target.
    R1, deg1 = look_at(eyes, targets, refs[:, :, 1])
    R2, _ = look_at(eyes, targets, refs[:, :, 1])
    assert deg1.all() and torch.equal(R1, R2)
    assert_rotations(R1)
    assert torch.allclose(-R1[:, :, 2], sign * refs[:, :, 1], atol=1e-12)


def test_aim_cameras():
    gen = torch.Generator().manual_seed(13)
    b = 32
    refs = torch.stack([random_rotation(gen) for _ in range(b)])
    eyes = torch.randn(b, 3, generator=gen) * 2
    c2w = torch.cat([refs.float(), eyes[:, :, None]], dim=2)
    c2w44 = torch.cat([c2w, torch.tensor([0, 0, 0, 1.0]).expand(b, 1, 4)], dim=1)
    targets = torch.randn(b, 3, generator=gen)
    before, before44, before_t = c2w.clone(), c2w44.clone(), targets.clone()
    out = aim_cameras(c2w, targets)
    out44 = aim_cameras(c2w44, targets)
    assert torch.equal(c2w, before) and torch.equal(c2w44, before44) and torch.equal(targets, before_t)
    assert out.shape == (b, 3, 4) and out.dtype == torch.float32
    assert torch.equal(out, out44)
    assert torch.equal(out[:, :, 3], eyes)
    assert_rotations(out[:, :, :3].double())
    uv, z = target_pixels(out.double(), targets.double())
    assert (z > 0).all()
    assert float((uv - PRINCIPAL).abs().max()) < 1e-3  # float32 poses
    assert ((out[:, :, 1] * c2w[:, :, 1]).sum(1) > 0).all()


# ----------------------------------------------------------------------------------------------------------
# interpolation
# ----------------------------------------------------------------------------------------------------------


def orbit_poses(gen: torch.Generator, k: int, target: torch.Tensor, dtype=torch.float32) -> torch.Tensor:
    """k cameras around the target with random (rolled, not aimed) orientations, in time order."""
    ang = torch.linspace(0, 1.5 * math.pi, k, dtype=torch.float64)
    eyes = target + torch.stack([2.5 * torch.cos(ang), 0.3 * torch.sin(3 * ang), 2.0 * torch.sin(ang)], dim=1)
    eyes = eyes + 0.1 * torch.randn(k, 3, generator=gen, dtype=torch.float64)
    aimed = aim_cameras(
        torch.cat([torch.eye(3, dtype=torch.float64).expand(k, 3, 3), eyes[:, :, None]], 2), target.expand(k, 3)
    )
    # Perturb: roll and off-centre each reference a little (real top-k views are not object-centred).
    out = []
    for i in range(k):
        a = 0.3 * torch.randn(3, generator=gen, dtype=torch.float64)
        kx = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=torch.float64)
        out.append(pose(aimed[i, :, :3] @ torch.matrix_exp(kx), eyes[i]))
    return torch.stack(out).to(dtype)


@pytest.mark.parametrize("n_interp", [1, 3, 10])
def test_interpolate_poses(n_interp):
    gen = torch.Generator().manual_seed(20)
    target = torch.tensor([0.5, -0.2, 1.0], dtype=torch.float64)
    k = 15
    refs = orbit_poses(gen, k, target)
    refs_before = refs.clone()
    target32 = target.float()
    target_before = target32.clone()
    poses, seg, t = interpolate_poses(refs, target32, n_interp)
    assert torch.equal(refs, refs_before) and torch.equal(target32, target_before)
    lam = n_interp * (k - 1)
    assert poses.shape == (lam, 3, 4) and seg.shape == (lam,) and t.shape == (lam,)
    assert poses.dtype == torch.float32 and seg.dtype == torch.long
    # t_n = n / (N_interp + 1) exactly, segment-major.
    n = torch.arange(1, n_interp + 1, dtype=torch.float64)
    assert torch.equal(t, (n / (n_interp + 1)).float().repeat(k - 1))
    assert torch.equal(seg, torch.arange(k - 1).repeat_interleave(n_interp))
    # Eyes exactly on the segment.
    ea, eb = refs[seg, :, 3].double(), refs[seg + 1, :, 3].double()
    td = t.double()[:, None]
    assert torch.allclose(poses[:, :, 3].double(), (1 - td) * ea + td * eb, atol=1e-6, rtol=0)
    assert_rotations(poses[:, :, :3].double())
    uv, z = target_pixels(poses.double(), target)
    assert (z > 0).all()
    assert float((uv - PRINCIPAL).abs().max()) < 1e-3
    # The up reference is the ORIGINAL pose a's +y: equal to look_at with it, and never flipped against it.
    up_a = refs[seg, :, 1]
    expect = look_at(poses[:, :, 3], target32.expand(lam, 3), up_a).rotations
    assert torch.allclose(poses[:, :, :3], expect, atol=1e-6)
    assert ((poses[:, :, 1] * up_a).sum(1) > 0).all()


def test_interpolation_uses_original_up_not_reaimed():
    """The authors mutate poses in place, so segment b→c would take b's re-aimed up; we take b's own +y."""
    target = torch.zeros(3, dtype=torch.float64)
    eyes = torch.tensor([[3.0, 0, 0], [0, 0, 3.0], [-3.0, 0, 0]], dtype=torch.float64)
    ident = torch.eye(3, dtype=torch.float64)
    refs = torch.stack([pose(ident, e) for e in eyes])
    roll = torch.tensor([[math.cos(0.7), -math.sin(0.7), 0], [math.sin(0.7), math.cos(0.7), 0], [0, 0, 1]])
    pitch = torch.tensor([[1, 0, 0], [0, math.cos(0.5), -math.sin(0.5)], [0, math.sin(0.5), math.cos(0.5)]])
    refs[1, :, :3] = (pitch @ roll).double()  # pose b is rolled and looks above the target
    poses, seg, _ = interpolate_poses(refs, target, 1)
    up_b = refs[1, :, 1]
    reaimed_up_b = aim_cameras(refs[1:2], target[None])[0, :, 1]
    assert float((up_b - reaimed_up_b).norm()) > 0.1  # the two candidates differ
    p = poses[seg == 1][0]
    R_orig = look_at(p[None, :, 3], target[None], up_b[None]).rotations[0]
    R_bug = look_at(p[None, :, 3], target[None], reaimed_up_b[None]).rotations[0]
    assert torch.allclose(p[:, :3], R_orig, atol=1e-12)
    assert not torch.allclose(p[:, :3], R_bug, atol=1e-3)


def test_interpolation_roll_is_stable():
    gen = torch.Generator().manual_seed(21)
    target = torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64)
    refs = orbit_poses(gen, 6, target, dtype=torch.float64)
    n_interp = 60
    poses, seg, _ = interpolate_poses(refs, target, n_interp)
    for s in range(5):
        p = poses[seg == s]
        up_a = refs[s, :, 1]
        f = -p[:, :, 2]
        y = p[:, :, 1]
        # +y never flips against up_a, and equals up_a projected ⟂ to the view direction (no roll).
        assert ((y * up_a).sum(1) > 0).all()
        proj = up_a - (f @ up_a)[:, None] * f
        proj = proj / proj.norm(dim=1, keepdim=True)
        assert torch.allclose(y, proj, atol=1e-12)
        # Smooth: consecutive +y axes turn by small, slowly varying angles.
        cos = (y[1:] * y[:-1]).sum(1).clamp(-1, 1)
        ang = torch.acos(cos)
        assert float(ang.max()) < 0.1
        if ang.numel() > 2:
            assert float((ang[1:] - ang[:-1]).abs().max()) < 0.01


def test_interpolate_poses_empty_and_identical():
    gen = torch.Generator().manual_seed(22)
    target = torch.tensor([1.0, 1.0, 1.0])
    refs = orbit_poses(gen, 4, target.double())
    for poses, seg, t in (interpolate_poses(refs[:1], target, 3), interpolate_poses(refs, target, 0)):
        assert poses.shape == (0, 3, 4) and seg.shape == (0,) and t.shape == (0,)
    # Identical references: the interpolated eyes equal that eye, aimed at the target.
    twin = refs[[1, 1]]
    poses, _, _ = interpolate_poses(twin, target, 3)
    assert torch.equal(poses[:, :, 3], refs[1, :, 3].expand(3, 3))
    assert_rotations(poses[:, :, :3].double())
    # [k, 4, 4] input gives the same poses.
    refs44 = torch.cat([refs, torch.tensor([0, 0, 0, 1.0]).expand(4, 1, 4)], dim=1)
    assert torch.equal(interpolate_poses(refs44, target, 2)[0], interpolate_poses(refs, target, 2)[0])


def test_interpolation_through_the_target_is_flagged_and_valid():
    target = torch.zeros(3, dtype=torch.float64)
    ident = torch.eye(3, dtype=torch.float64)
    refs = torch.stack([pose(ident, torch.tensor([-1.0, 0, 0])), pose(ident, torch.tensor([1.0, 0, 0]))])
    res = interpolate_poses_batched(refs[None], torch.ones(1, 2, dtype=torch.bool), target[None], 1)
    assert res.degenerate.tolist() == [True]  # the midpoint is the target
    assert torch.equal(res.poses[0, :, :3], ident)


def test_interpolate_poses_batched_matches_per_instance():
    gen = torch.Generator().manual_seed(23)
    m, k, n_interp = 5, 6, 2
    targets = torch.randn(m, 3, generator=gen, dtype=torch.float64)
    refs = torch.stack([orbit_poses(gen, k, targets[i]) for i in range(m)])
    valid = torch.ones(m, k, dtype=torch.bool)
    valid[1, [0, 3]] = False  # holes: interpolate 1→2, 2→4, 4→5
    valid[2, 1:] = False  # a single valid reference: no poses
    valid[3] = False  # none
    valid[4, 5] = False
    refs_before, valid_before = refs.clone(), valid.clone()
    res = interpolate_poses_batched(refs, valid, targets.float(), n_interp)
    assert torch.equal(refs, refs_before) and torch.equal(valid, valid_before)
    n_valid = valid.sum(1)
    assert res.poses.shape[0] == int((n_interp * (n_valid - 1).clamp(min=0)).sum())
    for i in range(m):
        sel = res.instance == i
        poses, seg, t = interpolate_poses(refs[i][valid[i]], targets[i].float(), n_interp)
        assert torch.equal(res.poses[sel], poses), i
        assert torch.equal(res.segment[sel], seg) and torch.equal(res.t[sel], t)
        cols = torch.nonzero(valid[i]).flatten()
        assert torch.equal(res.ref_index[sel], cols[seg]) if seg.numel() else True
    # The invalid references are never endpoints: instance 1 uses columns 1, 2, 4 as starts.
    assert res.ref_index[res.instance == 1].unique().tolist() == [1, 2, 4]
    assert (res.instance == 2).sum() == 0 and (res.instance == 3).sum() == 0


# ----------------------------------------------------------------------------------------------------------
# projection
# ----------------------------------------------------------------------------------------------------------


def test_project_points_conventions():
    # Camera at the origin with identity rotation looks down −z; +y up in the world is up (−v) in the image.
    c2w = torch.cat([torch.eye(3), torch.zeros(3, 1)], dim=1)[None].double()
    K = K_TEST[None]
    pts = torch.tensor([[0.0, 0.0, -2.0], [1.0, 0.0, -2.0], [0.0, 1.0, -2.0], [0.0, 0.0, 2.0]], dtype=torch.float64)
    uv, z = project_points(pts, c2w, K)
    assert uv.shape == (1, 4, 2) and z.shape == (1, 4)
    assert torch.allclose(z[0], torch.tensor([2.0, 2.0, 2.0, -2.0], dtype=torch.float64))
    assert torch.allclose(uv[0, 0], torch.tensor([160.0, 120.0], dtype=torch.float64))
    assert torch.allclose(uv[0, 1], torch.tensor([160.0 + 150.0, 120.0], dtype=torch.float64))
    assert torch.allclose(uv[0, 2], torch.tensor([160.0, 120.0 - 150.0], dtype=torch.float64))


def test_project_points_against_explicit_formula():
    gen = torch.Generator().manual_seed(30)
    c = 4
    R = torch.stack([random_rotation(gen) for _ in range(c)])
    eyes = torch.randn(c, 3, generator=gen, dtype=torch.float64)
    c2w = torch.cat([R, eyes[:, :, None]], dim=2)
    K = K_TEST.expand(c, 3, 3).clone()
    K[:, 0, 1] = 2.0  # skew
    pts = torch.randn(50, 3, generator=gen, dtype=torch.float64)
    uv, z = project_points(pts, c2w, K)
    # Per camera: world → OpenGL camera = R^T (p − eye); OpenCV = (x, −y, −z).
    for i in range(c):
        pc = (pts - eyes[i]) @ R[i]
        x, y, zz = pc[:, 0], -pc[:, 1], -pc[:, 2]
        u = K[i, 0, 0] * x / zz + K[i, 0, 1] * y / zz + K[i, 0, 2]
        v = K[i, 1, 1] * y / zz + K[i, 1, 2]
        assert torch.allclose(z[i], zz)
        assert torch.allclose(uv[i], torch.stack([u, v], 1))
    # Per-camera points [C, N, 3] agree with the shared form; 4x4 poses too.
    uv2, z2 = project_points(pts.expand(c, 50, 3), c2w, K)
    assert torch.allclose(uv2, uv) and torch.allclose(z2, z)
    c2w44 = torch.cat([c2w, torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(c, 1, 4)], dim=1)
    uv3, _ = project_points(pts, c2w44, K)
    assert torch.equal(uv3, uv)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_gpu_matches_cpu():
    pts, masks = _instances(40)
    cpu = geometric_median(pts, masks)
    gpu = geometric_median(pts.cuda(), masks.cuda())
    assert gpu.device.type == "cuda"
    assert torch.allclose(gpu.cpu(), cpu, atol=1e-9)
    gen = torch.Generator().manual_seed(41)
    refs = orbit_poses(gen, 5, cpu[0])
    a = interpolate_poses(refs, cpu[0].float(), 2)[0]
    b = interpolate_poses(refs.cuda(), cpu[0].float().cuda(), 2)[0]
    assert torch.allclose(b.cpu(), a, atol=1e-6)


def test_geometric_median_of_index_lists_equals_masks():
    from nvsmask3d.data.proposal_index import ProposalIndex

    g = torch.Generator().manual_seed(4)
    points = torch.randn((3000, 3), generator=g)
    masks = torch.rand((30, 3000), generator=g) < torch.rand((30, 1), generator=g) * 0.5
    masks[:, 0] = True  # no empty instance
    dense = geometric_median(points, masks)
    index = geometric_median(points, ProposalIndex.from_dense(masks))
    assert torch.equal(dense, index)
    small = geometric_median(points, ProposalIndex.from_dense(masks), max_chunk_bytes=1 << 16)  # many blocks
    assert torch.equal(small, dense)
