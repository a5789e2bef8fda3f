"""Exercises of lecture 08: point-based clothing (UV position maps, local frames, POP losses)."""
from __future__ import annotations

import numpy as np
import torch

from ..body import load, rodrigues
from ..pop import barycentric_lookup, decode_points, local_to_world, point_to_plane, scale_frames
from ._core import Case, Exercise, seeded as _g


def _bary(n, seed, dtype=torch.float32):
    """(n, 3) random barycentric coordinates (non-negative, rows sum to 1)."""
    r = torch.rand(n, 3, generator=_g(seed), dtype=torch.float64) + 1e-3
    return (r / r.sum(1, keepdim=True)).to(dtype)


def _random_mesh(V, F, seed, dtype=torch.float32):
    g = _g(seed)
    faces = torch.stack([torch.randperm(V, generator=g)[:3] for _ in range(F)])   # no repeated corner
    return torch.randn(V, 3, generator=g, dtype=dtype), faces


# ---------------------------------------------------------------- 08.barycentric_lookup

def _body_texels(n, seed):
    """n texels of the body's 32 x 32 UV position map: face indices and barycentric coordinates."""
    from ..pop import uv_rasterize
    a = load()
    r = uv_rasterize(torch.as_tensor(a.uv), torch.as_tensor(a.uv_faces), 32)
    face, bary = r.face[r.mask], r.bary[r.mask]
    pick = torch.randperm(len(face), generator=_g(seed))[:n]
    return face[pick], bary[pick]


def _lookup_cases():
    g = _g(0)
    v, f = _random_mesh(10, 6, 1)
    a = load()
    face, bary = _body_texels(200, 2)
    verts = torch.as_tensor(a.vertices)
    return [
        Case("one triangle", (torch.eye(3), torch.tensor([[0, 1, 2]]), torch.zeros(3, dtype=torch.long),
                              torch.eye(3)), note="bary = corners: the corner values come back"),
        Case("random mesh, 3 channels", (v, f, torch.randint(0, 6, (20,), generator=g), _bary(20, 3)),
             grad_args=(0, 3), note="values (10, 3), 20 points, with gradients"),
        Case("batched values", (torch.randn(2, 10, 5, generator=g), f, torch.randint(0, 6, (7,), generator=g),
                                _bary(7, 4)), note="values (2, 10, 5) -> (2, 7, 5)"),
        Case("body posmap texels", (verts, torch.as_tensor(a.faces), face, bary),
             note="200 texels of a 32 x 32 posmap of the course body"),
    ]


def _lookup_hidden():
    g = _g(10)
    v, f = _random_mesh(50, 40, 11, torch.float64)
    a = load()
    face, bary = _body_texels(500, 12)
    w = torch.as_tensor(a.weights)
    return [
        Case("float64", (v, f, torch.randint(0, 40, (30,), generator=g), _bary(30, 13, torch.float64)),
             grad_args=(0, 3)),
        Case("skinning weights at texels", (w, torch.as_tensor(a.faces), face, bary)),
        Case("batch of 3 posed bodies", (torch.randn(3, 50, 3, generator=g, dtype=torch.float64), f,
                                         torch.randint(0, 40, (9,), generator=g),
                                         _bary(9, 14, torch.float64)), grad_args=(0,)),
    ]


# ---------------------------------------------------------------- 08.scale_frames

def _frames_cases():
    g = _g(20)
    v, f = _random_mesh(12, 8, 21)
    flat = torch.tensor([[[0.0, 0, 0], [2, 0, 0], [0, 3, 0]]])
    a = load()
    idx = torch.randperm(len(a.faces), generator=g)[:300]
    return [
        Case("a triangle in the xy plane", (flat, torch.tensor([[0, 1, 2]]), torch.tensor([0])),
             note="t = x, n = z, so T = I"),
        Case("random triangles", (v[None], f, torch.arange(8)), note="8 triangles, 1 pose"),
        Case("batch of 2 poses", (torch.randn(2, 12, 3, generator=g), f, torch.tensor([0, 3, 3, 7])),
             grad_args=(0,), note="(2, 12, 3) vertices, 4 points"),
        Case("course body", (torch.as_tensor(a.vertices)[None], torch.as_tensor(a.faces), idx),
             note="300 faces of the body"),
    ]


def _frames_hidden():
    g = _g(22)
    v, f = _random_mesh(30, 25, 23, torch.float64)
    return [
        Case("float64 batch", (torch.stack([v, 2 * v + 1]), f, torch.randint(0, 25, (40,), generator=g)),
             grad_args=(0,)),
        Case("rotated triangle", ((torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]) @
                                   rodrigues(torch.tensor([0.3, -1.2, 0.5])).T)[None],
                                  torch.tensor([[0, 1, 2]]), torch.tensor([0, 0]))),
    ]


def _are_rotations(case, outputs):
    T = outputs[0].astype(np.float64)
    err = np.abs(np.swapaxes(T, -1, -2) @ T - np.eye(3)).max() if T.size else 0.0
    if err > 1e-4:
        return f"the frames are not orthonormal: |T^T T - I| reaches {err:.2g}"
    det = np.linalg.det(T)
    if (det < 0).any():
        return "some frames are reflections (det T = -1): use n x t, not t x n, for the second axis"
    return None


# ---------------------------------------------------------------- 08.local_to_world

def _l2w_cases():
    g = _g(30)
    R = rodrigues(torch.randn(2, 50, 3, generator=g))
    return [
        Case("identity frames", (torch.eye(3).expand(1, 4, 3, 3).clone(), torch.randn(1, 4, 3, generator=g),
                                 torch.zeros(1, 4, 3)), note="T = I, p = 0: x = r"),
        Case("rotations and offsets", (R, 0.02 * torch.randn(2, 50, 3, generator=g), torch.randn(2, 50, 3, generator=g)),
             grad_args=(0, 1, 2), note="(2, 50) points, with gradients"),
    ]


def _l2w_hidden():
    g = _g(31)
    M = torch.randn(3, 20, 3, 3, generator=g, dtype=torch.float64)
    return [
        Case("general 3x3 frames", (M, torch.randn(3, 20, 3, generator=g, dtype=torch.float64),
                                    torch.randn(3, 20, 3, generator=g, dtype=torch.float64)), grad_args=(0, 1, 2)),
        Case("one point", (rodrigues(torch.tensor([[[0.0, 0.0, 1.5]]])), torch.tensor([[[0.01, 0.0, 0.0]]]),
                           torch.tensor([[[0.0, 1.0, 0.0]]]))),
    ]


# ---------------------------------------------------------------- 08.point_to_plane

def _p2p_case(name, B, N, M, seed, dtype=torch.float32, note=""):
    g = _g(seed)
    scan = torch.randn(B, M, 3, generator=g, dtype=dtype)
    normals = torch.nn.functional.normalize(torch.randn(B, M, 3, generator=g, dtype=dtype), dim=-1)
    points = torch.randn(B, N, 3, generator=g, dtype=dtype)
    nearest = torch.randint(0, M, (B, N), generator=g)
    return Case(name, (points, scan, normals, nearest), grad_args=(0,), note=note)


def _p2p_cases():
    scan = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    normals = torch.tensor([[[0.0, 0, 1], [0, 0, 1]]])
    pts = torch.tensor([[[0.3, 0.2, 0.5], [1.0, -4.0, -0.1]]])
    return [
        Case("a plane z = 0", (pts, scan, normals, torch.tensor([[0, 1]])),
             note="sliding in x, y is free: the loss is (0.5^2 + 0.1^2) / 2"),
        _p2p_case("random, batch of 2", 2, 40, 30, 41, note="points (2, 40, 3), scan (2, 30, 3), with gradient"),
    ]


def _p2p_hidden():
    return [_p2p_case("float64", 3, 100, 64, 42, torch.float64),
            _p2p_case("one point", 1, 1, 5, 43)]


# ---------------------------------------------------------------- 08.decode_points (capstone)

def _posed_body(pose_names, dtype=torch.float32):
    """The course body in poses of poses.split("train") (indices): vertices (B, V, 3), transforms (B, J, 4, 4)."""
    from ..body import default_body
    from ..poses import split
    body = default_body()
    out = body(pose=split("train", 6)[list(pose_names)])
    return out.vertices.to(dtype), out.transforms.to(dtype), body


def _decode_args(pose_names, n, seed, dtype=torch.float32, lbs=True):
    V, T, body = _posed_body(pose_names, dtype)
    face, bary = _body_texels(n, seed)
    r = 0.02 * torch.randn(len(pose_names), n, 3, generator=_g(seed + 1), dtype=dtype)
    args = (V, body.faces, face, bary.to(dtype), r)
    return (args + (body.lbs_weights.to(dtype), T)) if lbs else args


def _decode_cases():
    zero = list(_decode_args([1], 50, 62))
    zero[4] = torch.zeros_like(zero[4])
    return [
        Case("POP frames, two poses", _decode_args([2, 4], 200, 60),
             note="the course body in two poses (B=2): 200 texels, residuals of about 2 cm, lbs_weights and "
                  "transforms given"),
        Case("SCALE frames, two poses", _decode_args([0, 3], 150, 61, lbs=False), grad_args=(4,),
             note="transforms not given: the triangle frames; with the gradient w.r.t. residuals"),
        Case("zero residuals", tuple(zero), note="r = 0: the points are the body points p_i"),
        Case("one sample", _decode_args([3], 1, 68), note="N = 1 (POP frames): shapes (1, 1, 3), nothing squeezed"),
    ]


def _decode_hidden():
    g = _g(63)
    v, f = _random_mesh(30, 20, 64, torch.float64)
    one = list(_decode_args([4], 1, 65))
    return [
        Case("float64, POP frames, two poses", _decode_args([1, 5], 300, 66, torch.float64), grad_args=(4,)),
        Case("SCALE frames on a random mesh", (torch.stack([v, 1.5 * v]), f, torch.randint(0, 20, (25,), generator=g),
                                               _bary(25, 67, torch.float64),
                                               0.1 * torch.randn(2, 25, 3, generator=g, dtype=torch.float64))),
        Case("one sample", tuple(one)),
    ]


EXERCISES = [
    Exercise(name="08.barycentric_lookup", points=2, function="barycentric_lookup", reference=barycentric_lookup,
             cases=_lookup_cases,
             hidden_cases=_lookup_hidden, atol=1e-5, rtol=1e-4,
             description="Values at surface points from per-vertex values: the posmap texel lookup."),
    Exercise(name="08.scale_frames", points=2, function="scale_frames", reference=scale_frames,
             cases=_frames_cases, hidden_cases=_frames_hidden,
             atol=1e-5, rtol=1e-4, properties=(_are_rotations,),
             description="SCALE's local frame [t, n x t, n] of the triangle under each point."),
    Exercise(name="08.local_to_world", points=2, function="local_to_world", reference=local_to_world,
             cases=_l2w_cases, hidden_cases=_l2w_hidden,
             atol=1e-5, rtol=1e-4, description="x_i = T_i r_i + p_i for batches of points."),
    Exercise(name="08.point_to_plane", points=2, function="point_to_plane", reference=point_to_plane,
             cases=_p2p_cases, hidden_cases=_p2p_hidden,
             atol=1e-5, rtol=1e-4,
             description="mean_i ((x_i - y_j(i)) . n_j(i))^2 with the nearest indices given."),
    Exercise(name="08.decode_points", points=4, function="decode_points", reference=decode_points,
             cases=_decode_cases, hidden_cases=_decode_hidden, atol=1e-5, rtol=1e-4, time_limit=20.0,
             description="Capstone: POP's decoding step x = T r + p at body-surface samples, with POP's LBS "
                         "frames or SCALE's triangle frames, built from your earlier functions."),
]
