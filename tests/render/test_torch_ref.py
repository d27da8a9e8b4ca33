"""The torch rasterizer against a brute-force, per-pixel, front-to-back compositor (float64, CPU).

The reference below projects with gsplat's own pure-torch helpers (``gsplat.cuda._torch_impl``), then walks the
Gaussians in depth order for all pixels at once, exactly like gsplat 1.4.0's CUDA kernel walks them per pixel:
tile rule, sigma/alpha tests, alpha clamp, stop before transmittance <= 1e-4, background, ED normalisation.
"""

from __future__ import annotations

import math

import pytest
import torch

from nvsmask3d.render import get_rasterizer, rasterization_torch
from nvsmask3d.render.projection import project_gaussians

_torch_impl = pytest.importorskip("gsplat.cuda._torch_impl")

W, H = 40, 30


def reference_render(
    means,
    quats,
    scales,
    opacities,
    colors,
    viewmats,
    Ks,
    width,
    height,
    sh_degree=None,
    backgrounds=None,
    render_mode="RGB",
    tile_size=16,
    near_plane=0.01,
    far_plane=1e10,
    eps2d=0.3,
    rasterize_mode="classic",
):
    """Brute-force gsplat semantics; differentiable through autograd. Returns colors [C,H,W,D], alphas [C,H,W,1]."""
    C = viewmats.shape[0]
    covars, _ = _torch_impl._quat_scale_to_covar_preci(quats, scales, compute_preci=False)
    radii, means2d, depths, conics, comp = _torch_impl._fully_fused_projection(
        means, covars, viewmats, Ks, width, height, eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
        calc_compensations=rasterize_mode == "antialiased",
    )
    opac = opacities[None].expand(C, -1) if comp is None else opacities[None] * comp  # [C, N]
    if sh_degree is None:
        cols = colors if colors.dim() == 3 else colors.expand(C, -1, -1)
    else:
        campos = torch.inverse(viewmats)[:, :3, 3]
        dirs = means[None] - campos[:, None]
        coeffs = colors if colors.dim() == 4 else colors.expand(C, -1, -1, -1)
        cols = torch.clamp_min(_torch_impl._spherical_harmonics(sh_degree, dirs, coeffs) + 0.5, 0.0)
    bgs = backgrounds
    if render_mode in ("RGB+D", "RGB+ED"):
        cols = torch.cat([cols, depths[..., None]], -1)
        bgs = None if bgs is None else torch.cat([bgs, bgs.new_zeros(C, 1)], -1)
    elif render_mode in ("D", "ED"):
        cols = depths[..., None]
        bgs = None if bgs is None else bgs.new_zeros(C, 1)

    ys, xs = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    px = xs.reshape(-1).to(means.dtype) + 0.5
    py = ys.reshape(-1).to(means.dtype) + 0.5
    tile_x = xs.reshape(-1) // tile_size
    tile_y = ys.reshape(-1) // tile_size
    tw, th = math.ceil(width / tile_size), math.ceil(height / tile_size)
    out_c, out_a = [], []
    for c in range(C):
        T = torch.ones(px.shape[0], dtype=means.dtype)
        acc = torch.zeros(px.shape[0], cols.shape[-1], dtype=means.dtype)
        done = torch.zeros(px.shape[0], dtype=torch.bool)
        order = torch.argsort(depths[c].detach(), stable=True)
        for g in order.tolist():
            r = float(radii[c, g])
            if r <= 0:
                continue
            mx, my = means2d[c, g, 0], means2d[c, g, 1]
            # isect_tiles: tile_min inclusive, tile_max exclusive, clamped to the tile grid
            fx, fy, fr = float(mx.detach()) / tile_size, float(my.detach()) / tile_size, r / tile_size
            x0 = min(max(0, math.floor(fx - fr)), tw)
            x1 = min(max(0, math.ceil(fx + fr)), tw)
            y0 = min(max(0, math.floor(fy - fr)), th)
            y1 = min(max(0, math.ceil(fy + fr)), th)
            in_tiles = (tile_x >= x0) & (tile_x < x1) & (tile_y >= y0) & (tile_y < y1)
            dx, dy = mx - px, my - py
            a, b, cc = conics[c, g]
            sigma = 0.5 * (a * dx * dx + cc * dy * dy) + b * dx * dy
            alpha = torch.clamp(opac[c, g] * torch.exp(-sigma), max=0.999)
            ok = in_tiles & (sigma >= 0) & (alpha >= 1.0 / 255.0) & ~done
            next_T = T * (1 - alpha)
            stop = ok & (next_T <= 1e-4)
            done = done | stop
            take = ok & ~stop
            acc = acc + torch.where(take[:, None], (alpha * T)[:, None] * cols[c, g][None, :], 0.0)
            T = torch.where(take, next_T, T)
        if bgs is not None:
            acc = acc + T[:, None] * bgs[c][None, :]
        out_c.append(acc.reshape(height, width, -1))
        out_a.append((1 - T).reshape(height, width, 1))
    colors_out = torch.stack(out_c)
    alphas_out = torch.stack(out_a)
    if render_mode in ("ED", "RGB+ED"):
        colors_out = torch.cat(
            [colors_out[..., :-1], colors_out[..., -1:] / alphas_out.clamp(min=1e-10)], dim=-1
        )
    return colors_out, alphas_out


def random_scene(seed, n=60, n_cams=2, sh_degree=None, dtype=torch.float64, width=W, height=H, d=3):
    """Gaussians in front of a few slightly rotated cameras; some behind, some off-screen, some opaque."""
    g = torch.Generator().manual_seed(seed)

    def rnd(*shape):
        return torch.rand(*shape, generator=g, dtype=dtype)

    z = 0.5 + 4.0 * rnd(n)
    z[: max(1, n // 15)] *= -1.0  # behind the camera
    means = torch.stack([(rnd(n) - 0.5) * 1.6 * z, (rnd(n) - 0.5) * 1.3 * z, z], -1)
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = 0.02 + 0.25 * rnd(n, 3) ** 2
    opacities = 0.02 + 0.98 * rnd(n)
    opacities[: n // 6] = 0.9995  # alpha clamp at 0.999 and fast saturation
    if sh_degree is None:
        colors = rnd(n, d)
    else:
        colors = 0.5 * torch.randn(n, (sh_degree + 1) ** 2, 3, generator=g, dtype=dtype)
    viewmats, Ks = [], []
    for c in range(n_cams):
        ang = 0.15 * (rnd(3) - 0.5)
        K = torch.tensor([[0.0, -ang[2], ang[1]], [ang[2], 0.0, -ang[0]], [-ang[1], ang[0], 0.0]], dtype=dtype)
        R = torch.linalg.matrix_exp(K)
        vm = torch.eye(4, dtype=dtype)
        vm[:3, :3] = R
        vm[:3, 3] = 0.2 * (rnd(3) - 0.5)
        viewmats.append(vm)
        f = 30.0 + 10.0 * float(rnd(1))
        Ks.append(torch.tensor([[f, 0, width / 2 + 1.3 * c], [0, f * 1.1, height / 2 - 0.7], [0, 0, 1]], dtype=dtype))
    return dict(
        means=means,
        quats=quats,
        scales=scales,
        opacities=opacities,
        colors=colors,
        viewmats=torch.stack(viewmats),
        Ks=torch.stack(Ks),
    )


@pytest.mark.parametrize(
    "seed,sh_degree,render_mode,use_bg,n_cams",
    [
        (0, None, "RGB", False, 1),
        (1, None, "RGB", True, 2),
        (2, 0, "RGB+D", True, 3),
        (3, 3, "RGB+ED", True, 2),
        (4, 3, "D", False, 1),
        (5, 1, "ED", True, 2),
        (6, 2, "RGB", True, 1),
    ],
)
def test_matches_bruteforce(seed, sh_degree, render_mode, use_bg, n_cams):
    scene = random_scene(seed, n=30 + 10 * seed, n_cams=n_cams, sh_degree=sh_degree)
    bg = torch.rand(n_cams, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) if use_bg else None
    kw = dict(width=W, height=H, sh_degree=sh_degree, backgrounds=bg, render_mode=render_mode)
    ref_c, ref_a = reference_render(**scene, **kw)
    ours_c, ours_a, meta = rasterization_torch(**scene, **kw)
    assert ours_c.shape == ref_c.shape and ours_a.shape == ref_a.shape == (n_cams, H, W, 1)
    assert (ours_c - ref_c).abs().max() <= 1e-5
    assert (ours_a - ref_a).abs().max() <= 1e-5
    assert ref_a.max() > 0.5  # the scene is not trivially empty
    assert meta["means2d"].shape == (n_cams, scene["means"].shape[0], 2)
    assert meta["radii"].shape == meta["depths"].shape == (n_cams, scene["means"].shape[0])
    assert (meta["width"], meta["height"], meta["n_cameras"], meta["tile_size"]) == (W, H, n_cams, 16)


@pytest.mark.parametrize("sh_degree", [None, 2])
def test_per_camera_colors_and_antialiased(sh_degree):
    scene = random_scene(81, n=60, n_cams=2, sh_degree=sh_degree)
    g = torch.Generator().manual_seed(3)
    other = torch.rand(scene["colors"].shape, generator=g, dtype=torch.float64)
    scene["colors"] = torch.stack([scene["colors"], other])  # [C, N, ...] per-camera colours
    outs = {}
    for mode in ("classic", "antialiased"):
        kw = dict(width=W, height=H, sh_degree=sh_degree, render_mode="RGB+D", rasterize_mode=mode)
        ref_c, ref_a = reference_render(**scene, **kw)
        ours_c, ours_a, _ = rasterization_torch(**scene, **kw)
        assert (ours_c - ref_c).abs().max() <= 1e-5 and (ours_a - ref_a).abs().max() <= 1e-5
        outs[mode] = ours_a
    assert (outs["antialiased"] < outs["classic"] - 1e-3).any()  # the compensation lowers opacity


def test_projection_matches_gsplat_torch_impl():
    scene = random_scene(11, n=80, n_cams=3)
    covars, _ = _torch_impl._quat_scale_to_covar_preci(scene["quats"], scene["scales"], compute_preci=False)
    radii, means2d, depths, conics, _ = _torch_impl._fully_fused_projection(
        scene["means"], covars, scene["viewmats"], scene["Ks"], W, H
    )
    p = project_gaussians(scene["means"], scene["quats"], scene["scales"], scene["viewmats"], scene["Ks"], W, H)
    assert torch.equal(p.radii, radii)
    v = radii > 0
    assert v.sum() > 20 and (~v).sum() > 5
    torch.testing.assert_close(p.means2d[v], means2d[v])
    torch.testing.assert_close(p.depths[v], depths[v])
    torch.testing.assert_close(p.conics[v], conics[v])


def test_culling_near_far_and_radius_clip():
    scene = random_scene(91, n=80, n_cams=1)
    z = (torch.einsum("ij,nj->ni", scene["viewmats"][0, :3, :3], scene["means"]) + scene["viewmats"][0, :3, 3])[:, 2]
    _, _, base = rasterization_torch(**scene, width=W, height=H)
    _, _, cut = rasterization_torch(**scene, width=W, height=H, near_plane=1.5, far_plane=3.5, radius_clip=3.0)
    r0, r1 = base["radii"][0], cut["radii"][0]
    expect = (r0 > 3) & (z >= 1.5) & (z <= 3.5)
    assert torch.equal(r1 > 0, expect) and expect.sum() > 5 and (r0 > 0).sum() > expect.sum() + 5
    ref_c, ref_a = reference_render(**{**scene, "opacities": torch.where(r1 > 0, scene["opacities"], 0.0)},
                                    width=W, height=H)
    out_c, out_a, _ = rasterization_torch(**scene, width=W, height=H, near_plane=1.5, far_plane=3.5, radius_clip=3.0)
    assert (out_c - ref_c).abs().max() <= 1e-5


def test_tile_rule_reaches_beyond_three_sigma():
    """An opaque Gaussian lights pixels outside its 3-sigma radius but inside a touched tile, and none beyond."""
    dtype = torch.float64
    means = torch.tensor([[0.0, 0.0, 2.0]], dtype=dtype)
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=dtype)
    scales = torch.full((1, 3), 0.1, dtype=dtype)
    opac = torch.tensor([0.99], dtype=dtype)
    colors = torch.ones(1, 3, dtype=dtype)
    viewmats = torch.eye(4, dtype=dtype)[None]
    # Centre at pixel (10.3, 8.0) of a 64x32 image; sigma_2d ~ 2.5 px.
    K = torch.tensor([[[50.0, 0, 10.3], [0, 50.0, 8.0], [0, 0, 1]]], dtype=dtype)
    out, alpha, meta = rasterization_torch(means, quats, scales, opac, colors, viewmats, K, 64, 32)
    ref, ref_a = reference_render(means, quats, scales, opac, colors, viewmats, K, 64, 32)
    assert (out - ref).abs().max() <= 1e-12
    r = int(meta["radii"][0, 0])
    ys, xs = torch.meshgrid(torch.arange(32), torch.arange(64), indexing="ij")
    dist = torch.maximum((xs + 0.5 - 10.3).abs(), (ys + 0.5 - 8.0).abs())
    lit = alpha[0, ..., 0] > 0
    assert (lit & (dist > r)).any(), "no pixel outside the radius box was lit"
    # the radius box touches tiles x in [0, 2), y in [0, 2) only: nothing at x >= 32
    assert not lit[:, 32:].any()


def test_chunked_equals_unchunked():
    scene = random_scene(21, n=80, n_cams=2, sh_degree=2)
    kw = dict(width=W, height=H, sh_degree=2, render_mode="RGB+ED")
    full_c, full_a, meta_full = rasterization_torch(**scene, **kw)
    tiny_c, tiny_a, meta_tiny = rasterization_torch(**scene, **kw, max_pairs_per_chunk=1024)
    # one depth slab per camera by default; dozens (and compositing chunks of 128 entries) with the tiny budget
    assert meta_full["n_slabs"] == 2 and meta_tiny["n_slabs"] >= 20
    assert meta_tiny["n_contributing_entries"] == meta_full["n_contributing_entries"] > 10 * 1024 // 8
    assert torch.allclose(full_c, tiny_c, atol=1e-12, rtol=0)
    assert torch.allclose(full_a, tiny_a, atol=1e-12, rtol=0)
    # other cell widths (16 = one tile row, 4) give the same image
    for cw in (16, 4):
        other_c, other_a, meta = rasterization_torch(**scene, **kw, cell_width=cw)
        assert meta["cell_width"] == cw
        assert torch.allclose(full_c, other_c, atol=1e-12, rtol=0)
        assert torch.allclose(full_a, other_a, atol=1e-12, rtol=0)


def test_empty_scene_gives_background():
    scene = random_scene(31, n=20, n_cams=2)
    scene["means"][:, 2] = -scene["means"][:, 2].abs() - 0.1  # all behind the cameras
    bg = torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], dtype=torch.float64)
    scene["means"].requires_grad_(True)
    out, alpha, meta = rasterization_torch(**scene, width=W, height=H, backgrounds=bg)
    assert (meta["radii"] == 0).all()
    assert torch.equal(out, bg[:, None, None, :].expand(2, H, W, 3))
    assert (alpha == 0).all()
    out.sum().backward()  # still differentiable, with zero gradient
    assert (scene["means"].grad == 0).all()


def test_stop_rule_with_many_opaque_gaussians():
    """A stack of 40 opaque layers: every pixel stops after a few, before transmittance reaches 1e-4."""
    dtype = torch.float64
    n = 40
    means = torch.zeros(n, 3, dtype=dtype)
    means[:, 2] = torch.linspace(1.0, 3.0, n, dtype=dtype)
    quats = torch.tensor([[1.0, 0, 0, 0]], dtype=dtype).repeat(n, 1)
    scales = torch.tensor([[5.0, 5.0, 0.01]], dtype=dtype).repeat(n, 1)
    opac = torch.full((n,), 0.8, dtype=dtype)
    colors = torch.rand(n, 3, generator=torch.Generator().manual_seed(0), dtype=dtype)
    viewmats = torch.eye(4, dtype=dtype)[None]
    K = torch.tensor([[[20.0, 0, 16.0], [0, 20.0, 12.0], [0, 0, 1]]], dtype=dtype)
    bg = torch.tensor([[1.0, 1.0, 1.0]], dtype=dtype)
    out, alpha, _ = rasterization_torch(means, quats, scales, opac, colors, viewmats, K, 32, 24, backgrounds=bg)
    ref, ref_a = reference_render(means, quats, scales, opac, colors, viewmats, K, 32, 24, backgrounds=bg)
    assert (out - ref).abs().max() <= 1e-12
    # one depth slab per layer: the stop carries over from slab to slab, and later layers are skipped
    out_s, alpha_s, meta = rasterization_torch(
        means, quats, scales, opac, colors, viewmats, K, 32, 24, backgrounds=bg, max_pairs_per_chunk=32 * 24
    )
    assert meta["n_slabs"] >= 6
    assert (out_s - ref).abs().max() <= 1e-12 and (alpha_s - ref_a).abs().max() <= 1e-12
    assert meta["n_evaluated_pairs"] < 0.5 * n * 32 * 24
    # Centre pixel: alpha ~ 0.8 each, T after k layers 0.2^k; 0.2^5 = 3.2e-4 > 1e-4 >= 0.2^6: 5 layers composite.
    T = 1 - alpha[0, 12, 16, 0]
    assert 1e-4 < T < 1e-3
    expected = sum(0.8 * 0.2**k * colors[k] for k in range(5)) + 0.2**5 * bg[0]
    torch.testing.assert_close(out[0, 12, 16], expected, atol=1e-3, rtol=0)


@pytest.mark.parametrize("sh_degree,render_mode", [(None, "RGB+D"), (3, "RGB+ED"), (1, "RGB")])
def test_gradients_match_bruteforce(sh_degree, render_mode):
    scene = random_scene(41 + (sh_degree or 0), n=40, n_cams=2, sh_degree=sh_degree)
    bg = torch.tensor([[0.3, 0.1, 0.7], [0.2, 0.9, 0.4]], dtype=torch.float64)
    names = ["means", "quats", "scales", "opacities", "colors"]
    kw = dict(width=W, height=H, sh_degree=sh_degree, backgrounds=bg, render_mode=render_mode)
    g = torch.Generator().manual_seed(5)
    grads = []
    for fn in (reference_render, rasterization_torch):
        params = {k: v.clone().requires_grad_(k in names) for k, v in scene.items()}
        out_c, out_a = fn(**params, **kw)[:2]
        g = torch.Generator().manual_seed(5)
        wc = torch.randn(out_c.shape, generator=g, dtype=torch.float64)
        wa = torch.randn(out_a.shape, generator=g, dtype=torch.float64)
        ((out_c * wc).sum() + (out_a * wa).sum()).backward()
        grads.append({k: params[k].grad for k in names})
    for k in names:
        ref, ours = grads[0][k], grads[1][k]
        assert ref.abs().max() > 0, k
        err = (ours - ref).norm() / ref.norm()
        assert err <= 1e-9, (k, float(err))


def test_gradcheck_tiny_scene():
    scene = random_scene(52, n=8, n_cams=1, sh_degree=1, width=10, height=8)
    bg = torch.tensor([[0.3, 0.1, 0.7]], dtype=torch.float64)
    names = ["means", "quats", "scales", "opacities", "colors"]
    fixed = {k: v for k, v in scene.items() if k not in names}

    def f(means, quats, scales, opacities, colors):
        c, a, _ = rasterization_torch(
            means, quats, scales, opacities, colors, **fixed, width=10, height=8, sh_degree=1,
            backgrounds=bg, render_mode="RGB+D",
        )
        return c, a

    inputs = tuple(scene[k].clone().requires_grad_(True) for k in names)
    alpha = f(*inputs)[1]
    assert alpha.max() > 0.3 and (alpha > 0).sum() > 20
    # Every gradient element is compared with the brute force's autograd above; here finite differences check
    # the hand-written backward along random directions (fast mode: two renders per direction, not per input).
    for seed in range(3):
        torch.manual_seed(seed)
        assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


def test_absgrad_and_means2d_grad():
    scene = random_scene(61, n=50, n_cams=1)
    params = {k: v.clone().requires_grad_(k == "means") for k, v in scene.items()}
    out, alpha, meta = rasterization_torch(**params, width=W, height=H, absgrad=True)
    meta["means2d"].retain_grad()
    out.sum().backward()
    g, ag = meta["means2d"].grad, meta["means2d"].absgrad
    assert ag.shape == g.shape == (1, 50, 2)
    assert (ag >= g.abs() - 1e-12).all() and ag.max() > 0
    assert (g[meta["radii"] == 0] == 0).all()


def test_float32_close_to_float64():
    scene = random_scene(71, n=80, n_cams=2, sh_degree=3)
    c64, a64, _ = rasterization_torch(**scene, width=W, height=H, sh_degree=3)
    s32 = {k: v.float() for k, v in scene.items()}
    c32, a32, _ = rasterization_torch(**s32, width=W, height=H, sh_degree=3)
    assert c32.dtype == torch.float32
    assert (c32.double() - c64).abs().max() < 1e-3
    assert (a32.double() - a64).abs().max() < 1e-3


def test_get_rasterizer():
    assert get_rasterizer("torch") is rasterization_torch
    if torch.cuda.is_available():
        import gsplat

        assert get_rasterizer("auto") is gsplat.rasterization
    else:
        assert get_rasterizer("auto") is rasterization_torch
        with pytest.raises(RuntimeError, match="CUDA"):
            get_rasterizer("gsplat")
    with pytest.raises(ValueError):
        get_rasterizer("vulkan")  # type: ignore[arg-type]


def test_depth_only_mode_is_the_depth_channel():
    """'ED' (the occlusion renders) equals the depth channel and alpha of 'RGB+ED', bit for bit."""
    from nvsmask3d.render.torch_ref import rasterization_torch
    from nvsmask3d.testing.synthetic_scenes import random_cloud_scene

    for seed in range(3):
        scene = random_cloud_scene(5000, 96, 64, n_cams=3, seed=seed)
        both, alpha_both, _ = rasterization_torch(**scene, width=96, height=64, sh_degree=3, render_mode="RGB+ED")
        depth, alpha, _ = rasterization_torch(**scene, width=96, height=64, sh_degree=3, render_mode="ED")
        assert depth.shape == (3, 64, 96, 1)
        assert torch.equal(both[..., -1:], depth) and torch.equal(alpha_both, alpha)


def test_world_to_camera_is_splatfactos_viewmat():
    """The model's eager world-to-camera equals splatfacto's compiled ``get_viewmat`` bit for bit."""
    from nerfstudio.models.splatfacto import get_viewmat

    from nvsmask3d.render.projection import world_to_camera

    g = torch.Generator().manual_seed(0)
    for dtype in (torch.float32, torch.float64):
        c2w = torch.randn(7, 3, 4, generator=g, dtype=dtype)
        assert torch.equal(world_to_camera(c2w), get_viewmat(c2w))
    # a rigid pose: the result is its inverse in OpenCV axes
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    c2w = torch.cat([q * torch.linalg.det(q), torch.randn(3, 1, generator=g, dtype=torch.float64)], 1)[None]
    full = torch.eye(4, dtype=torch.float64)
    full[:3] = c2w[0]
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    assert torch.allclose(world_to_camera(c2w)[0], torch.linalg.inv(full @ flip), atol=1e-12)
