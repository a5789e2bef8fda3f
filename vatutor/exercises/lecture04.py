"""Exercises of lecture 04: articulated occupancy from parts."""
from __future__ import annotations

import numpy as np
import torch

from ..parts import inside_boxes, max_composition, nasa_occupancy, softmax_blend, to_bone_frames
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
        Case("unit box", (torch.tensor([[[0.0, 0.0, 0.0]], [[0.0, 1.5, 0.0]], [[1.0, 1.0, 1.0]],
                                        [[-1.0, 0.0, -1.0]]]), unit),
             note="centre inside, (0, 1.5, 0) outside; the corner hi = (1, 1, 1) and (-1, 0, -1) on "
                  "two lo faces count as inside"),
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
    faces = _boxes(6, 34)
    on_faces = torch.stack([faces[:, 0], faces[:, 1], faces.mean(1)])               # (3, K, 3): lo, hi, centre
    on_faces[2, :, 0] = faces[:, 0, 0]                                                # on the lo x face
    on_faces[2, ::2, 1] = faces[::2, 1, 1] + 1e-3                                     # and just outside in y
    return [
        Case("float64", (torch.randn(50, 5, 3, generator=g, dtype=torch.float64), _boxes(5, 33, torch.float64))),
        Case("course body", (local, boxes), note="posed vertices in the bone frames, COAP boxes"),
        Case("on the faces", (on_faces, faces), note="lo and hi corners, points on a lo face (every "
                                                     "other one just outside)"),
    ]


# ---------------------------------------------------------------- 04.nasa_occupancy (capstone)

def _part_mlp(K, widths, seed, dtype=torch.float32):
    """Random part networks in PartNetworks' layout: weights [(K, d_l, d_l+1)], biases [(K, 1, d_l+1)]."""
    g = _g(seed)
    dims = [3] + list(widths) + [1]
    W = [torch.randn(K, a, b, generator=g, dtype=dtype) / a ** 0.5 for a, b in zip(dims[:-1], dims[1:])]
    a = [0.5 * torch.randn(K, 1, b, generator=g, dtype=dtype) for b in dims[1:]]
    return W, a


def _nasa_args(B, N, K, widths, seed, dtype=torch.float32, spread=0.5):
    g = _g(seed)
    pts = spread * torch.randn(B, N, 3, generator=g, dtype=dtype)
    T = _random_transforms(B, K, seed + 1, dtype)
    c = 0.3 * torch.randn(K, 3, generator=g, dtype=dtype)
    W, a = _part_mlp(K, widths, seed + 2, dtype)
    return pts, T, c, W, a


def _nasa_body(n_poses, stride, seed, boxes=False, split="test_ood"):
    """Posed body vertices, the body's transforms, and an untrained R model's networks."""
    from ..body import BodyModel, load
    from ..parts import make_model, part_boxes
    body = BodyModel()
    verts, T = _body_transforms(n_poses, split, seed)
    model = make_model("R", body, seed=seed)
    W = [w.detach().clone() for w in model.nets.weights]
    a = [b.detach().clone() for b in model.nets.biases]
    args = (verts[:, ::stride].contiguous(), T, model.centroids.clone(), W, a)
    if boxes:
        args += (part_boxes(body.v_template, torch.as_tensor(load().part_labels), body.num_joints),)
    return args


def _nasa_cases():
    return [
        Case("identity bones, one hidden layer", _nasa_args(1, 6, 3, (4,), 60)[:1]
             + (torch.eye(4).expand(1, 3, 4, 4).clone(),) + _nasa_args(1, 6, 3, (4,), 60)[2:],
             note="(B=1, N=6), K=3 parts, networks 3 -> 4 -> 1; all B_b = I"),
        Case("random bones, two hidden layers", _nasa_args(2, 30, 5, (8, 8), 61), grad_args=(0, 1),
             note="(B=2, N=30), K=5, networks 3 -> 8 -> 8 -> 1, with gradients"),
        Case("a linear part function", _nasa_args(1, 20, 4, (), 62), {"scale": 0.1},
             note="one layer (L = 1): f_b = h^0 W_b^0 + a_b^0, no ReLU; scale s = 0.1"),
        Case("boxes", _nasa_args(2, 40, 5, (6,), 63, spread=1.0), {"boxes": _boxes(5, 64), "sharpness": 5.0},
             note="o_b is 0 outside box_b; note the winning part of a point outside every box"),
        Case("hard max", _nasa_args(1, 25, 6, (5,), 65), {"sharpness": None},
             note="sharpness = None: O = max_b o_b"),
        Case("course body", _nasa_body(2, 20, 3), note="every 20th posed vertex, 24 bones, R's networks (40 x 40)"),
    ]


def _nasa_hidden():
    return [
        Case("float64", _nasa_args(3, 25, 7, (6, 6), 66, torch.float64), grad_args=(0, 1)),
        Case("course body, COAP boxes", _nasa_body(1, 15, 5, boxes=True, split="test_in")),
        Case("sharp blend", _nasa_args(2, 20, 24, (8,), 67), {"sharpness": 200.0},
             note="s = 200: no overflow"),
        Case("another scale, deeper", _nasa_args(1, 30, 4, (6, 6, 6), 68), {"scale": 0.4}),
    ]


def _part_is_int64(case, outputs):
    """The winning part is an int64 index, as the instructions say."""
    if len(outputs) == 2 and outputs[1].dtype != np.int64:
        return f"output part: expected int64 indices (torch.long), got {outputs[1].dtype}"
    return None


def _occupancy_range(case, outputs):
    o = outputs[0]
    if np.isfinite(o).all() and (o.min() < 0 or o.max() > 1):
        return f"occupancy must lie in [0, 1]; yours spans [{o.min():.3g}, {o.max():.3g}]"
    return None


EXERCISES = [
    Exercise(name="04.to_bone_frames", points=3, function="to_bone_frames", reference=to_bone_frames,
             cases=_frames_cases, hidden_cases=_frames_hidden,
             atol=1e-5, rtol=1e-4, properties=(_round_trip,),
             description="Every query point in the frame of every bone: x_b = B_b^-1 x."),
    Exercise(name="04.max_composition", points=2, function="max_composition", reference=max_composition,
             cases=_max_cases, hidden_cases=_max_hidden,
             atol=1e-6, rtol=1e-5, properties=(_part_is_int64,),
             outputs=("occupancy", "part"),
             description="O = max_b o_b and the winning part index."),
    Exercise(name="04.softmax_blend", points=2, function="softmax_blend", reference=softmax_blend,
             cases=_soft_cases, hidden_cases=_soft_hidden,
             atol=1e-5, rtol=1e-4, properties=(_below_max,),
             description="NASA's soft maximum sum_b softmax(s o)_b o_b."),
    Exercise(name="04.inside_boxes", points=2, function="inside_boxes", reference=inside_boxes,
             cases=_box_cases, hidden_cases=_box_hidden,
             description="COAP's box test: is x_b inside [lo_b, hi_b] for each part?"),
    Exercise(name="04.nasa_occupancy", points=5, function="nasa_occupancy", reference=nasa_occupancy,
             cases=_nasa_cases, hidden_cases=_nasa_hidden,
             atol=1e-5, rtol=1e-4, outputs=("occupancy", "part"), properties=(_occupancy_range, _part_is_int64),
             time_limit=10.0,
             description="Capstone: NASA's R from your bone frames, part networks, boxes and composition."),
]
