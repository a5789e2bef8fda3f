import math

import numpy as np
import pytest
import torch
import trimesh

from vatutor import clothing as G
from vatutor import geometry as geo
from vatutor import implicit as I
from vatutor.experiments import lecture01 as E1


def sphere_udf(radius=0.4):
    return lambda p: (p.norm(dim=-1) - radius).abs()


def sphere_sdf(radius=0.4):
    return lambda p: p.norm(dim=-1) - radius


# ---------------------------------------------------------------- representations

def test_occupancy_from_sdf_hard_and_soft():
    s = torch.tensor([-0.3, -1e-6, 0.0, 1e-6, 0.2], dtype=torch.float64)
    assert I.occupancy_from_sdf(s).tolist() == [1, 1, 0, 0, 0]
    soft = I.occupancy_from_sdf(s, 0.1)
    assert torch.allclose(soft, 1 / (1 + torch.exp(s / 0.1)))
    assert float(I.occupancy_from_sdf(torch.zeros(1), 0.05)) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="temperature"):
        I.occupancy_from_sdf(s, -1.0)


def test_grid_iou_matches_numpy():
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(3, 7, 7, 7, generator=g) < 0.4, torch.rand(3, 7, 7, 7, generator=g) < 0.4
    ours = I.grid_iou(a, b)
    A, B = a.numpy().reshape(3, -1), b.numpy().reshape(3, -1)
    ref = (A & B).sum(1) / (A | B).sum(1)
    assert np.allclose(ours.numpy(), ref)
    empty = torch.zeros(4, 4, 4, dtype=torch.bool)
    assert float(I.grid_iou(empty, empty)) == 1.0
    with pytest.raises(ValueError, match="occ_b"):
        I.grid_iou(a, b[:2])


def test_voxelize_box_matches_analytic():
    box = trimesh.creation.box((1.0, 0.5, 0.5))
    V, F = torch.tensor(box.vertices, dtype=torch.float32), torch.tensor(box.faces)
    bounds = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    grid = I.voxelize(V, F, 16, bounds)
    c = -1 + (torch.arange(16) + 0.5) * 2 / 16
    X, Y, Z = torch.meshgrid(c, c, c, indexing="ij")
    truth = (X.abs() < 0.5) & (Y.abs() < 0.25) & (Z.abs() < 0.25)
    assert torch.equal(grid, truth)
    assert I.memory_bytes(grid) == 16 ** 3
    assert I.memory_bytes(torch.nn.Linear(3, 4)) == (12 + 4) * 4


def test_representation_table_voxels_improve_with_resolution():
    s = trimesh.creation.icosphere(3, radius=0.5)
    V, F = torch.tensor(s.vertices, dtype=torch.float32), torch.tensor(s.faces)
    rows = E1.representation_table(V, F, resolutions=(8, 24), point_counts=(500,), n_eval=4000)
    vox = [r for r in rows if r["representation"] == "voxels"]
    assert vox[0]["bytes"] * 27 == vox[1]["bytes"]          # cubic growth
    assert vox[1]["chamfer_mm"] < vox[0]["chamfer_mm"]
    assert rows[-1]["representation"] == "mesh"


def test_occupancy_labels_exact_on_watertight_mesh():
    box = trimesh.creation.box((1, 1, 1))
    V, F = torch.tensor(box.vertices, dtype=torch.float32), torch.tensor(box.faces)
    p = torch.rand(3000, 3, generator=torch.Generator().manual_seed(1)) * 2 - 1
    assert torch.equal(I.occupancy_labels(p, V, F), (p.abs() < 0.5).all(1))


def test_meshes_at_levels_of_a_ball_field():
    bounds = torch.tensor([[-1.0] * 3, [1.0] * 3])
    field = lambda p: 1 - p.norm(dim=-1)  # noqa: E731  level tau is the sphere of radius 1 - tau
    meshes = I.meshes_at_levels(field, bounds, (0.3, 0.6), resolution=40)
    for (v, f), tau in zip(meshes, (0.3, 0.6)):
        assert np.allclose(v.norm(dim=-1).numpy(), 1 - tau, atol=0.01)
        tm = trimesh.Trimesh(v.numpy(), f.numpy())
        assert tm.volume > 0                                   # faces oriented outward


# ---------------------------------------------------------------- projection

def test_projection_step_lands_on_sphere_with_exact_udf():
    g = torch.Generator().manual_seed(2)
    p = torch.randn(200, 3, generator=g, dtype=torch.float64)
    p = p / p.norm(dim=-1, keepdim=True) * (0.1 + torch.rand(200, 1, generator=g, dtype=torch.float64))
    u, grad = I.udf_and_gradient(sphere_udf(), p)
    q = I.projection_step(p, u, 5 * grad)                     # the step normalises the gradient
    assert torch.allclose(q.norm(dim=-1), torch.full((200,), 0.4, dtype=torch.float64), atol=1e-12)
    same = I.projection_step(p, u, torch.zeros_like(p))
    assert torch.equal(same, p)
    with pytest.raises(ValueError, match="gradients"):
        I.projection_step(p, u, grad[:, :2])
    with pytest.raises(ValueError, match="distances"):
        I.projection_step(p, u[:-1], grad)


def test_projection_step_gradient_matches_finite_differences():
    g = torch.Generator().manual_seed(3)
    args = (torch.randn(5, 3, generator=g, dtype=torch.float64), torch.rand(5, generator=g, dtype=torch.float64),
            torch.randn(5, 3, generator=g, dtype=torch.float64))
    assert torch.autograd.gradcheck(I.projection_step, [a.requires_grad_() for a in args])


def test_project_to_surface_and_dense_point_cloud_on_sphere():
    start = torch.rand(300, 3, generator=torch.Generator().manual_seed(4)) - 0.5
    q, u, traj = I.project_to_surface(sphere_udf(), start, steps=3, trajectory=True)
    assert traj.shape == (4, 300, 3)
    assert torch.allclose(q.norm(dim=-1), torch.full((300,), 0.4), atol=1e-5)
    bounds = torch.tensor([[-0.6] * 3, [0.6] * 3])
    cloud, history = I.dense_point_cloud(sphere_udf(), bounds, n_points=2000, n_init=500, seed=0)
    assert len(cloud) == 2000 and len(history) == 3
    assert (cloud.norm(dim=-1) - 0.4).abs().max() < 1e-5
    assert ((cloud >= bounds[0]) & (cloud <= bounds[1])).all()
    # a field that is zero only outside the box: its "surface" is filtered away
    far = lambda p: (p[:, 0] - 2.0).abs()  # noqa: E731
    cloud, _ = I.dense_point_cloud(far, bounds, n_points=100, n_init=100)
    assert len(cloud) == 0
    with pytest.raises(ValueError, match="non-empty"):
        I.project_to_surface(sphere_udf(), torch.zeros(0, 3))


# ---------------------------------------------------------------- sphere tracing

def test_camera_rays_geometry():
    cam = I.Camera(position=(0, 0, 2), look_at=(0, 0, 0), fov=60, width=5, height=3)
    o, d = I.camera_rays(cam)
    assert o.shape == d.shape == (15, 3)
    assert torch.allclose(d.norm(dim=-1), torch.ones(15))
    assert torch.allclose(d[7], torch.tensor([0.0, 0.0, -1.0]))         # centre pixel
    top = d.reshape(3, 5, 3)[0, 2]                                      # row 0 is the top row
    assert top[1] > 0 and math.degrees(math.atan2(top[1], -top[2])) == pytest.approx(20.0 * 2 / 3 * 1.5, rel=0.1)
    with pytest.raises(ValueError, match="up"):
        I.camera_rays(I.Camera(position=(0, 2, 0), look_at=(0, 0, 0), up=(0, 1, 0)))


def test_ray_box_against_sampling():
    g = torch.Generator().manual_seed(5)
    o = 3 * torch.randn(200, 3, generator=g)
    d = torch.nn.functional.normalize(torch.randn(200, 3, generator=g), dim=-1)
    bounds = torch.tensor([[-1.0, -0.5, -0.7], [1.0, 0.5, 0.7]])
    t0, t1 = I.ray_box(o, d, bounds)
    ts = torch.linspace(0, 10, 20001)
    p = o[:, None] + ts[None, :, None] * d[:, None]
    inside = ((p >= bounds[0]) & (p <= bounds[1])).all(-1)
    hits = inside.any(1)
    assert torch.equal(hits, t0 <= t1)
    first = ts[inside.float().argmax(1)]
    assert torch.allclose(first[hits], t0[hits], atol=1e-3)


def test_sphere_trace_matches_analytic_intersection():
    cam = I.Camera(position=(0.1, 0.2, 2.0), look_at=(0, 0, 0), fov=30, width=24, height=24)
    o, d = I.camera_rays(cam)
    t, hit, steps = I.sphere_trace(sphere_sdf(0.5), o, d, 0.0, 5.0, max_steps=200, epsilon=1e-6)
    b = (o * d).sum(-1)
    disc = b ** 2 - (o * o).sum(-1) + 0.25
    analytic = disc > 0
    assert torch.equal(hit, analytic)
    assert torch.allclose(t[hit], (-b - disc.clamp(min=0).sqrt())[hit], atol=1e-5)
    assert (steps[~hit] > 0).all()


def test_sphere_trace_step_semantics():
    t, hit = I.sphere_trace_step(torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64),
                                 torch.tensor([0.5, 1e-4, 1e-3], dtype=torch.float64), 1e-3, 0.5)
    assert t.tolist() == pytest.approx([0.25, 1.0, 2.0005], abs=1e-12)
    assert hit.tolist() == [False, True, False]                  # u = epsilon is not a hit


def test_render_udf_of_a_sphere():
    cam = I.Camera(position=(0, 0, 2.0), look_at=(0, 0, 0), fov=40, width=32, height=32)
    bounds = torch.tensor([[-0.6] * 3, [0.6] * 3])
    r = I.render_udf(sphere_udf(0.4), cam, bounds, epsilon=1e-4, step_scale=1.0, max_steps=200)
    o, d = I.camera_rays(cam)
    b = (o * d).sum(-1)
    disc = b ** 2 - (o * o).sum(-1) + 0.16
    assert (r["hit"].flatten() == (disc > 0)).float().mean() > 0.99
    both = r["hit"].flatten() & (disc > 0)
    assert torch.allclose(r["depth"].flatten()[both], (-b - disc.clamp(min=0).sqrt())[both], atol=1e-3)
    img = r["image"]
    assert img.shape == (32, 32, 3) and (img[~r["hit"]] == 1).all()
    centre, rim = img[16, 16].sum(), img[16, 16 + 7].sum()     # head light: brightest facing the camera
    assert centre > rim


# ---------------------------------------------------------------- function regression

def test_curve_distance_matches_brute_force():
    curve = I.curve_points("spiral", 300)
    p = 2 * torch.rand(100, 2, generator=torch.Generator().manual_seed(6)) - 1
    ours = I.curve_distance(p, curve).double()
    a, b = curve[:-1].double(), curve[1:].double()
    ab = b - a
    s = (((p.double()[:, None] - a) * ab).sum(-1) / (ab * ab).sum(-1)).clamp(0, 1)
    brute = (p.double()[:, None] - a - s[..., None] * ab).norm(dim=-1).min(1).values
    assert torch.allclose(ours, brute, atol=1e-6)
    with pytest.raises(ValueError, match="non-empty"):
        I.curve_distance(torch.zeros(0, 2), curve)


def test_curve_from_udf_finds_both_branches_of_a_circle():
    circle = lambda p: (p.norm(dim=-1) - 0.7).abs()  # noqa: E731
    xs = torch.tensor([-0.5, 0.0, 0.3])
    pts = I.curve_from_udf(circle, xs, epsilon=1e-4, max_steps=500, step_scale=1.0)
    for x in xs.tolist():
        ys = sorted(pts[pts[:, 0] == x][:, 1].tolist())
        expect = math.sqrt(0.49 - x * x)
        assert len(ys) == 2
        assert ys[0] == pytest.approx(-expect, abs=1e-3) and ys[1] == pytest.approx(expect, abs=1e-3)


# ---------------------------------------------------------------- garments

def test_open_garment_sits_at_the_offset_outside_the_body():
    from vatutor.body import BodyModel
    body = BodyModel()
    v, f = G.garment("shirt", offset=0.008)
    assert len(G.boundary_edges(f)) > 50                         # open: neck, hem, sleeves
    d = geo.signed_distance(v[::10], body.v_template, body.faces)
    assert (d > 0).all() and abs(float(d.median()) - 0.008) < 0.002
    tm = trimesh.Trimesh(v.numpy(), f.numpy(), process=False)
    assert len(tm.split(only_watertight=False)) == 1 and not tm.is_watertight


def test_closed_garment_is_a_watertight_shell():
    v, f = G.garment("shirt", closed=True, thickness=0.004)
    tm = trimesh.Trimesh(v.numpy(), f.numpy(), process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    area = trimesh.Trimesh(*[x.numpy() for x in G.garment("shirt")], process=False).area
    assert tm.volume == pytest.approx(area * 0.004, rel=0.1)
    assert len(G.boundary_edges(f)) == 0


def test_garment_from_body_is_batched_and_checks_inputs():
    from vatutor.body import BodyModel
    from vatutor.poses import named_pose
    body = BodyModel()
    pose = torch.cat([named_pose("rest"), named_pose("sitting")])
    posed = body(pose=pose).vertices
    vb, fb = G.garment_from_body(posed, body.faces, "shorts")
    v1, f1 = G.garment("shorts", pose=named_pose("sitting"))
    assert vb.shape[0] == 2 and torch.equal(fb, f1)
    assert torch.allclose(vb[1], v1, atol=1e-5)
    ids, faces = G.garment_region("shorts")
    assert vb.shape[1] == len(ids) and int(faces.max()) == len(ids) - 1
    with pytest.raises(ValueError, match="kind"):
        G.garment("hat")
    with pytest.raises(ValueError, match="body_vertices"):
        G.garment_from_body(posed[:, :100], body.faces)


# ---------------------------------------------------------------- claims

@pytest.fixture(scope="module")
def open_surface():
    torch.manual_seed(0)
    return E1.open_surface_claim("shirt", seed=0, progress=False)


def test_claim_udf_chamfer_below_occupancy_on_open_garment(open_surface):
    udf = open_surface.table["UDF (dense points)"]
    occ = open_surface.table["occupancy (marching cubes)"]
    assert udf["chamfer_l1_mm"] < occ["chamfer_l1_mm"]
    # the occupancy closes the holes: surface that is not on the garment
    assert udf["precision_1cm"] > occ["precision_1cm"]
    assert udf["chamfer_l2_mm2"] < occ["chamfer_l2_mm2"]


def test_claim_projected_points_within_2mm(open_surface):
    assert open_surface.median_projected_mm < 2.0
    v, f = open_surface.garment
    d = geo.unsigned_distance(open_surface.cloud[::50], v, f)         # independent recomputation
    assert 1000 * float(d.median()) < 2.0


def test_claim_udf_regresses_a_multivalued_curve():
    out = E1.function_regression_claim("spiral", seed=0, steps=300, progress=False)
    assert out["UDF"]["chamfer_l1"] < 0.25 * out["regression"]["chamfer_l1"]
    assert len(out["udf_points"]) > 400                                   # several y per x


def test_fit_inputs_are_checked():
    box = torch.tensor([[-1.0] * 3, [1.0] * 3])
    with pytest.raises(ValueError, match="non-empty"):
        I.fit_udf(torch.zeros(0, 3), torch.zeros(0), box, steps=1, progress=False)
    with pytest.raises(ValueError, match="labels"):
        I.fit_occupancy(torch.zeros(10, 3), torch.zeros(9), box, steps=1, progress=False)
