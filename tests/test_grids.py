"""Grid conventions, voxelisers, samplers and marching cubes (vatutor.grids), and the shared
primitives every concept module uses (default_body, labelled_points, nearest, BoxField, seeded)."""
import numpy as np
import pytest
import torch

from vatutor import grids
from vatutor.body import BodyModel, default_body
from vatutor.geometry import inside_mesh, labelled_points, nearest, sample_near_surface, sample_uniform
from vatutor.nn import BoxField, fit, seeded

BOX = torch.tensor([[-1.0, -0.5, 0.0], [1.0, 0.5, 2.0]])


def test_cell_centres_and_corners_follow_the_table():
    c = grids.cell_centers(BOX, 4).reshape(4, 4, 4, 3)
    h = (BOX[1] - BOX[0]) / 4
    assert torch.allclose(c[0, 0, 0], BOX[0] + h / 2)
    assert torch.allclose(c[3, 2, 1], BOX[0] + torch.tensor([3.5, 2.5, 1.5]) * h)
    g = grids.grid_points(BOX, (3, 5, 2)).reshape(3, 5, 2, 3)
    assert torch.allclose(g[0, 0, 0], BOX[0]) and torch.allclose(g[-1, -1, -1], BOX[1])
    assert torch.allclose(g[1, 2, 0], torch.tensor([0.0, 0.0, 0.0]))                # x slowest


def test_voxelize_points_marks_the_cells_that_hold_points():
    p = torch.tensor([[-0.99, -0.49, 0.01], [0.99, 0.49, 1.99], [5.0, 0.0, 0.0]])
    v = grids.voxelize_points(p, BOX, 4)
    assert v.shape == (4, 4, 4) and int(v.sum()) == 2                              # outside: dropped
    assert v[0, 0, 0] == 1 and v[3, 3, 3] == 1
    batched = grids.voxelize_points(p[None].expand(2, -1, -1), BOX[None].expand(2, -1, -1), 4)
    assert torch.equal(batched[1], v)


def _sphere(r=0.5, n=24):
    from skimage.measure import marching_cubes as mc
    t = np.linspace(-1, 1, n)
    x, y, z = np.meshgrid(t, t, t, indexing="ij")
    v, f, *_ = mc(np.sqrt(x * x + y * y + z * z), r, spacing=(t[1] - t[0],) * 3)
    return torch.as_tensor(v - 1, dtype=torch.float32), torch.as_tensor(f[:, ::-1].copy(), dtype=torch.long)


def test_voxelize_mesh_is_the_inside_test_at_the_cell_centres():
    v, f = _sphere()
    box = torch.tensor([[-1.0] * 3, [1.0] * 3])
    occ = grids.voxelize_mesh(v, f, 8, box)
    truth = grids.cell_centers(box, 8).norm(dim=-1) < 0.5
    assert occ.dtype == torch.bool and (occ.reshape(-1) == truth).float().mean() > 0.97
    with pytest.raises(ValueError, match="resolution"):
        grids.voxelize_mesh(v, f, 1, box)


@pytest.mark.parametrize("centred", [True, False])
def test_marching_cubes_puts_the_surface_where_the_values_cross(centred):
    R, box = 32, torch.tensor([[-1.0] * 3, [1.0] * 3])
    pts = grids.cell_centers(box, R) if centred else grids.grid_points(box, R)
    values = (0.6 - pts.norm(dim=-1)).reshape(R, R, R)                             # > 0 inside
    v, f = grids.marching_cubes(values, box, 0.0, centred=centred)
    assert len(f) > 100 and (v.norm(dim=-1) - 0.6).abs().max() < 0.01
    # "above": normals point outward (away from where v > level)
    tri = v[f]
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert ((n * tri.mean(1)).sum(-1) > 0).float().mean() > 0.99
    empty = grids.marching_cubes(torch.zeros(R, R, R), box, 0.5)
    assert empty[0].shape == (0, 3) and empty[1].shape == (0, 3)


def test_corner_samplers_agree_and_interpolate_linear_functions_exactly():
    X, Y, Z = 5, 4, 6
    g = grids.grid_points(BOX, (X, Y, Z)).reshape(X, Y, Z, 3)
    values = torch.stack([g @ torch.tensor([1.0, 2.0, -1.0]), g[..., 0] * 0 + 3], -1)   # (X, Y, Z, 2)
    p = sample_uniform(200, BOX, seed=3)
    a = grids.trilinear(values[None], BOX, p)
    b = grids.sample_corner_grid(values.permute(3, 2, 1, 0).contiguous(), BOX, p)
    assert torch.allclose(a, b, atol=1e-5)
    assert torch.allclose(a[:, 0], p @ torch.tensor([1.0, 2.0, -1.0]), atol=1e-5)
    with pytest.raises(ValueError, match="which"):
        grids.trilinear(values[None], BOX, p, which=torch.ones(200, dtype=torch.long))


def test_cell_samplers_agree():
    grid = torch.randn(2, 3, 4, 5, 6, generator=torch.Generator().manual_seed(0))
    p = torch.rand(2, 50, 3, generator=torch.Generator().manual_seed(1)) - 0.5
    assert torch.allclose(grids.sample_grid(grid, p), grids.trilinear_sample(grid, p), atol=1e-5)


def test_nearest_matches_brute_force():
    s = torch.rand(300, 3, generator=torch.Generator().manual_seed(0))
    t = torch.rand(200, 3, generator=torch.Generator().manual_seed(1))
    d, i = nearest(s, t)
    dist = torch.cdist(s.double(), t.double())
    assert torch.equal(i, dist.argmin(1)) and torch.allclose(d, dist.min(1).values)
    d2, i2 = nearest(s, t, k=3)
    assert d2.shape == (300, 3) and torch.equal(i2[:, 0], i)
    with pytest.raises(ValueError, match="nearest"):
        nearest(s, t[:, :2])


def test_labelled_points_are_the_samplers_and_the_inside_test():
    v, f = _sphere()
    box = torch.tensor([[-1.0] * 3, [1.0] * 3])
    p, inside = labelled_points(v, f, box, 100, 60, (0.02,), uniform_seed=4, near_seed=5)
    assert p.shape == (160, 3) and inside.dtype == torch.bool
    assert torch.equal(p[:100], sample_uniform(100, box, 4))
    assert torch.equal(p[100:], sample_near_surface(v, f, 60, (0.02,), 5))
    assert torch.equal(inside, inside_mesh(p, v, f))
    q, _ = labelled_points(v, f, box, 100, 60, (0.02,), 4, 5, near_first=True)
    assert torch.equal(q[:60], p[100:])


def test_default_body_is_built_once():
    assert default_body() is default_body()
    assert isinstance(default_body(), BodyModel)


def test_box_field_normalises_to_the_box_and_answers_outside():
    box = torch.tensor([[0.0, 0.0], [4.0, 2.0]])
    with seeded(0):
        f = BoxField(box, hidden=8, layers=2, freqs=1, outside=-20.0)
    assert torch.allclose(f.centre, torch.tensor([2.0, 1.0])) and float(f.scale) == 2.0
    x = torch.tensor([[1.0, 1.0], [5.0, 1.0]])
    out = f.raw(x).detach()
    assert out.shape == (2,) and float(out[1]) == -20.0 and float(out[0]) != -20.0
    with pytest.raises(ValueError, match="points"):
        f.raw(torch.zeros(3, 3))


def test_seeded_and_fit_leave_the_callers_random_stream_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    with seeded(7):
        a = torch.rand(2)
    net = torch.nn.Linear(2, 1)
    torch.manual_seed(123)
    with seeded(7):
        b = torch.rand(2)
    fit(net, lambda step: (net(torch.randn(4, 2)) ** 2).mean(), steps=3, progress=False)
    assert torch.equal(a, b)                                   # depends on the seed only
    assert torch.equal(torch.rand(3), expected)                # the caller's stream continues
