"""Exercises of lecture 07: generative avatars (gDNA and SMPLicit in miniature)."""
from __future__ import annotations

import numpy as np
import torch

from ..body import BodyModel
from ..generative import gan_losses, gaussian_codes, generate_occupancy, shape_warp
from ..poses import named_pose
from ..smplicit import marker_distances
from ._core import Case, Exercise, seeded as _g


# ---------------------------------------------------------------- 07.gaussian_codes

def _codes(S, D, seed, dtype=torch.float32):
    g = _g(seed)
    mix = torch.randn(D, D, generator=g, dtype=dtype)
    return torch.randn(S, D, generator=g, dtype=dtype) @ mix + torch.randn(D, generator=g, dtype=dtype)


def _gauss_cases():
    return [
        Case("12 codes of size 4", (_codes(12, 4, 1), torch.randn(5, 4, generator=_g(2))),
             note="(S=12, D=4) trained codes, (M=5, D=4) draws"),
        Case("eps = 0 gives the mean", (_codes(6, 3, 3), torch.zeros(2, 3)), note="(S=6, D=3), (M=2, D=3)"),
        Case("fewer codes than dimensions", (_codes(3, 5, 10), torch.randn(4, 5, generator=_g(11))),
             note="(S=3, D=5): Sigma has rank 2, only the ridge keeps it positive definite"),
        Case("ridge 0.1", (_codes(8, 3, 12), torch.randn(3, 3, generator=_g(13))), kwargs={"ridge": 0.1},
             note="the ridge argument: Sigma + 0.1 I"),
    ]


def _gauss_hidden():
    return [
        Case("float64, more codes than dimensions", (_codes(40, 8, 4, torch.float64),
                                                    torch.randn(7, 8, generator=_g(5), dtype=torch.float64))),
        Case("two codes (rank one, the ridge keeps it invertible)", (_codes(2, 5, 6), torch.randn(3, 5, generator=_g(7)))),
        Case("ridge argument", (_codes(10, 3, 8), torch.randn(4, 3, generator=_g(9))), kwargs={"ridge": 0.1}),
    ]


# ---------------------------------------------------------------- 07.shape_warp

def _warp_args(N, V, seed, dtype=torch.float32):
    g = _g(seed)
    verts = torch.rand(V, 3, generator=g, dtype=dtype)
    offsets = 0.05 * torch.randn(V, 3, generator=g, dtype=dtype)
    pts = torch.rand(N, 3, generator=g, dtype=dtype)
    return pts, verts, offsets


def _body_warp():
    body = BodyModel()
    star = named_pose("star")
    betas = torch.tensor([[0.6, 0.3, 0.0, 1.0, 0.12, 1.0]])
    v = body(betas, star).vertices[0][::10]
    v0 = body(None, star).vertices[0][::10]
    pts = v[::7] + 0.02 * torch.randn(len(v[::7]), 3, generator=_g(30))
    return pts, v, v - v0


def _warp_cases():
    pts, v, off = _warp_args(4, 10, 10)
    return [
        Case("4 points, 10 vertices", (pts, v, off), note="(N=4, 3), (V=10, 3), (V=10, 3), k=4"),
        Case("a point on a vertex", (v[:3].clone(), v, off),
             note="a point at a vertex moves by (almost exactly) that vertex's offset"),
        Case("k = 1", _warp_args(20, 30, 11), kwargs={"k": 1}, note="the nearest vertex only"),
    ]


def _warp_hidden():
    return [
        Case("course body, a held-out shape", _body_warp()),
        Case("float64, k = 8", _warp_args(50, 100, 12, torch.float64), kwargs={"k": 8}),
        Case("k = V", _warp_args(6, 5, 13), kwargs={"k": 5}),
    ]


# ---------------------------------------------------------------- 07.gan_losses

def _logits(shape, seed, scale=2.0, dtype=torch.float32):
    return scale * torch.randn(*shape, generator=_g(seed), dtype=dtype)


def _gan_cases():
    return [
        Case("8 patches", (_logits((8,), 20), _logits((8,), 21)), grad_args=(0, 1),
             note="(8,) real and (8,) fake logits, with gradients"),
        Case("confident discriminator", (torch.tensor([6.0, 8.0]), torch.tensor([-7.0, -9.0])), grad_args=(1,),
             note="the generator's loss must still give a gradient (non-saturating)"),
        Case("logits of +-200 (no overflow)", (torch.tensor([200.0, -200.0, 3.0]), torch.tensor([-200.0, 200.0, -3.0])),
             grad_args=(0, 1), note="softplus, not log(sigmoid): finite values and gradients"),
        Case("different counts and shapes", (_logits((2, 3), 28), _logits((5,), 29)), grad_args=(0, 1),
             note="(2, 3) real and (5,) fake logits: each mean over its own samples"),
    ]


def _gan_hidden():
    return [
        Case("large logits (no overflow)", (_logits((30,), 22, 60.0), _logits((30,), 23, 60.0)), grad_args=(0, 1)),
        Case("different counts, 2-D", (_logits((4, 3), 24), _logits((5, 2), 25)), grad_args=(0, 1)),
        Case("float64", (_logits((16,), 26, dtype=torch.float64), _logits((16,), 27, dtype=torch.float64))),
    ]


def _g_not_saturated(case, outputs):
    if case.name != "confident discriminator":
        return None
    if outputs[1].astype(np.float64) < 1.0:
        return ("with D(fake) very negative the generator's loss should be large (-log sigmoid(D(fake))); "
                "yours is small: that is the saturating log(1 - sigmoid(D(fake)))")
    return None


# ---------------------------------------------------------------- 07.marker_distances

def _marker_cases():
    g = _g(40)
    return [Case("5 points, 3 markers", (torch.randn(5, 3, generator=g), torch.randn(3, 3, generator=g)),
                 note="(N=5, 3), (K=3, 3) -> (5, 3)"),
            Case("a point on a marker", (torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 4.0]])),
                 note="distance 0 and 1")]


def _marker_hidden():
    g = _g(41)
    return [Case("float64, 64 markers", (torch.randn(300, 3, generator=g, dtype=torch.float64),
                                         torch.randn(64, 3, generator=g, dtype=torch.float64))),
            Case("far points", (1e3 * torch.randn(4, 3, generator=g), torch.randn(7, 3, generator=g)))]


# ---------------------------------------------------------------- 07.generate_occupancy (capstone)

def _network(D, H, F, seed, dtype=torch.float32):
    g = _g(seed)
    d_in = 33 + D
    r = lambda *s: torch.randn(*s, generator=g, dtype=dtype) / s[-1] ** 0.5  # noqa: E731
    return (r(H, d_in), 0.1 * torch.randn(H, generator=g, dtype=dtype), r(H, H),
            0.1 * torch.randn(H, generator=g, dtype=dtype), r(1 + F, H), 0.1 * torch.randn(1 + F, generator=g, dtype=dtype))


def _generate_args(S, D, M, N, V, H, F, seed, dtype=torch.float32):
    codes = _codes(S, D, seed, dtype)
    eps = torch.randn(M, D, generator=_g(seed + 1), dtype=dtype)
    pts, verts, off = _warp_args(N, V, seed + 2, dtype)
    return (codes, eps, pts, verts, off) + _network(D, H, F, seed + 3, dtype)


def _generate_cases():
    return [
        Case("3 people, 6 points", _generate_args(8, 4, 3, 6, 20, 16, 2, 50),
             note="codes (S=8, D=4), eps (M=3, 4), points (N=6, 3), vertices/offsets (V=20, 3), "
                  "H=16 hidden, F=2 features -> (3, 6)"),
        Case("one person", _generate_args(5, 2, 1, 30, 40, 8, 0, 51), note="M=1, D=2, no features (F=0)"),
        Case("k = 3", _generate_args(6, 3, 2, 10, 20, 8, 1, 55), kwargs={"k": 3},
             note="the k argument goes to shape_warp"),
    ]


def _generate_hidden():
    return [
        Case("float64, bigger", _generate_args(12, 8, 6, 200, 300, 32, 8, 52, torch.float64)),
        Case("eps = 0 (the mean person)", tuple(
            torch.zeros_like(a) if i == 1 else a for i, a in enumerate(_generate_args(6, 3, 2, 10, 15, 8, 1, 53)))),
        Case("k = 2", _generate_args(4, 3, 2, 12, 25, 8, 1, 54), kwargs={"k": 2}),
    ]


def _in_unit_interval(case, outputs):
    o = outputs[0]
    if np.isfinite(o).all() and (o.min() < 0 or o.max() > 1):
        return f"occupancy must lie in [0, 1] (a sigmoid of the logit); yours spans [{o.min():.3g}, {o.max():.3g}]"
    return None


EXERCISES = [
    Exercise("07.gaussian_codes", 2, "gaussian_codes", gaussian_codes, _gauss_cases, _gauss_hidden,
             atol=1e-5, rtol=1e-4,
             description="Fit N(mu, Sigma + ridge I) to trained codes and draw z = mu + L eps."),
    Exercise("07.shape_warp", 3, "shape_warp", shape_warp, _warp_cases, _warp_hidden, atol=1e-5, rtol=1e-4,
             description="gDNA's shape warp in miniature: subtract the inverse-distance blend of the k nearest "
                         "vertices' shape offsets."),
    Exercise("07.gan_losses", 2, "gan_losses", gan_losses, _gan_cases, _gan_hidden, atol=1e-5, rtol=1e-4,
             properties=(_g_not_saturated,), outputs=("L_D", "L_G"),
             description="The non-saturating GAN losses of the discriminator and the generator."),
    Exercise("07.marker_distances", 1, "marker_distances", marker_distances, _marker_cases, _marker_hidden,
             atol=1e-4, rtol=1e-5, description="SMPLicit's body-relative input: distances to the markers."),
    Exercise("07.generate_occupancy", 5, "generate_occupancy", generate_occupancy, _generate_cases,
             _generate_hidden, atol=1e-5, rtol=1e-4, properties=(_in_unit_interval,), time_limit=20.0,
             description="Capstone: sample codes, warp points to the template, decode occupancy."),
]
