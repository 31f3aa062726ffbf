"""MaskCut on planted patch features: the Fiedler vector, side rules, seed component, iteration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import linalg

from onboard.perception import maskcut as mc


def planted(grid=(12, 16), boxes=(((2, 3), (5, 7)), ((7, 10), (10, 14))), dim=32, noise=0.1, seed=0):
    """Features on a grid: background direction everywhere, one direction per box (r0, c0)-(r1, c1) exclusive."""
    rng = np.random.default_rng(seed)
    rows, cols = grid
    dirs = np.linalg.qr(rng.normal(size=(dim, len(boxes) + 1)))[0].T  # orthonormal: cosine 0 between regions
    f = np.tile(dirs[0], (rows, cols, 1))
    truth = []
    for k, ((r0, c0), (r1, c1)) in enumerate(boxes):
        f[r0:r1, c0:c1] = dirs[k + 1]
        m = np.zeros(grid, bool)
        m[r0:r1, c0:c1] = True
        truth.append(m)
    f = f + noise * rng.normal(size=f.shape)
    return f.reshape(rows * cols, dim), truth


@pytest.mark.parametrize("n", [120, 400])  # dense path and ARPACK path
def test_fiedler_vector_solves_the_generalised_problem(n):
    rng = np.random.default_rng(1)
    f = mc.l2_normalise(rng.normal(size=(n, 16)) + np.repeat(rng.normal(size=(3, 16)), n // 3 + 1, 0)[:n])
    a = mc.binary_affinity((f @ f.T).astype(np.float32), 0.15, 1e-5)
    y, lam = mc.fiedler_vector(a)
    a64 = a.astype(np.float64)
    d = np.diag(a64.sum(1))
    _, vecs = linalg.eigh(d - a64, d, subset_by_index=[1, 1])  # MaskCut's dense generalised solve
    corr = abs(np.corrcoef(y, vecs[:, 0])[0, 1])
    assert corr > 0.999
    assert 0.0 < lam <= 1.0 + 1e-5


def test_finds_planted_objects_on_a_non_square_grid():
    f, truth = planted()
    cuts = mc.maskcut(f, (12, 16), mc.MaskCutParams(max_objects=2))
    assert len(cuts) == 2
    found = {tuple(map(tuple, np.argwhere(c.mask))) for c in cuts}
    assert found == {tuple(map(tuple, np.argwhere(t))) for t in truth}
    for c in cuts:
        assert c.mask[c.seed] and c.fiedler[c.mask].min() > 0


def test_seed_component_only_and_the_twin_on_the_next_cut():
    # two separated boxes with the SAME features: one cut takes both sides' patches, the seed keeps one
    rng = np.random.default_rng(2)
    rows, cols, dim = 10, 14, 16
    bg, obj = np.linalg.qr(rng.normal(size=(dim, 2)))[0].T
    f = np.tile(bg, (rows, cols, 1))
    f[2:5, 2:5] = obj
    f[5:8, 9:12] = obj
    f = (f + 0.05 * rng.normal(size=f.shape)).reshape(-1, dim)
    cuts = mc.maskcut(f, (rows, cols), mc.MaskCutParams(max_objects=2))
    assert [int(c.mask.sum()) for c in cuts] == [9, 9]
    assert not (cuts[0].mask & cuts[1].mask).any()


def test_rejected_components_are_removed_before_the_next_cut():
    f, truth = planted()
    seen = []

    def accept(pc):
        seen.append(pc.mask.copy())
        return len(seen) > 1  # reject the first component found

    cuts = mc.maskcut(f, (12, 16), mc.MaskCutParams(max_objects=1), accept=accept)
    assert len(cuts) == 1 and len(seen) == 2
    assert not (seen[0] & seen[1]).any()


def _forced_cut(monkeypatch, y_grid, saliency=None, **params):
    rows, cols = y_grid.shape
    monkeypatch.setattr(mc, "fiedler_vector", lambda a: (y_grid.reshape(-1).copy(), 0.9))
    sim = np.eye(rows * cols, dtype=np.float32)
    return mc.cut_once(sim, (rows, cols), np.ones((rows, cols), bool), mc.MaskCutParams(**params), saliency)


def test_side_with_max_abs_entry_is_foreground(monkeypatch):
    y = np.full((6, 8), 0.1)
    y[2:4, 3:5] = -2.0  # the object side is negative but holds the largest |y|
    pc = _forced_cut(monkeypatch, y)
    assert pc.reversed and pc.mask.sum() == 4 and pc.mask[2:4, 3:5].all()


def test_corner_prior_reverses_a_side_holding_three_corners(monkeypatch):
    y = np.full((6, 8), 1.0)
    y[2:4, 3:5] = -0.5
    y[0, 0] = 3.0  # max |y| in the border side, which holds all four corners
    pc = _forced_cut(monkeypatch, y)
    assert pc.reversed and pc.mask.sum() == 4 and pc.mask[2:4, 3:5].all()


def test_saliency_prior_overrides_a_non_salient_choice(monkeypatch):
    y = np.zeros((6, 8))
    y[0:2, 0:2] = 3.0  # the rule picks this blob (max |y|) ...
    y[3:5, 4:7] = -1.0  # ... but the salient object is on the other side
    sal = np.zeros((6, 8))
    sal[3:5, 4:7] = 0.9
    pc_rule = _forced_cut(monkeypatch, y)
    assert pc_rule.mask.sum() == 4 and pc_rule.mask[0:2, 0:2].all() and not pc_rule.reversed
    pc = _forced_cut(monkeypatch, y, saliency=sal)
    assert pc.reversed and pc.mask[3:5, 4:7].all() and not pc.mask[0:2, 0:2].any()
    assert pc.saliency > sal[pc_rule.mask].mean() + 0.1
    pc_flat = _forced_cut(monkeypatch, y, saliency=np.full((6, 8), 0.5))  # no contrast: the rule stands
    assert not pc_flat.reversed


def test_stops_when_the_graph_is_exhausted():
    f, _ = planted(grid=(4, 4), boxes=(((1, 1), (3, 3)),))
    cuts = mc.maskcut(f, (4, 4), mc.MaskCutParams(max_objects=20, max_cuts=20, min_nodes=8))
    used = np.zeros((4, 4), bool)
    for c in cuts:
        assert not (used & c.mask).any()  # components never overlap
        used |= c.mask
    assert 16 - used.sum() < 8  # it stopped because fewer than min_nodes patches were left


def test_adaptive_tau_separates_an_object_from_look_alike_background():
    """All cosines above the fixed tau (a nearly complete graph: eigenvalue ~0); the per-frame quantile
    threshold keeps only the strong edges, and the object (a block of another feature) comes out."""
    rng = np.random.default_rng(3)
    rows = cols = 12
    base, other = np.zeros(16), np.zeros(16)
    base[0], other[0], other[1] = 1.0, 0.6, 0.8  # cosine 0.6 between object and background
    feats = np.tile(base, (rows * cols, 1)) + rng.normal(0, 0.05, (rows * cols, 16))
    obj = np.zeros((rows, cols), bool)
    obj[4:7, 5:8] = True
    feats[obj.reshape(-1)] = other + rng.normal(0, 0.05, (int(obj.sum()), 16))
    fixed = mc.maskcut(feats, (rows, cols), mc.MaskCutParams(tau=0.4, max_objects=1, max_cuts=1))
    adaptive = mc.maskcut(feats, (rows, cols), mc.MaskCutParams(tau=0.4, max_objects=1, max_cuts=1, tau_quantile=0.5))
    assert fixed and fixed[0].eigenvalue < 0.2
    assert adaptive and np.array_equal(adaptive[0].mask, obj) and adaptive[0].eigenvalue > 0.9


def test_patch_rarity_is_one_minus_the_kth_neighbour_cosine():
    # hand-worked: 4 patches, 3 alike (cosine 1) and one orthogonal (cosine 0 to all)
    f = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    s = f @ f.T
    # 2nd neighbour: a background patch has 2 look-alikes besides itself (cosine 1), the odd one none
    assert np.allclose(mc.patch_rarity(s, 2), [0.0, 0.0, 0.0, 1.0])
    # 3rd neighbour: every background patch's 3rd is the odd one (cosine 0)
    assert np.allclose(mc.patch_rarity(s, 3), [1.0, 1.0, 1.0, 1.0])


def test_rare_patch_proposals_are_the_small_objects_and_fill_the_budget_after_the_cuts():
    """Two small objects (2 and 4 patches) and a big one (48 patches > neighbours) on a background of
    look-alike patches: the small ones are the proposals, the big one is not rare; the cuts come
    first (the big object), then the proposals fill max_objects."""
    f, truth = planted(grid=(12, 16), boxes=(((1, 1), (2, 3)), ((9, 13), (11, 15)), ((2, 5), (8, 13))), noise=0.05)
    params = mc.MaskCutParams(max_objects=2, max_cuts=1, rare_neighbours=12, rare_z=3.0)
    sim = (mc.l2_normalise(f) @ mc.l2_normalise(f).T).astype(np.float32)
    props = mc.rare_patch_proposals(sim, (12, 16), params)
    masks = {tuple(map(tuple, np.argwhere(p.mask))) for p in props}
    assert masks == {tuple(map(tuple, np.argwhere(t))) for t in truth[:2]}
    assert all(p.source == "rare" and 0.0 <= p.eigenvalue <= 1.0 for p in props)
    found = mc.maskcut(f, (12, 16), params)
    assert [p.source for p in found] == ["ncut", "rare"]  # max_objects reached after one proposal
    assert not (found[0].mask & found[1].mask).any()
    assert [p.source for p in mc.maskcut(f, (12, 16), dataclasses.replace(params, rare_neighbours=0))] == ["ncut"]


def test_rare_fallback_offers_proposals_only_when_no_cut_was_accepted():
    f, _ = planted(grid=(12, 16), boxes=(((1, 1), (2, 3)), ((9, 13), (11, 15)), ((2, 5), (8, 13))), noise=0.05)
    params = mc.MaskCutParams(max_objects=3, max_cuts=1, rare_neighbours=12, rare_z=3.0, rare_fallback=True)
    assert [p.source for p in mc.maskcut(f, (12, 16), params)] == ["ncut"]
    rejected_cuts = mc.maskcut(f, (12, 16), params, accept=lambda pc: pc.source == "rare")
    assert [p.source for p in rejected_cuts] == ["rare", "rare"]
