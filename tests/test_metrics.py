import numpy as np
import pytest
import torch
import trimesh

from vatutor import geometry as G
from vatutor import metrics as M


def brute_nn(a, b):
    return torch.cdist(a.double(), b.double()).min(1).values


def test_iou_against_sets():
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(5, 1000, generator=g) > 0.5, torch.rand(5, 1000, generator=g) > 0.3
    expected = [(x & y).sum().item() / (x | y).sum().item() for x, y in zip(a, b)]
    np.testing.assert_allclose(M.iou(a, b), expected)
    assert M.iou(torch.tensor([0.7, 0.2]), torch.tensor([0.9, 0.6])) == pytest.approx(0.5)
    assert M.iou(torch.zeros(3, dtype=bool), torch.zeros(3, dtype=bool)) == 1
    with pytest.raises(ValueError, match="same shape"):
        M.iou(torch.zeros(3), torch.zeros(4))


def test_chamfer_and_fscore_match_brute_force():
    g = torch.Generator().manual_seed(1)
    a, b = torch.rand(300, 3, generator=g), torch.rand(200, 3, generator=g)
    dab, dba = brute_nn(a, b), brute_nn(b, a)
    c = M.chamfer(a, b)
    assert c["accuracy"] == pytest.approx(float(dab.mean()))
    assert c["completeness"] == pytest.approx(float(dba.mean()))
    assert c["chamfer_l1"] == pytest.approx(float(dab.mean() + dba.mean()) / 2)
    assert c["chamfer_l2"] == pytest.approx(float((dab ** 2).mean() + (dba ** 2).mean()) / 2)
    f = M.fscore(a, b, tau=0.05)
    p, r = float((dab < 0.05).double().mean()), float((dba < 0.05).double().mean())
    assert f["precision"] == pytest.approx(p) and f["recall"] == pytest.approx(r)
    assert f["fscore"] == pytest.approx(2 * p * r / (p + r))


def test_normal_consistency():
    g = torch.Generator().manual_seed(2)
    p = torch.rand(100, 3, generator=g)
    n = torch.nn.functional.normalize(torch.randn(100, 3, generator=g), dim=1)
    assert M.normal_consistency(p, n, p, -n) == pytest.approx(1.0)    # orientation-free
    perp = torch.nn.functional.normalize(torch.linalg.cross(n, torch.randn(100, 3, generator=g)), dim=1)
    assert M.normal_consistency(p, n, p, perp) == pytest.approx(0.0, abs=1e-6)


def test_mesh_metrics_of_two_spheres():
    s1 = trimesh.creation.icosphere(4, radius=0.1)
    s2 = trimesh.creation.icosphere(4, radius=0.11)
    t = lambda m: (torch.tensor(m.vertices, dtype=torch.float32), torch.tensor(m.faces))  # noqa: E731
    same = M.mesh_metrics(*t(s1), *t(s1), n=20000)   # only the sampling floor (~1 mm) remains
    assert same["chamfer_l1"] < 1.5e-3 and same["fscore"] > 0.99 and same["normal_consistency"] > 0.99
    off = M.mesh_metrics(*t(s1), *t(s2), n=20000, tau=0.005)
    assert off["chamfer_l1"] == pytest.approx(0.01, abs=1.5e-3)
    assert off["fscore"] < 0.2 and off["normal_consistency"] > 0.99
    # point-to-surface against trimesh
    pts = G.sample_surface(*t(s2), 1000, seed=0)[0]
    _, d, _ = trimesh.proximity.closest_point(s1, pts.numpy())
    assert M.point_to_surface(pts, *t(s1)) == pytest.approx(float(d.mean()), abs=1e-6)


def test_occupancy_iou_of_exact_and_shrunk_sphere():
    s = trimesh.creation.icosphere(4, radius=0.5)
    V, F = torch.tensor(s.vertices, dtype=torch.float32), torch.tensor(s.faces)
    exact = M.occupancy_iou(lambda p: p.norm(dim=1) < 0.5, V, F, n=20000)
    assert exact["iou_uniform"] > 0.98 and exact["iou_near"] > 0.9
    small = M.occupancy_iou(lambda p: p.norm(dim=1) < 0.45, V, F, n=20000)
    assert small["iou_uniform"] < exact["iou_uniform"] and small["iou_near"] < 0.7


def test_surface_distance_has_a_direction():
    """Scan -> reconstruction ignores surface the reconstruction adds; the other way sees it."""
    box = trimesh.creation.box((0.2, 0.2, 0.2))
    extra = trimesh.util.concatenate([box, trimesh.creation.box((0.05, 0.05, 0.05)).apply_translation((0.5, 0, 0))])
    t = lambda m: (torch.tensor(m.vertices, dtype=torch.float32), torch.tensor(m.faces))  # noqa: E731
    scan, recon = t(box), t(extra)           # the reconstruction has a stray blob 0.4 m away
    to_recon = M.surface_distance(*recon, *scan, n=4000, direction="scan_to_reconstruction")
    to_scan = M.surface_distance(*recon, *scan, n=4000, direction="reconstruction_to_scan")
    assert to_recon < 1e-6 < 0.01 < to_scan
    with pytest.raises(ValueError, match="direction: expected one of"):
        M.surface_distance(*recon, *scan, direction="both")
