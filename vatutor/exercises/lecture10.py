"""Exercises of lecture 10: UNIF's soft minimum, limit losses and adjacent part seaming."""
from __future__ import annotations

import numpy as np
import torch

from ..seaming import seam_local_points, seam_weights
from ..unif import limit_losses, soft_min
from ._core import Case, Exercise, seeded as _g


# ---------------------------------------------------------------- 10.soft_min

def _soft_cases():
    g = _g(0)
    return [
        Case("two equal parts", (torch.tensor([[0.0, 0.0], [0.02, 0.02]]),),
             note="f_a = f_b: f = f_a - log(2)/k"),
        Case("13 parts, a batch", (0.1 * torch.randn(2, 40, 13, generator=g),), grad_args=(0,),
             note="(B=2, N=40, K=13), k = 100, with gradient"),
        Case("softer", (0.1 * torch.randn(30, 5, generator=g), 10.0), grad_args=(0,), note="k = 10"),
        Case("metres away, k = 1000", (torch.rand(6, 4, generator=g) * 8 - 4, 1000.0), grad_args=(0,),
             note="values of +-4 m: exp(-k f) alone overflows; no inf or NaN in value or gradient"),
    ]


def _soft_hidden():
    g = _g(1)
    return [
        Case("float64", (0.1 * torch.randn(4, 9, 6, generator=g, dtype=torch.float64),), grad_args=(0,)),
        Case("one part", (torch.randn(20, 1, generator=g),), note="K = 1: the part itself"),
        Case("far away", (torch.rand(8, 13, generator=g) * 20 - 10, 1000.0),
             note="values of +-10 m with k = 1000: no overflow"),
    ]


def _below_min(case, outputs):
    f = np.asarray(case.args[0], np.float64)
    if outputs[0].shape != f.shape[:-1]:
        return None
    if (outputs[0] > f.min(-1) + 1e-5).any():
        return "the soft minimum exceeds min_p f_p somewhere: -(1/k) log sum exp(-k f) never does"
    return None


# ---------------------------------------------------------------- 10.limit_losses

def _limit_cases():
    g = _g(10)
    n = torch.nn.functional.normalize(torch.randn(3, 24, 3, generator=g), dim=-1)
    return [
        Case("one frame, two pairs", (torch.tensor([[0.01, -0.03]]), torch.tensor([[[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]]),
                                      torch.tensor([[[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]]])),
             note="L_lim = 0.02; L_sec = (0 + sqrt 2) / 2"),
        Case("3 frames, 24 pairs", (0.05 * torch.randn(3, 24, generator=g), torch.randn(3, 24, 3, generator=g), n),
             grad_args=(0, 1), note="with gradients"),
    ]


def _limit_hidden():
    g = _g(11)
    n = torch.nn.functional.normalize(torch.randn(5, 7, 3, generator=g, dtype=torch.float64), dim=-1)
    return [
        Case("float64", (torch.randn(5, 7, generator=g, dtype=torch.float64),
                         torch.randn(5, 7, 3, generator=g, dtype=torch.float64), n), grad_args=(0, 1)),
        Case("zero gradients", (torch.zeros(2, 4), torch.zeros(2, 4, 3),
                                torch.nn.functional.normalize(torch.randn(2, 4, 3, generator=g), dim=-1)),
             note="L_sec = mean |n| = 1 (a norm per pair, not a squared error)"),
    ]


# ---------------------------------------------------------------- 10.seam_weights

def _weights_args(shape, E, seed, dtype=torch.float32, alpha=5.0):
    g = _g(seed)
    pts = 0.2 * torch.randn(*shape, E, 3, generator=g, dtype=dtype)
    Q = 0.1 * torch.randn(E, 3, generator=g, dtype=dtype)
    Bs = Q + 0.2 * torch.nn.functional.normalize(torch.randn(E, 3, generator=g, dtype=dtype), dim=-1)
    A = Q + 0.25 * torch.nn.functional.normalize(torch.randn(E, 3, generator=g, dtype=dtype), dim=-1)
    a = alpha * (0.5 + torch.rand(E, generator=g, dtype=dtype))
    b = 0.3 * torch.randn(E, generator=g, dtype=dtype)
    return pts, Q, Bs, A, a, b


def _weights_cases():
    straight = (torch.tensor([[0.0, 0.0, 0.0], [0.0, -0.1, 0.0], [0.0, 0.1, 0.0]]),
                torch.zeros(3), torch.tensor([0.0, 0.3, 0.0]), torch.tensor([0.0, -0.3, 0.0]),
                torch.tensor(5.0), torch.tensor(0.0))
    return [
        Case("a straight limb", straight,
             note="at the joint w = 1/2; 10 cm towards the neighbour w > 1/2, towards the own bone w < 1/2"),
        Case("24 pairs, broadcast", _weights_args((2, 50), 24, 20), grad_args=(0, 1, 2, 3, 4, 5),
             note="points (2, 50, 24, 3) against per-pair (24, 3) joints and ends; with gradients in "
                  "every argument"),
    ]


def _weights_hidden():
    return [
        Case("float64", _weights_args((30,), 6, 21, torch.float64), grad_args=(0, 1, 2, 3, 4, 5)),
        Case("sharp", _weights_args((10,), 4, 22, alpha=200.0), note="alpha = 200"),
    ]


# ---------------------------------------------------------------- 10.seam_local_points

def _seam_args(B, N, K, pairs, seed, dtype=torch.float32, angle=1.0):
    g = _g(seed)
    E = len(pairs)
    local = 0.3 * torch.randn(B, N, K, 3, generator=g, dtype=dtype)
    Q = 0.1 * torch.randn(E, 3, generator=g, dtype=dtype)
    Bs = Q + 0.2 * torch.nn.functional.normalize(torch.randn(E, 3, generator=g, dtype=dtype), dim=-1)
    A = Q + 0.25 * torch.nn.functional.normalize(torch.randn(B, E, 3, generator=g, dtype=dtype), dim=-1)
    rot = angle * torch.randn(B, E, 3, generator=g, dtype=dtype)
    a = 5 * (0.5 + torch.rand(E, generator=g, dtype=dtype))
    b = 0.3 * torch.randn(E, generator=g, dtype=dtype)
    return (local, torch.as_tensor(pairs, dtype=torch.long), Q, Bs, A, rot, a, b)


def _body_seam_case():
    """Posed points of the course body in the frames of a fresh UNIF model, with its pair geometry."""
    from ..body import BodyModel
    from ..poses import split
    from ..unif import UNIF
    body = BodyModel()
    model = UNIF(body)
    with torch.no_grad():
        out = body(pose=split("test_ood", 2, seed=4))
        pts = out.vertices[:, ::100].contiguous()
        local = model.local_points(pts, out.transforms, seaming=False)
        ends, rotvecs, _ = model.pair_geometry(out.transforms)
    sp = model.skeleton.pair_self
    return (local, sp.clone(), model.pair_joints.clone(), model.centres[sp].clone(), ends, rotvecs,
            model.alpha.detach().clone(), model.beta.detach().clone())


def _seam_cases():
    still = list(_seam_args(1, 6, 3, [0, 1, 1], 30))
    still[5] = torch.zeros_like(still[5])
    return [
        Case("no rotation", tuple(still), note="theta = 0 at every joint: the points do not move"),
        Case("a chain of 4 parts", _seam_args(2, 30, 4, [0, 1, 1, 2, 2, 3], 31), grad_args=(0, 5, 6, 7),
             note="B=2 poses, 30 points, parts 1 and 2 have two joints each; with gradient"),
        Case("course body", _body_seam_case(), note="posed vertices of the body in UNIF's 13 part frames, 24 pairs"),
    ]


def _seam_hidden():
    return [
        Case("float64", _seam_args(3, 20, 5, [0, 2, 2, 4, 1], 32, torch.float64), grad_args=(0, 5, 6, 7)),
        Case("a part without joints", _seam_args(1, 10, 4, [1, 1], 33),
             note="parts 0, 2, 3 have no pair: unchanged"),
        Case("large rotations", _seam_args(2, 15, 3, [0, 1, 2], 34, angle=1.6), note="angles up to ~170 deg"),
    ]


def _parts_without_pairs_unchanged(case, outputs):
    local, pairs = np.asarray(case.args[0]), np.asarray(case.args[1])
    if outputs[0].shape != local.shape:
        return None
    free = [k for k in range(local.shape[2]) if k not in set(pairs.tolist())]
    if free and np.abs(outputs[0][:, :, free] - local[:, :, free]).max() > 1e-6:
        return "a part without any (part, joint) pair moved: only pairs of a part may move its points"
    return None


EXERCISES = [
    Exercise("10.soft_min", 2, "soft_min", soft_min, _soft_cases, _soft_hidden, atol=1e-5, rtol=1e-4,
             properties=(_below_min,),
             description="UNIF's fusion: f = -(1/k) log sum_p exp(-k f_p), computed stably."),
    Exercise("10.limit_losses", 2, "limit_losses", limit_losses, _limit_cases, _limit_hidden,
             atol=1e-5, rtol=1e-4, outputs=("[L_lim, L_sec]",),
             description="L_lim = mean |d| and L_sec = mean ||grad d - n|| over frames and pairs."),
    Exercise("10.seam_weights", 2, "seam_weights", seam_weights, _weights_cases, _weights_hidden,
             atol=1e-5, rtol=1e-4,
             description="Competing parts: w = sigmoid(alpha (r_n - r_s) + beta) from projection ratios."),
    Exercise("10.seam_local_points", 5, "seam_local_points", seam_local_points, _seam_cases, _seam_hidden,
             atol=1e-5, rtol=1e-4, properties=(_parts_without_pairs_unchanged,),
             description="Adjacent part seaming: x_p + sum_e (R(w_e theta_e)^T (x_p - Q_e) + Q_e - x_p)."),
]
