"""Exercises of lecture 04: articulated occupancy from parts."""
from __future__ import annotations

import numpy as np
import torch

from ..parts import inside_boxes, max_composition, softmax_blend, to_bone_frames
from ._core import Case, Exercise, seeded as _g
from .inputs import random_transforms as _random_transforms


def _body_transforms(n, split="test_ood", seed=3):
    from ..body import BodyModel
    from ..poses import split as pose_split
    with torch.no_grad():
        out = BodyModel()(pose=pose_split(split, n, seed=seed))
    return out.vertices, out.transforms


# ---------------------------------------------------------------- 04.to_bone_frames

def _frames_cases():
    g = _g(0)
    verts, T = _body_transforms(2)
    idx = torch.randperm(verts.shape[1], generator=_g(1))[:200]
    return [
        Case("identity bones", (torch.randn(1, 5, 3, generator=g), torch.eye(4).expand(1, 3, 4, 4).clone()),
             note="all B_b = I: x_b = x for every bone"),
        Case("random rigid bones", (torch.randn(2, 40, 3, generator=g), _random_transforms(2, 5, 2)),
             grad_args=(0, 1), note="(B=2, N=40) points, J=5 bones, with gradient"),
        Case("course body", (verts[:, idx].clone(), T), note="200 posed vertices, 24 bones, 2 poses"),
    ]


def _frames_hidden():
    g = _g(5)
    return [
        Case("float64", (torch.randn(3, 25, 3, generator=g, dtype=torch.float64),
                         _random_transforms(3, 7, 6, torch.float64)), grad_args=(0, 1)),
        Case("one point, many bones", (torch.randn(1, 1, 3, generator=g), _random_transforms(1, 24, 7))),
    ]


def _round_trip(case, outputs):
    """B_b x_b must give back x for every bone."""
    x, T = (np.asarray(a, np.float64) for a in case.args[:2])
    xb = outputs[0].astype(np.float64)
    if xb.shape != x.shape[:2] + (T.shape[1], 3):
        return None
    back = np.einsum("bjik,bnjk->bnji", T[..., :3, :3], xb) + T[:, None, :, :3, 3]
    err = np.abs(back - x[:, :, None]).max() if back.size else 0.0
    if err > 1e-4:
        return f"B_b x_b does not give back x: off by up to {err:.3g}"
    return None


# ---------------------------------------------------------------- 04.max_composition

def _max_cases():
    g = _g(10)
    return [
        Case("three parts", (torch.tensor([[0.1, 0.9, 0.3], [0.7, 0.2, 0.6]]),),
             note="(2, 3): max 0.9 from part 1, 0.7 from part 0"),
        Case("batch of poses", (torch.rand(2, 50, 24, generator=g),), grad_args=(0,),
             note="(B=2, N=50, K=24), with gradient"),
        Case("a single part", (torch.rand(7, 1, generator=g),), note="K = 1: the part itself, index 0"),
        Case("a tie", (torch.tensor([[0.2, 0.8, 0.8], [0.5, 0.5, 0.1]]),),
             note="equal maxima: the lowest part index wins (1, then 0)"),
    ]


def _max_hidden():
    g = _g(11)
    ties = (torch.rand(4, 30, 6, generator=g) > 0.6).float()
    return [
        Case("ties", (ties,), note="0/1 values: the lowest index wins a tie"),
        Case("float64", (torch.rand(3, 4, 9, generator=g, dtype=torch.float64),), grad_args=(0,)),
    ]


# ---------------------------------------------------------------- 04.softmax_blend

def _soft_cases():
    g = _g(20)
    return [
        Case("two equal parts", (torch.tensor([[0.5, 0.5]]),), note="equal weights: O = 0.5"),
        Case("NASA's sharpness", (torch.rand(2, 40, 24, generator=g),), grad_args=(0,),
             note="(2, 40, 24), s = 5, with gradient"),
        Case("sharper", (torch.rand(30, 6, generator=g), 50.0), grad_args=(0,),
             note="s = 50: close to the hard max"),
        Case("s = 200", (torch.rand(8, 24, generator=g), 200.0), grad_args=(0,),
             note="exp(200 o) overflows float32: no inf or NaN allowed"),
    ]


def _soft_hidden():
    g = _g(21)
    return [
        Case("float64, s = 1", (torch.rand(5, 7, generator=g, dtype=torch.float64),), {"sharpness": 1.0},
             grad_args=(0,)),
        Case("very sharp", (torch.rand(10, 24, generator=g), 500.0), note="s = 500: no overflow"),
    ]


def _below_max(case, outputs):
    o = np.asarray(case.args[0], np.float64)
    if outputs[0].shape != o.shape[:-1]:
        return None
    if (outputs[0] > o.max(-1) + 1e-5).any():
        return "the soft blend exceeds max_b o_b somewhere: it is a weighted mean, so it cannot"
    return None


# ---------------------------------------------------------------- 04.inside_boxes

def _boxes(K, seed, dtype=torch.float32):
    g = _g(seed)
    c = torch.randn(K, 3, generator=g, dtype=dtype)
    h = 0.2 + torch.rand(K, 3, generator=g, dtype=dtype)
    return torch.stack([c - h, c + h], 1)


def _box_cases():
    g = _g(30)
    unit = torch.tensor([[[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]])
    return [
        Case("unit box", (torch.tensor([[[0.0, 0.0, 0.0]], [[0.0, 1.5, 0.0]], [[1.0, 1.0, 1.0]]]), unit),
             note="centre inside, (0, 1.5, 0) outside, the corner counts as inside"),
        Case("24 parts", (torch.randn(2, 100, 24, 3, generator=g), _boxes(24, 31)),
             note="local points (2, 100, 24, 3), boxes (24, 2, 3)"),
    ]


def _box_hidden():
    g = _g(32)
    from ..body import BodyModel, load
    from ..parts import part_boxes
    body = BodyModel()
    boxes = part_boxes(body.v_template, torch.as_tensor(load().part_labels), body.num_joints)
    verts, T = _body_transforms(1)
    local = to_bone_frames(verts[:, ::20].contiguous(), T)
    return [
        Case("float64", (torch.randn(50, 5, 3, generator=g, dtype=torch.float64), _boxes(5, 33, torch.float64))),
        Case("course body", (local, boxes), note="posed vertices in the bone frames, COAP boxes"),
    ]


EXERCISES = [
    Exercise(name="04.to_bone_frames", points=3, function="to_bone_frames", reference=to_bone_frames,
             cases=_frames_cases, hidden_cases=_frames_hidden,
             atol=1e-5, rtol=1e-4, properties=(_round_trip,),
             description="Every query point in the frame of every bone: x_b = B_b^-1 x."),
    Exercise(name="04.max_composition", points=2, function="max_composition", reference=max_composition,
             cases=_max_cases, hidden_cases=_max_hidden,
             atol=1e-6, rtol=1e-5,
             outputs=("occupancy", "part"),
             description="O = max_b o_b and the winning part index."),
    Exercise(name="04.softmax_blend", points=2, function="softmax_blend", reference=softmax_blend,
             cases=_soft_cases, hidden_cases=_soft_hidden,
             atol=1e-5, rtol=1e-4, properties=(_below_max,),
             description="NASA's soft maximum sum_b softmax(s o)_b o_b."),
    Exercise(name="04.inside_boxes", points=2, function="inside_boxes", reference=inside_boxes,
             cases=_box_cases, hidden_cases=_box_hidden,
             description="COAP's box test: is x_b inside [lo_b, hi_b] for each part?"),
]
