"""Backward and forward skinning: LBS both ways, voxel grids, correspondences against scipy,
several roots, and the direction of the lecture's claim."""
import numpy as np
import pytest
import torch

from vatutor import body as bm, skinning as sk
from vatutor.experiments import lecture05 as E5
from vatutor.grids import sample_corner_grid
from vatutor.poses import split


@pytest.fixture(scope="module")
def setup():
    torch.set_num_threads(1)
    body = bm.BodyModel()
    space = sk.canonical_space(body)
    weights = sk.default_weights(space)
    return body, space, weights


def _rigid(B, J, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    T = torch.zeros(B, J, 4, 4, dtype=dtype)
    T[..., :3, :3] = bm.rodrigues(torch.randn(B, J, 3, generator=g, dtype=dtype))
    T[..., :3, 3] = torch.randn(B, J, 3, generator=g, dtype=dtype)
    T[..., 3, 3] = 1
    return T


def test_backward_lbs_inverts_forward_lbs_with_the_same_weights():
    g = torch.Generator().manual_seed(0)
    T = _rigid(2, 5, 1)
    x = torch.randn(2, 30, 3, generator=g, dtype=torch.float64)
    w = torch.softmax(2 * torch.randn(2, 30, 5, generator=g, dtype=torch.float64), -1)
    posed = sk.forward_lbs(x, w, T)
    torch.testing.assert_close(sk.backward_lbs(posed, w, T), x)
    # blended transform, entry by entry
    blend = sk.blend_transforms(w, T)
    torch.testing.assert_close(blend[1, 7], sum(w[1, 7, k] * T[1, k] for k in range(5)))


def test_initial_guesses_undo_one_bone():
    T = _rigid(2, 4, 2)
    x = torch.randn(2, 10, 3, dtype=torch.float64)
    for k in range(4):
        posed = sk.forward_lbs(x, torch.nn.functional.one_hot(torch.full((2, 10), k), 4).double(), T)
        starts = sk.initial_guesses(posed, T, torch.tensor([3, k]))
        assert starts.shape == (2, 10, 2, 3)
        torch.testing.assert_close(starts[:, :, 1], x)


def test_posed_occupancy_is_the_max_over_valid_candidates():
    g = torch.Generator().manual_seed(3)
    occ = torch.rand(2, 50, 9, generator=g)
    valid = torch.rand(2, 50, 9, generator=g) < 0.4
    got = sk.posed_occupancy(occ, valid)
    for b in range(2):
        for n in range(50):
            vals = [float(occ[b, n, i]) for i in range(9) if valid[b, n, i]]
            assert float(got[b, n]) == pytest.approx(max(vals) if vals else 0.0)


def test_distinct_roots():
    c = torch.tensor([[[0, 0, 0], [0, 0, 1e-4], [1, 0, 0], [1, 0, 0], [2, 0, 0]]], dtype=torch.float32)
    valid = torch.tensor([[False, True, True, True, True]])
    assert sk.distinct_roots(c, valid).tolist() == [[False, True, True, False, True]]


def test_trilinear_matches_scipy_and_grid_sample():
    from scipy.interpolate import RegularGridInterpolator
    g = torch.Generator().manual_seed(4)
    grid = torch.rand(2, 5, 6, 4, 3, generator=g, dtype=torch.float64)
    bounds = torch.tensor([[-1.0, -0.5, 0.0], [1.0, 0.7, 0.3]], dtype=torch.float64)
    pts = bounds[0] + torch.rand(100, 3, generator=g, dtype=torch.float64) * (bounds[1] - bounds[0])
    which = torch.arange(100) % 2
    got = sk.trilinear(grid, bounds, pts, which)
    axes = [np.linspace(float(bounds[0, a]), float(bounds[1, a]), n) for a, n in enumerate((5, 6, 4))]
    for k in range(2):
        ref = RegularGridInterpolator(axes, grid[k].numpy())(pts[which == k].numpy())
        np.testing.assert_allclose(got[which == k].numpy(), ref, atol=1e-12)
    fast = sample_corner_grid(grid[1].permute(3, 2, 1, 0).contiguous().float(), bounds.float(), pts.float())
    np.testing.assert_allclose(fast.numpy(), sk.trilinear(grid[1:], bounds, pts).numpy(), atol=1e-5)
    # outside the box: clamped to the border value
    far = torch.tensor([[5.0, 5.0, 5.0]], dtype=torch.float64)
    torch.testing.assert_close(sk.trilinear(grid[:1], bounds, far)[0], grid[0, -1, -1, -1])


def test_corner_table_matches_trilinear_for_several_grids_and_outside():
    from vatutor.grids import CornerTable
    g = torch.Generator().manual_seed(6)
    grid = torch.rand(3, 5, 6, 4, 7, generator=g, dtype=torch.float64)
    bounds = torch.tensor([[-1.0, -0.5, 0.0], [1.0, 0.7, 0.3]], dtype=torch.float64)
    pts = bounds[0] - 0.2 + torch.rand(200, 3, generator=g, dtype=torch.float64) * (bounds[1] - bounds[0] + 0.4)
    pts[0] = bounds[1]                                               # the last corner exactly
    which = torch.arange(200) % 3
    table = CornerTable(grid, bounds)
    got = table(pts.t().contiguous(), (which * table.cells).double())
    torch.testing.assert_close(got, sk.trilinear(grid, bounds, pts, which), atol=1e-12, rtol=0)
    nan = table(torch.full((3, 1), float("nan"), dtype=torch.float64))
    assert torch.isfinite(nan).all()                                 # a NaN iterate cannot index out of range
    with pytest.raises(ValueError, match="^grids:"):
        CornerTable(grid[:, :1], bounds)


def test_inverse_3x3_and_coinciding_bones():
    g = torch.Generator().manual_seed(7)
    A = torch.eye(3, dtype=torch.float64) + 0.5 * torch.randn(40, 3, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(sk.ops.inverse_3x3(A.permute(1, 2, 0)).permute(2, 0, 1), torch.linalg.inv(A))
    T = _rigid(2, 5, 3)
    T[0, 3] = T[0, 1]                                                # bone 3 moved like bone 1 in pose 0
    first = sk.ops.coinciding_bones(T, [0, 1, 2, 3])
    assert first.tolist() == [[0, 1, 2, 1], [0, 1, 2, 3]]


def test_search_of_copied_starts_equals_solving_every_start(setup):
    # a pose where several bones move alike: their starts are solved once and copied
    body, space, weights = setup
    T = sk.relative_transforms(body(pose=sk.contact_pose(body)).transforms, space.transforms)
    posed = space.bounds[0] + torch.rand(1, 300, 3, generator=torch.Generator().manual_seed(8)) * (
        space.bounds[1] - space.bounds[0])
    fw = sk.ForwardSkinning(weights)
    c = fw.correspondences(posed, T)
    assert int((sk.ops.coinciding_bones(T, fw.bones) != torch.arange(9)).sum()) >= 1
    for i in range(9):                                               # each start on its own
        one = sk.ForwardSkinning(weights, bones=fw.bones[i:i + 1]).correspondences(posed, T)
        agree = one.valid[..., 0] == c.valid[..., i]
        assert agree.float().mean() >= 0.99                          # copies start within 1e-6 m
        both = one.valid[..., 0] & c.valid[..., i]
        assert (one.canonical[:, :, 0] - c.canonical[:, :, i]).norm(dim=-1)[both].max() < 1e-4


def test_two_stage_search_finds_the_roots_of_the_exact_field(setup):
    body, space, _ = setup
    T = sk.relative_transforms(body(pose=split("test_ood", 1)).transforms, space.transforms)
    w = sk.MLPWeights(24, hidden=32, layers=2, seed=0)
    posed = sk.forward_lbs(space.vertices[None, ::40], w(space.vertices[::40])[None], T)
    exact = sk.ForwardSkinning(w).correspondences(posed, T)
    fast = sk.ForwardSkinning(w, search_grid=((32, 32, 8), space.bounds)).correspondences(posed, T)
    # every root the fast search reports is a root of the exact field
    d = sk.ForwardSkinning(w).deform(fast.canonical[fast.valid], torch.zeros(int(fast.valid.sum()), dtype=torch.long), T)[0]
    assert (d - posed[:, :, None].expand_as(fast.canonical)[fast.valid]).norm(dim=-1).max() < 1e-5
    both = exact.valid & fast.valid
    assert float(both.sum()) >= 0.95 * float(exact.valid.sum())
    assert ((exact.canonical - fast.canonical).norm(dim=-1)[both] < 1e-4).float().mean() > 0.99


def test_two_stage_search_refines_meeting_baked_roots_once(setup):
    body, space, _ = setup
    T = sk.relative_transforms(body(pose=split("test_ood", 1)).transforms, space.transforms)
    w = sk.MLPWeights(24, hidden=32, layers=2, seed=0)
    posed = sk.forward_lbs(space.vertices[None, ::40], w(space.vertices[::40])[None], T)
    grid = ((32, 32, 8), space.bounds)
    plain = sk.ForwardSkinning(w, search_grid=grid).correspondences(posed, T)
    merged = sk.ForwardSkinning(w, search_grid=grid, merge_below=1e-4).correspondences(posed, T)
    assert (plain.valid == merged.valid).float().mean() > 0.99
    both = plain.valid & merged.valid
    assert (plain.canonical - merged.canonical).norm(dim=-1)[both].max() < 1e-4
    # copies hold their original's refined root exactly: more equal pairs than without merging

    def equal_pairs(c):
        same = (c.canonical[0, :, :, None] == c.canonical[0, :, None]).all(-1)
        same &= c.valid[0, :, :, None] & c.valid[0, :, None]
        return int(same.sum()) - int(c.valid.sum())
    assert equal_pairs(merged) > equal_pairs(plain) + 10, (equal_pairs(merged), equal_pairs(plain))


def test_baked_weights_are_the_nearest_vertex_weights(setup):
    body, space, weights = setup
    X, Y, Z, J = weights.grid.shape
    g = torch.Generator().manual_seed(5)
    ijk = torch.stack([torch.randint(0, n, (300,), generator=g) for n in (X, Y, Z)], -1)
    lo, hi = space.bounds
    pts = lo + ijk / torch.tensor([X - 1, Y - 1, Z - 1]) * (hi - lo)
    nearest = torch.cdist(pts.double(), space.vertices.double()).argmin(1)      # brute force
    torch.testing.assert_close(weights.grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]], space.weights[nearest])
    torch.testing.assert_close(weights.grid.sum(-1), torch.ones(X, Y, Z))


def test_baked_blend_equals_blending_the_interpolated_weights(setup):
    body, space, weights = setup
    poses = split("test_ood", 2)
    T = sk.relative_transforms(body(pose=poses).transforms, space.transforms)
    x = space.bounds[0] + torch.rand(2, 200, 3) * (space.bounds[1] - space.bounds[0])
    fw = sk.ForwardSkinning(weights)
    baked = weights.bake(T).permute(0, 4, 3, 2, 1).contiguous()
    index = torch.arange(2).repeat_interleave(200)
    fast, _ = fw.deform(x.reshape(-1, 3), index, T, baked)
    slow, _ = fw.deform(x.reshape(-1, 3), index, T, None)
    torch.testing.assert_close(fast, slow, atol=2e-5, rtol=1e-5)
    torch.testing.assert_close(slow.reshape(2, 200, 3), sk.forward_lbs(x, weights(x), T), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("which", ["test_in", "test_ood"])
def test_canonical_points_are_recovered(setup, which):
    body, space, weights = setup
    r = E5.recovery_test(which, n_poses=2, n_points=1500, seed=1, space=space,
                         forward=sk.ForwardSkinning(weights))
    assert r["recovered"] >= 0.99, r["recovered"]


def test_correspondences_match_scipy_root_point_by_point(setup):
    from scipy.optimize import root
    body, space, weights = setup
    fw = sk.ForwardSkinning(weights)
    r = E5.recovery_test("test_ood", n_poses=1, n_points=40, seed=2, space=space, forward=fw)
    x, posed, T = r["points"], r["posed"], r["transforms"]
    c = fw.correspondences(posed, T)
    starts = sk.initial_guesses(posed, T, fw.bones)
    both = scipy_only = scipy_recovered = 0
    for n in range(posed.shape[1]):
        def g(y):
            yt = torch.as_tensor(y, dtype=torch.float32)[None, None]
            return (sk.forward_lbs(yt, weights(yt), T)[0, 0] - posed[0, n]).double().numpy()
        recovered = False
        for i in range(len(fw.bones)):
            ref = root(g, starts[0, n, i].double().numpy(), method="hybr", tol=1e-10)
            if not (ref.success and np.linalg.norm(g(ref.x)) < 1e-5):
                continue
            recovered |= np.linalg.norm(ref.x - x[0, n].double().numpy()) < 1e-4
            if not bool(c.valid[0, n, i]):
                scipy_only += 1
                continue
            # both converged from the same start: to the same point
            both += 1
            assert np.linalg.norm(c.canonical[0, n, i].double().numpy() - ref.x) < 1e-4, (n, i)
        scipy_recovered += recovered        # the reference finds the true canonical point
        assert float(r["error"][0, n]) < 1e-4, n
    assert scipy_recovered >= 0.9 * posed.shape[1]
    assert both >= 100
    assert scipy_only <= 0.05 * posed.shape[1] * len(fw.bones)


def test_all_valid_roots_are_found_and_distinct(setup):
    from scipy.optimize import root
    from vatutor.geometry import inside_mesh
    body, space, weights = setup
    fw = sk.ForwardSkinning(weights)
    ex = E5.one_to_many_example(fw, space=space)
    assert ex["posed"].shape[1] >= 10                       # the overlap is not empty
    c, distinct, T = ex["correspondences"], ex["distinct"], ex["transforms"]
    every_bone = torch.arange(body.num_joints)
    for n in range(0, ex["posed"].shape[1], max(1, ex["posed"].shape[1] // 6)):
        xp = ex["posed"][0, n]

        def g(x):
            xt = torch.as_tensor(x, dtype=torch.float32)[None, None]
            return (sk.forward_lbs(xt, weights(xt), T)[0, 0] - xp).double().numpy()

        # reference: scipy from every bone's start and from random canonical body points
        starts = list(sk.initial_guesses(ex["posed"][:, n:n + 1], T, every_bone)[0, 0])
        gen = torch.Generator().manual_seed(n)
        starts += list(space.vertices[torch.randint(0, len(space.vertices), (40,), generator=gen)])
        ref = []
        for s in starts:
            out = root(g, s.double().numpy(), method="hybr", tol=1e-10)
            if out.success and np.linalg.norm(g(out.x)) < 1e-5:
                ref.append(out.x)
        ref = np.array(ref)
        inside = inside_mesh(torch.as_tensor(ref, dtype=torch.float32), space.vertices, space.faces).numpy()
        found = c.canonical[0, n][distinct[0, n]].double().numpy()
        assert len(found) >= 2
        # the found roots are roots, and pairwise distinct
        for f in found:
            assert np.linalg.norm(g(f)) < 1e-4
        d = np.linalg.norm(found[:, None] - found[None], axis=-1)
        assert (d[np.triu_indices(len(found), 1)] > 1e-3).all()
        # every root scipy finds inside the canonical body (arm and chest) is among them
        assert inside.sum() >= 2
        for r in ref[inside]:
            assert np.linalg.norm(found - r, axis=-1).min() < 1e-4, (n, r, found)


def test_canonical_occupancy_is_empty_outside_its_box(setup):
    body, space, _ = setup
    f = sk.CanonicalOccupancy(space.bounds)
    far = space.bounds[1] + torch.tensor([[0.5, 0.0, 0.0], [0.0, 0.3, 0.2]])
    assert (f(far) < 1e-8).all()


def test_bad_input_is_rejected(setup):
    body, space, weights = setup
    T = _rigid(2, 4, 6, torch.float32)
    with pytest.raises(ValueError, match="posed_points"):
        sk.backward_lbs(torch.zeros(3, 5, 3), torch.full((3, 5, 4), 0.25), T)
    with pytest.raises(ValueError, match="weights"):
        sk.backward_lbs(torch.zeros(2, 5, 3), torch.full((2, 5, 3), 0.25), T)
    with pytest.raises(ValueError, match="bones"):
        sk.initial_guesses(torch.zeros(2, 5, 3), T, torch.tensor([0.5]))
    with pytest.raises(ValueError, match="valid"):
        sk.posed_occupancy(torch.zeros(1, 2, 3), torch.zeros(1, 2, 3))
    with pytest.raises(ValueError, match="transforms"):
        weights.bake(torch.zeros(1, 5, 4, 4))


@pytest.fixture(scope="module")
def experiment():
    return E5.skinning_experiment(seed=0, n_train=12, train_points=1500, canonical_steps=250,
                                  backward_steps=250, n_poses=2, n_points=3000, progress=False)


def test_forward_generalises_better_out_of_distribution(experiment):
    """The claim, at a small scale: close in distribution, forward clearly better out of it."""
    t = experiment["table"]
    for metric in ("iou_uniform", "iou_near"):
        gap_in = t["test_in"]["forward"][metric] - t["test_in"]["backward"][metric]
        gap_ood = t["test_ood"]["forward"][metric] - t["test_ood"]["backward"][metric]
        assert abs(gap_in) < 0.05, (metric, t)
        assert gap_ood > 0.08, (metric, t)
        assert gap_ood > gap_in + 0.05, (metric, t)


def test_direction_not_supervision_decides_out_of_distribution(experiment):
    """The claim with the same supervision (issue 17): forward skinning whose weights are learned from
    the backward model's own targets keeps the forward model's lead on unseen poses, and is close to
    forward with the body's weights; backward given the true weights (an oracle) is close to forward,
    so what fails is the learned, pose-dependent weight field backward skinning needs.
    Measured (lecture 05's settings, seed 0, 4 poses): test_ood uniform/near IoU backward 0.862/0.710,
    forward 0.972/0.815, forward learned 0.972/0.805, backward true 0.967/0.814."""
    t = experiment["table"]["test_ood"]
    for metric in ("iou_uniform", "iou_near"):
        assert t["forward_learned"][metric] - t["backward"][metric] > 0.05, (metric, t)
        assert abs(t["forward_learned"][metric] - t["forward"][metric]) < 0.03, (metric, t)
        assert t["backward_true"][metric] - t["backward"][metric] > 0.05, (metric, t)
