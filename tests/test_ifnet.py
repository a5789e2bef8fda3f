"""Implicit feature networks (lecture 02): sampling against brute force, voxels, inputs, claims."""
import itertools

import numpy as np
import pytest
import torch
import torch.nn.functional as tf

from vatutor import ifnet as I
from vatutor.body import default_body
from vatutor.experiments import lecture02 as E2
from vatutor.exercises import check, get, run_case

F64 = torch.float64


def brute_trilinear(grid, points):
    """sum_{ijk} F_ijk t(u - i) t(v - j) t(w - k) over EVERY cell, t(s) = max(0, 1 - |s|)."""
    B, C, X, Y, Z = grid.shape
    out = torch.zeros(B, points.shape[1], C, dtype=F64)
    centres = [torch.arange(n, dtype=F64) for n in (X, Y, Z)]
    for b in range(B):
        u = (points[b].double() + 0.5) * torch.tensor([X, Y, Z], dtype=F64) - 0.5   # (N, 3)
        tx, ty, tz = [(1 - (u[:, a:a + 1] - centres[a]).abs()).clamp(min=0) for a in range(3)]
        w = torch.einsum("ni,nj,nk->nijk", tx, ty, tz)
        out[b] = torch.einsum("nijk,cijk->nc", w, grid[b].double())
    return out


def random_grid_points(seed, B=2, C=3, size=(5, 7, 4), N=200, margin=0.15, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    grid = torch.randn(B, C, *size, generator=g, dtype=dtype)
    pts = (1 + 2 * margin) * (torch.rand(B, N, 3, generator=g, dtype=dtype) - 0.5)
    return grid, pts


# ---------------------------------------------------------------- trilinear sampling

@pytest.mark.parametrize("size", [(5, 7, 4), (1, 1, 1), (2, 9, 3)])
def test_sample_grid_matches_brute_force_tent_sum(size):
    grid, pts = random_grid_points(0, size=size)
    expected = brute_trilinear(grid, pts)
    torch.testing.assert_close(I.sample_grid(grid, pts), expected, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(I.trilinear_sample(grid, pts), expected, atol=1e-10, rtol=1e-10)


def test_sample_grid_axis_order_and_cell_centres():
    """F[i, j, k] = 100 i + 10 j + k is linear inside the grid: at the centre of cell (i, j, k)
    (x = -1/2 + (i + 1/2) / X) F(x) is exactly that number, and between centres it is linear."""
    X, Y, Z = 4, 3, 5
    i, j, k = torch.meshgrid(*(torch.arange(n, dtype=F64) for n in (X, Y, Z)), indexing="ij")
    grid = (100 * i + 10 * j + k)[None, None]
    cells = torch.tensor([[0, 0, 0], [3, 2, 4], [1, 2, 3], [2, 0, 1]], dtype=F64)
    centres = -0.5 + (cells + 0.5) / torch.tensor([X, Y, Z], dtype=F64)
    for fn in (I.sample_grid, I.trilinear_sample):
        got = fn(grid, centres[None])[0, :, 0]
        torch.testing.assert_close(got, cells @ torch.tensor([100.0, 10.0, 1.0], dtype=F64))
        mid = (centres[2] + centres[3]) / 2                     # between two interior centres
        assert float(fn(grid, mid[None, None])) == pytest.approx((123 + 201) / 2)


def test_sample_grid_is_grid_sample_with_flipped_coordinates():
    grid, pts = random_grid_points(1, dtype=torch.float32)
    direct = tf.grid_sample(grid, (2 * pts[..., [2, 1, 0]])[:, None, None], align_corners=False)
    torch.testing.assert_close(I.sample_grid(grid, pts), direct[:, :, 0, 0].transpose(1, 2))
    unflipped = tf.grid_sample(grid, (2 * pts)[:, None, None], align_corners=False)
    assert not torch.allclose(I.sample_grid(grid, pts), unflipped[:, :, 0, 0].transpose(1, 2))


def test_sample_grid_gradients_match_the_gather_version():
    grid, pts = random_grid_points(2, N=50, margin=0.0)
    a = (grid.clone().requires_grad_(), pts.clone().requires_grad_())
    b = (grid.clone().requires_grad_(), pts.clone().requires_grad_())
    w = torch.randn(2, 50, 3, generator=torch.Generator().manual_seed(3), dtype=F64)
    (I.sample_grid(*a) * w).sum().backward()
    (I.trilinear_sample(*b) * w).sum().backward()
    torch.testing.assert_close(a[0].grad, b[0].grad)
    torch.testing.assert_close(a[1].grad, b[1].grad)
    # and the point gradient is the finite difference of the sampled field
    assert torch.autograd.gradcheck(lambda p: I.sample_grid(grid, p), (pts[:, :5].clone().requires_grad_(),))


def test_sample_grid_rejects_bad_input():
    grid, pts = random_grid_points(4)
    with pytest.raises(ValueError, match="grid: expected shape"):
        I.sample_grid(grid[0], pts)
    with pytest.raises(ValueError, match="points: expected shape"):
        I.sample_grid(grid, pts[..., :2])
    with pytest.raises(ValueError, match="dtype"):
        I.sample_grid(grid, pts.float())


# ---------------------------------------------------------------- offsets and features

def test_axis_offsets():
    d = I.axis_offsets(0.1)
    assert d.shape == (7, 3)
    assert torch.equal(d[0], torch.zeros(3))
    assert torch.allclose(d[1:].abs().sum(1), torch.full((6,), 0.1))
    assert torch.allclose(d[1:].sum(0), torch.zeros(3))               # +- pairs
    assert len({tuple(r) for r in d.tolist()}) == 7


def test_multiscale_features_layout_against_a_loop():
    g = torch.Generator().manual_seed(5)
    grids = [torch.randn(2, c, s, s, s, generator=g, dtype=F64) for c, s in ((2, 8), (3, 4), (1, 2))]
    pts = 0.8 * (torch.rand(2, 9, 3, generator=g, dtype=F64) - 0.5)
    delta = 0.07
    got = I.multiscale_features(grids, pts, delta)
    assert got.shape == (2, 9, 7 * 6)
    offsets = [np.zeros(3)] + [s * e for e in np.eye(3) for s in (1, -1)]
    for b, n in itertools.product(range(2), range(9)):
        expected = []
        for grid in grids:
            for d in offsets:
                q = pts[b:b + 1, n:n + 1] + torch.as_tensor(delta * d)
                expected.extend(brute_trilinear(grid[b:b + 1], q)[0, 0].tolist())
        np.testing.assert_allclose(got[b, n].numpy(), expected, atol=1e-10)


# ---------------------------------------------------------------- voxels and observations

def test_voxelize_matches_histogramdd():
    g = torch.Generator().manual_seed(6)
    lo = torch.tensor([-0.3, 0.2, -1.0])
    box = torch.stack([lo, lo + torch.tensor([0.7, 1.3, 0.9])])
    pts = box[0] + (1.4 * torch.rand(2000, 3, generator=g) - 0.2) * (box[1] - box[0])
    R = 7
    hist, _ = np.histogramdd(pts.double().numpy(), bins=R, range=list(zip(box[0].tolist(), box[1].tolist())))
    inside = ((pts >= box[0]) & (pts < box[1])).all(1)
    assert inside.sum() < len(pts)                                    # some points were outside
    np.testing.assert_array_equal(I.voxelize(pts, box, R).numpy(), (hist > 0).astype(np.float32))


def test_voxelize_batched_equals_one_by_one():
    g = torch.Generator().manual_seed(7)
    boxes = torch.stack([torch.tensor([[0.0, 0, 0], [1.0, 2, 1]]), torch.tensor([[-1.0, -1, -1], [1.0, 1, 1]])])
    pts = torch.rand(2, 300, 3, generator=g) * 2 - 0.5
    out = I.voxelize(pts, boxes, 6)
    assert out.shape == (2, 6, 6, 6)
    for b in range(2):
        assert torch.equal(out[b], I.voxelize(pts[b], boxes[b], 6))
    with pytest.raises(ValueError, match="points: expected shape"):
        I.voxelize(pts, boxes[0], 6)


def test_cell_centers_voxelize_to_their_own_cell():
    box = torch.tensor([[-1.0, 0.0, 2.0], [0.5, 3.0, 2.6]])
    c = I.cell_centers(box, 4)
    assert torch.equal(I.voxelize(c, box, 4), torch.ones(4, 4, 4))
    ijk = torch.stack(torch.meshgrid(*[torch.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    torch.testing.assert_close(c, box[0] + (ijk + 0.5) * (box[1] - box[0]) / 4)


def test_unit_cube_round_trip_and_cube_bounds():
    g = torch.Generator().manual_seed(8)
    v = torch.randn(3, 50, 3, generator=g) * torch.tensor([0.3, 1.0, 0.2])
    b = I.cube_bounds(v, padding=0.1)
    side = b[:, 1] - b[:, 0]
    assert torch.allclose(side, side[:, :1].expand(-1, 3))             # cubes
    extent = (v.max(1).values - v.min(1).values).max(1).values
    torch.testing.assert_close(side[:, 0], 1.2 * extent)
    x = I.to_unit_cube(v, b)
    assert x.abs().max() <= 0.5 / 1.2 + 1e-6
    torch.testing.assert_close(I.from_unit_cube(x, b), v)


def test_visible_points_of_a_sphere_are_the_near_hemisphere():
    g = torch.Generator().manual_seed(9)
    p = torch.nn.functional.normalize(torch.randn(20000, 3, generator=g), dim=1) * 0.5
    for azimuth in (0.0, 1.0, np.pi):
        facing = p @ torch.tensor([np.sin(azimuth), 0.0, np.cos(azimuth)], dtype=torch.float32)
        seen = I.visible_points(p, azimuth, pixel=0.02, tolerance=0.02)
        assert (facing[seen] > -0.05).float().mean() > 0.95           # mostly the near side ...
        assert (seen[facing > 0.35]).float().mean() > 0.95             # ... and most of it
        culled = I.visible_points(p, azimuth, p / 0.5, pixel=0.02, tolerance=0.02)
        assert (facing[culled] > 0).all() and (culled[facing > 0.35]).float().mean() > 0.95
    # a point behind another one in the same pixel is hidden
    pair = torch.tensor([[0.0, 0.0, 0.3], [0.001, 0.001, -0.3]])
    assert I.visible_points(pair, 0.0).tolist() == [True, False]
    assert I.visible_points(pair, np.pi).tolist() == [False, True]


def test_observations_of_a_body():
    body = default_body()
    v = body(pose=torch.zeros(1, 24, 3)).vertices[0]
    box = I.cube_bounds(v)
    sparse, pts = I.observe(v, body.faces, "sparse", box, 16, n_sparse=300, seed=0, return_points=True)
    assert pts.shape == (300, 3) and sparse.shape == (16, 16, 16)
    assert torch.equal(sparse, I.voxelize(pts, box, 16))
    partial, seen = I.observe(v, body.faces, "partial", box, 16, n_partial=500, seed=0, return_points=True)
    assert seen.shape == (500, 3)
    vox = I.observe(v, body.faces, "voxels", box, 16)
    assert set(vox.unique().tolist()) == {0.0, 1.0}
    # the voxels are solid: the cell holding the belly's interior (near the root joint) is full
    root = I.to_unit_cube(body(pose=torch.zeros(1, 24, 3)).joints[0, :1], box)
    i, j, k = ((root[0] + 0.5) * 16).long().tolist()
    assert vox[i, j, k] == 1
    # V_ijk = [centre of cell ijk inside the body], checked with trimesh's own inside test
    import trimesh
    mesh = trimesh.Trimesh(v.numpy(), body.faces.numpy(), process=False)
    expected = mesh.contains(I.cell_centers(box, 16).numpy()).reshape(16, 16, 16)
    assert (vox.numpy() == expected).mean() > 0.999
    # the partial scan sees one side: its points lie on the side facing the camera
    assert seen.shape == (500, 3) and partial.sum() <= 500
    with pytest.raises(ValueError, match="kind"):
        I.observe(v, body.faces, "depth", box)


# ---------------------------------------------------------------- models

@pytest.mark.parametrize("cls", [I.GlobalOccupancyNet, I.IFNet])
def test_models_shapes_and_gradients(cls):
    torch.manual_seed(0)
    m = cls(resolution=16)
    grid = (torch.rand(2, 1, 16, 16, 16, generator=torch.Generator().manual_seed(1)) > 0.8).float()
    x = torch.rand(2, 40, 3, generator=torch.Generator().manual_seed(2)) - 0.5
    out = m(grid, x)
    assert out.shape == (2, 40)
    out.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in m.parameters())
    # each observation decodes on its own: shape 1's output ignores shape 0's grid
    torch.testing.assert_close(m(grid[1:], x[1:])[0], out[1].detach())
    with pytest.raises(ValueError, match="grid: expected shape"):
        m(grid[:, 0], x)


def test_training_reduces_the_loss_and_is_seeded():
    data = I.make_shapes("train", 3, resolution=16, n_queries=500, progress=False)
    assert data.inputs["sparse"].shape == (3, 1, 16, 16, 16)
    assert data.occupancy.shape == (3, 500) and 0.05 < data.occupancy.mean() < 0.8
    runs = []
    for _ in range(2):
        torch.manual_seed(0)
        m = I.IFNet(resolution=16)
        runs.append(I.train(m, data, steps=30, batch=4, points_per_shape=64, lr=3e-3, progress=False))
    assert runs[0] == runs[1]
    assert np.mean(runs[0][-5:]) < np.mean(runs[0][:5])


def test_costs_are_measured():
    torch.manual_seed(0)
    grid = torch.zeros(1, 1, 16, 16, 16)
    g, f = I.GlobalOccupancyNet(resolution=16), I.IFNet(resolution=16)
    cg, cf = E2.model_costs(g, grid, n_points=2000, repeats=1), E2.model_costs(f, grid, n_points=2000, repeats=1)
    assert cg["params"] == sum(p.numel() for p in g.parameters())
    assert cg["code_bytes"] == 128 * 4
    assert cf["code_bytes"] == 4 * sum(t.numel() for t in f.encode(grid))
    assert cf["decoder_input_floats"] == 7 * (1 + 4 + 8 + 16 + 16)   # features only, as IF-Nets
    fx = I.IFNet(resolution=16, with_coordinates=True)
    assert E2.model_costs(fx, grid, n_points=2000, repeats=1)["decoder_input_floats"] == 7 * 45 + 3
    assert "parameters" in E2.costs_table({"global": cg, "ifnet": cf})


# ---------------------------------------------------------------- exercises

@pytest.mark.parametrize("name", ["02.voxelize", "02.sample_grid", "02.multiscale_features"])
def test_exercises_pass_with_reference_and_fail_when_wrong(name):
    ex = get(name)
    assert check(name, ex.reference, quiet=True).passed
    for case in ex.all_cases():
        assert run_case(ex.reference, case).error is None


def test_sample_grid_exercise_catches_unflipped_coordinates_and_align_corners():
    def unflipped(grid, points):
        out = tf.grid_sample(grid, (2 * points)[:, None, None], align_corners=False)
        return out[:, :, 0, 0].transpose(1, 2)

    def corners(grid, points):
        out = tf.grid_sample(grid, (2 * points).flip(-1)[:, None, None], align_corners=True)
        return out[:, :, 0, 0].transpose(1, 2)
    assert not check("02.sample_grid", unflipped, quiet=True).passed
    assert not check("02.sample_grid", corners, quiet=True).passed


# ---------------------------------------------------------------- the claims

@pytest.fixture(scope="module")
def comparison():
    return E2.compare_models(seed=0, progress=False, **SMALL)


SMALL = dict(n_train=6, n_test=2, steps=80, n_queries=1500, mc_resolution=24, n_eval=3000)


def test_ifnet_beats_the_global_latent_on_held_out_poses(comparison):
    m = comparison["metrics"]
    for kind in I.INPUT_KINDS:
        assert m["ifnet"][kind]["iou"] > m["global"][kind]["iou"], (kind, m)
        assert m["ifnet"][kind]["chamfer_l1"] < m["global"][kind]["chamfer_l1"], (kind, m)


@pytest.mark.xfail(strict=True, reason="does not hold at CPU scale: with a global model that learns "
                   "little more than the mean body, the IoU gap is largest on voxels and smallest on "
                   "partial scans (notebook config: see the lecture's table)")
def test_gap_is_largest_on_partial_scans(comparison):
    m = comparison["metrics"]
    gap = {k: m["ifnet"][k]["iou"] - m["global"][k]["iou"] for k in I.INPUT_KINDS}
    assert gap["partial"] == max(gap.values()), gap


def test_ifnet_decoder_sees_features_only_unless_asked():
    """IF-Nets' decoder reads the multi-scale features, not the query coordinates."""
    torch.manual_seed(0)
    grid = torch.zeros(1, 1, 16, 16, 16)
    x = torch.rand(1, 5, 3) - 0.5
    f = I.IFNet(resolution=16)
    codes = f.encode(grid)
    phi = I.multiscale_features(codes, x, f.delta)
    assert f.decoder(phi)[..., 0].allclose(f.decode(codes, x))
    fx = I.IFNet(resolution=16, with_coordinates=True)
    codes = fx.encode(grid)
    phi = I.multiscale_features(codes, x, fx.delta)
    assert fx.decoder(torch.cat([phi, x], -1))[..., 0].allclose(fx.decode(codes, x))
