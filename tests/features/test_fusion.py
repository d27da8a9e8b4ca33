"""Weighted Feature Balancing (the paper's equation on features) and the plain-average ablation."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from nvsmask3d.features.fusion import average, fuse, fuse_prompt_features, wfb
from nvsmask3d.features.labels import classify


def _unit(*v):
    return F.normalize(torch.tensor(v, dtype=torch.float32), dim=-1)


def test_wfb_fixes_what_averaging_gets_wrong():
    """k = 2 reference views look like a chair; λ = N_interp·(k − 1) = 3 noisy interpolated views look like a table.
    Averaging lets the interpolations outvote the references; WFB (α 0.5) keeps the chair."""
    chair, table = _unit(1.0, 0.0, 0.0), _unit(0.0, 1.0, 0.0)
    text = torch.stack([chair, table])
    ref = _unit(1.0, 0.5, 0.1)
    noisy = _unit(0.2, 1.0, 0.1)
    feats = torch.stack([ref, noisy, ref, noisy, noisy])  # interleaved: membership comes from the flags only
    interp = torch.tensor([False, True, False, True, True])
    inst = torch.zeros(5, dtype=torch.long)
    class_ids = torch.tensor([3, 7])

    avg = average(feats, interp, inst, 1)
    w = wfb(feats, interp, inst, 1, alpha=0.5, n_interp=3)
    assert classify(avg.features, avg.has_features, text, class_ids).label_ids.tolist() == [7]  # wrong: table
    assert classify(w.features, w.has_features, text, class_ids).label_ids.tolist() == [3]  # right: chair
    assert w.num_reference.tolist() == [2] and w.num_interpolated.tolist() == [3]
    expected = F.normalize(2 * ref + (0.5 / 3) * 3 * noisy, dim=-1)
    assert torch.allclose(w.features[0], expected, atol=1e-6)


def _loop_wfb(feats, interp, inst, m, alpha, n_interp):
    out = torch.full((m, feats.shape[1]), float("nan"), dtype=torch.float64)
    has = torch.zeros(m, dtype=torch.bool)
    for j in range(m):
        acc = torch.zeros(feats.shape[1], dtype=torch.float64)
        any_view = False
        for p in range(feats.shape[0]):
            if int(inst[p]) != j:
                continue
            if bool(interp[p]):
                if n_interp > 0:
                    acc += (alpha / n_interp) * feats[p].double()
                    any_view = True
            else:
                acc += feats[p].double()
                any_view = True
        if any_view and acc.norm() > 0:
            out[j] = acc / acc.norm()
            has[j] = True
    return out, has


@pytest.mark.parametrize("alpha,n_interp", [(0.5, 1), (0.5, 4), (1.0, 2), (0.3, 0)])
def test_wfb_matches_explicit_loop(alpha, n_interp):
    gen = torch.Generator().manual_seed(0)
    p, m, d = 80, 9, 16
    feats = F.normalize(torch.randn(p, d, generator=gen), dim=-1)
    interp = torch.rand(p, generator=gen) < 0.6
    inst = torch.randint(0, m - 2, (p,), generator=gen)  # the last two instances get no view
    inst[inst == 3] = 4  # and 3 neither
    inst[:5] = 5
    interp[:5] = True  # instance 5: only interpolated views (no feature when n_interp = 0)
    inst[(~interp) & (inst == 5)] = 0
    fused = wfb(feats, interp, inst, m, alpha=alpha, n_interp=n_interp)
    expected, has = _loop_wfb(feats, interp, inst, m, alpha, n_interp)
    assert fused.has_features.tolist() == has.tolist()
    assert torch.allclose(fused.features[has].double(), expected[has], atol=1e-6)
    assert torch.isnan(fused.features[~has]).all()
    assert fused.num_reference.tolist() == [int(((inst == j) & ~interp).sum()) for j in range(m)]
    assert fused.num_interpolated.tolist() == [int(((inst == j) & interp).sum()) for j in range(m)]
    assert not fused.has_features[[3, 7, 8]].any()
    assert bool(fused.has_features[5]) == (n_interp > 0)


def test_average_is_the_plain_mean():
    gen = torch.Generator().manual_seed(1)
    feats = F.normalize(torch.randn(30, 8, generator=gen), dim=-1)
    interp = torch.rand(30, generator=gen) < 0.5
    inst = torch.randint(0, 4, (30,), generator=gen)
    avg = average(feats, interp, inst, 4)
    for j in range(4):
        mean = feats[inst == j].mean(0)
        assert torch.allclose(avg.features[j], mean / mean.norm(), atol=1e-6)
    # WFB with α / N_interp = 1 is the plain average
    assert torch.allclose(wfb(feats, interp, inst, 4, alpha=1.0, n_interp=1).features, avg.features, atol=1e-6)
    assert torch.allclose(fuse(feats, interp, inst, 4, method="average").features, avg.features)
    with pytest.raises(ValueError):
        fuse(feats, interp, inst, 4, method="max")  # type: ignore[arg-type]


def test_order_invariance():
    gen = torch.Generator().manual_seed(2)
    p, m = 64, 6
    feats = F.normalize(torch.randn(p, 12, generator=gen), dim=-1)
    interp = torch.rand(p, generator=gen) < 0.5
    inst = torch.randint(0, m, (p,), generator=gen)
    view = torch.randint(0, 5, (p,), generator=gen)
    perm = torch.randperm(p, generator=gen)
    for kw in ({}, {"view": view}):
        a = wfb(feats, interp, inst, m, alpha=0.5, n_interp=2, **kw)
        b = wfb(feats[perm], interp[perm], inst[perm], m, alpha=0.5, n_interp=2,
                **({k: v[perm] for k, v in kw.items()}))
        assert torch.allclose(a.features, b.features, atol=1e-6, equal_nan=True)
        assert torch.equal(a.num_reference, b.num_reference) and torch.equal(a.num_interpolated, b.num_interpolated)


def test_instance_without_views_is_flagged_not_zero():
    feats = torch.stack([_unit(1.0, 0.0), _unit(0.0, 1.0)])
    fused = wfb(feats, torch.tensor([False, True]), torch.tensor([0, 2]), 4, alpha=0.5, n_interp=1)
    assert fused.has_features.tolist() == [True, False, True, False]
    assert torch.isnan(fused.features[[1, 3]]).all()
    assert fused.num_without_features == 2
    # no interpolated term when N_interp = 0: instance 2 (interpolated only) has no feature then
    fused0 = wfb(feats, torch.tensor([False, True]), torch.tensor([0, 2]), 4, alpha=0.5, n_interp=0)
    assert fused0.has_features.tolist() == [True, False, False, False]
    assert fused0.num_interpolated.tolist() == [0, 0, 1, 0]
    # zero rows in, no images at all
    empty = wfb(torch.zeros(0, 2), torch.zeros(0, dtype=torch.bool), torch.zeros(0, dtype=torch.long), 3)
    assert empty.features.shape == (3, 2) and not empty.has_features.any()


def test_levels_of_one_view_count_once():
    """Three crop levels of one reference view weigh as one view: their normalised mean enters the sum once."""
    gen = torch.Generator().manual_seed(3)
    levels = F.normalize(torch.randn(3, 6, generator=gen), dim=-1)
    other_ref = F.normalize(torch.randn(1, 6, generator=gen), dim=-1)
    interp_f = F.normalize(torch.randn(2, 6, generator=gen), dim=-1)
    feats = torch.cat([levels, other_ref, interp_f])
    interp = torch.tensor([False, False, False, False, True, True])
    inst = torch.zeros(6, dtype=torch.long)
    view = torch.tensor([4, 4, 4, 9, 4, 5])  # interpolated camera 4 is another view than reference camera 4
    fused = wfb(feats, interp, inst, 1, alpha=0.5, n_interp=2, view=view)
    v0 = F.normalize(levels.sum(0), dim=-1)
    expected = F.normalize(v0 + other_ref[0] + 0.25 * interp_f.sum(0), dim=-1)
    assert torch.allclose(fused.features[0], expected, atol=1e-6)
    assert fused.num_reference.tolist() == [2] and fused.num_interpolated.tolist() == [2]


def test_fuse_prompt_features_uses_the_batch_flags():
    from nvsmask3d.nvs.prompts import PromptBatch

    gen = torch.Generator().manual_seed(4)
    p = 7
    batch = PromptBatch(
        images=torch.rand(p, 3, 4, 4, generator=gen),
        is_interpolated=torch.tensor([False, True, False, False, True, True, False]),
        instance=torch.tensor([1, 1, 0, 0, 0, 1, 1]),
        camera=torch.tensor([0, 0, 2, 2, 1, 3, 5]),
        level=torch.tensor([0, 0, 0, 1, 0, 0, 0]),
        kind=torch.zeros(p, dtype=torch.long),
        dropped_instance=torch.zeros(0, dtype=torch.long),
        dropped_camera=torch.zeros(0, dtype=torch.long),
        dropped_is_interpolated=torch.zeros(0, dtype=torch.bool),
    )
    feats = F.normalize(torch.randn(p, 5, generator=gen), dim=-1)
    fused = fuse_prompt_features(feats, batch, 3, alpha=0.5, n_interp=1)
    ref0 = F.normalize(feats[2] + feats[3], dim=-1)  # two levels of camera 2
    assert torch.allclose(fused.features[0], F.normalize(ref0 + 0.5 * feats[4], dim=-1), atol=1e-6)
    assert torch.allclose(fused.features[1], F.normalize(feats[0] + feats[6] + 0.5 * (feats[1] + feats[5]), dim=-1), atol=1e-6)
    assert fused.has_features.tolist() == [True, True, False]
    assert fused.num_reference.tolist() == [1, 2, 0] and fused.num_interpolated.tolist() == [1, 2, 0]


def test_argument_checks():
    f = torch.zeros(2, 3)
    with pytest.raises(ValueError):
        wfb(f, torch.tensor([False, True]), torch.tensor([0, 5]), 2)
    with pytest.raises(ValueError):
        wfb(f, torch.tensor([False, True]), torch.tensor([0, 1]), 2, alpha=-1.0)
    with pytest.raises(ValueError):
        wfb(f, torch.tensor([False]), torch.tensor([0, 1]), 2)


def test_average_is_the_mean_of_every_crop_as_openmask3d():
    """OpenMask3D's fusion: the mean of the k × 3 level crops' unit features, each crop once, even where view ids
    group the levels (WFB's grouping would average the levels of a view first)."""
    gen = torch.Generator().manual_seed(11)
    feats = F.normalize(torch.randn(7, 5, generator=gen), dim=-1)
    interp = torch.tensor([False] * 6 + [True])
    inst = torch.zeros(7, dtype=torch.long)
    view = torch.tensor([2, 2, 2, 8, 8, 8, 0])  # two reference views of 3 levels, one interpolated view
    fused = average(feats, interp, inst, 1, view=view)
    assert torch.allclose(fused.features[0], F.normalize(feats.mean(0), dim=-1), atol=1e-6)
    assert fused.num_reference.tolist() == [2] and fused.num_interpolated.tolist() == [1]
    grouped = F.normalize(F.normalize(feats[:3].sum(0), dim=-1) + F.normalize(feats[3:6].sum(0), dim=-1)
                          + feats[6], dim=-1)
    assert not torch.allclose(fused.features[0], grouped, atol=1e-4)  # the grouped mean is another feature


def test_last_k_reference_keeps_only_the_last_k_reference_crops():
    """The authors' SAM path: of each proposal's reference crops (batch order), only the last k count as
    reference views; interpolated images never do."""
    from nvsmask3d.features.fusion import last_k_reference

    interp = torch.tensor([False, False, True, False, False, False, False, False, False])
    inst = torch.tensor([0, 0, 0, 0, 0, 0, 1, 1, 0])
    # proposal 0: reference crops at 0, 1, 3, 4, 5, 8 → the last 2 are 5 and 8; proposal 1: 6, 7 (both)
    assert last_k_reference(interp, inst, 2).tolist() == [False, False, False, False, False, True, True, True, True]
    assert not last_k_reference(interp, inst, 0).any()
    assert last_k_reference(interp, inst, 9).tolist() == (~interp).tolist()


def test_wfb_with_last_k_reference_weighs_the_other_crops_as_interpolated():
    """k = 2 views of 3 levels (6 crops) and 2 interpolated views, α 0.5, N_interp 2: the last 2 crops weigh 1,
    the first 4 crops and both interpolated views α / N_interp = 0.25, every image a term of its own."""
    from nvsmask3d.features.fusion import last_k_reference

    gen = torch.Generator().manual_seed(12)
    feats = F.normalize(torch.randn(8, 4, generator=gen), dim=-1)
    interp = torch.tensor([False] * 6 + [True, True])
    inst = torch.zeros(8, dtype=torch.long)
    view = torch.tensor([3, 3, 3, 5, 5, 5, 0, 1])
    ref = last_k_reference(interp, inst, 2)
    assert ref.tolist() == [False, False, False, False, True, True, False, False]
    fused = fuse(feats, interp, inst, 1, alpha=0.5, n_interp=2, view=view, reference=ref)
    expected = F.normalize(feats[4] + feats[5] + 0.25 * (feats[:4].sum(0) + feats[6:].sum(0)), dim=-1)
    assert torch.allclose(fused.features[0], expected, atol=1e-6)
    assert fused.num_reference.tolist() == [2] and fused.num_interpolated.tolist() == [2]
