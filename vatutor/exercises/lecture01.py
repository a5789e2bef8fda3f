"""Exercises of lecture 01: shape representations, UDF projection and sphere tracing."""
from __future__ import annotations

import numpy as np
import torch

from ..implicit import (grid_iou, occupancy_from_sdf, projection_step, sphere_trace_step, train_udf,
                        udf_and_gradient, udf_to_points)
from ._core import Case, Exercise, seeded as _g


def _sphere_sdf(n, seed, radius=0.5, dtype=torch.float32):
    p = 2 * torch.rand(n, 3, generator=_g(seed), dtype=dtype) - 1
    return p.norm(dim=-1) - radius


# ---------------------------------------------------------------- 01.occupancy_from_sdf

def _occ_cases():
    g = _g(0)
    return [
        Case("hard, a few values", (torch.tensor([-0.2, -1e-4, 0.0, 1e-4, 0.3]),),
             note="T = 0: 1 strictly inside (s < 0), else 0; the surface s = 0 counts as outside"),
        Case("hard, a sphere", (_sphere_sdf(500, 1),), note="SDF of a sphere of radius 0.5 at 500 points"),
        Case("soft, T = 0.05", (0.2 * torch.randn(200, generator=g), 0.05), grad_args=(0,),
             note="sigmoid(-s / T), with gradient"),
        Case("soft, batched", (0.1 * torch.randn(4, 64, generator=g),), kwargs={"temperature": 0.01},
             note="shape (4, 64), temperature as a keyword"),
        Case("saturation", (torch.tensor([-100.0, -3.0, -0.5, 0.5, 3.0, 100.0]), 0.01),
             note="|s| / T up to 10^4: exactly 1 and 0 at the ends, no NaN (exp(-s / T) overflows)"),
    ]


def _occ_hidden():
    g = _g(1)
    return [
        Case("float64 sphere", (_sphere_sdf(300, 2, 0.3, torch.float64), 0.02), grad_args=(0,)),
        Case("3D grid", (torch.randn(8, 8, 8, generator=g),)),
        Case("large |s| / T", (torch.tensor([-50.0, -5.0, 5.0, 50.0]), 1e-3),
             note="saturates to exactly 0 and 1, no NaN"),
    ]


def _occ_in_unit_range(case, outputs):
    o = outputs[0]
    if o.size and (np.nanmin(o) < 0 or np.nanmax(o) > 1):
        return f"occupancies must lie in [0, 1]; got values from {np.nanmin(o):.3g} to {np.nanmax(o):.3g}"
    return None


# ---------------------------------------------------------------- 01.projection_step

def _sphere_projection_case(name, n, seed, radius=0.4, dtype=torch.float32, note=""):
    """Points around a sphere with its exact UDF u = | |p| - r | and gradient sign(|p| - r) p / |p|."""
    g = _g(seed)
    p = torch.randn(n, 3, generator=g, dtype=dtype)
    p = p / p.norm(dim=-1, keepdim=True) * (radius + 0.3 * (torch.rand(n, 1, generator=g, dtype=dtype) - 0.5))
    s = p.norm(dim=-1) - radius
    grad = torch.sign(s)[:, None] * p / p.norm(dim=-1, keepdim=True)
    return Case(name, (p, s.abs(), grad), grad_args=(0, 1, 2), note=note)


def _proj_cases():
    g = _g(3)
    return [
        _sphere_projection_case("exact UDF of a sphere", 100, 4,
                                note="one step must land on the sphere |q| = 0.4"),
        Case("unnormalised gradients", (torch.randn(50, 3, generator=g), torch.rand(50, generator=g),
                                        3 * torch.randn(50, 3, generator=g)), grad_args=(0, 1, 2),
             note="a learned UDF's gradient is not of unit length: divide by |grad u|"),
        Case("batched", (torch.randn(2, 30, 3, generator=g), torch.rand(2, 30, generator=g),
                         torch.randn(2, 30, 3, generator=g)), note="points (2, 30, 3)"),
        Case("a zero gradient where u = 0", (torch.randn(4, 3, generator=g),
                                             torch.cat([torch.zeros(1), torch.rand(3, generator=g)]),
                                             torch.cat([torch.zeros(1, 3), torch.randn(3, 3, generator=g)])),
             grad_args=(0, 1, 2), note="u = 0 and grad u = 0 at the first point (where a learned "
                                       "UDF's ReLU clips u to 0): it stays put, no NaN in the values "
                                       "or in any gradient"),
        Case("a zero gradient where u > 0", (torch.randn(4, 3, generator=g), torch.rand(4, generator=g),
                                             torch.cat([torch.zeros(1, 3), torch.randn(3, 3, generator=g)])),
             grad_args=(0, 1), note="grad u = 0 but u > 0 at the first point: it stays put; "
                                    "gradients w.r.t. points and distances"),
        Case("2D points", (torch.randn(20, 2, generator=g), torch.rand(20, generator=g),
                           torch.randn(20, 2, generator=g)), grad_args=(0, 1, 2),
             note="points (20, 2): the step works in any dimension D"),
    ]


def _proj_hidden():
    g = _g(5)
    grads = torch.randn(20, 3, generator=g)
    grads[:5] = 0
    return [
        _sphere_projection_case("float64 sphere", 200, 6, 0.25, torch.float64),
        Case("zero gradients", (torch.randn(20, 3, generator=g), torch.rand(20, generator=g), grads),
             note="where grad u = 0 the point stays put (no NaN)"),
        Case("2D points", (torch.randn(40, 2, generator=g), torch.rand(40, generator=g),
                           torch.randn(40, 2, generator=g)), grad_args=(0, 1, 2)),
    ]


def _on_sphere(case, outputs):
    if not case.name.endswith("sphere"):
        return None
    radius = 0.4 if case.name.startswith("exact") else 0.25
    q = outputs[0].astype(np.float64)
    err = np.abs(np.linalg.norm(q, axis=-1) - radius).max()
    if err > 1e-4:
        return f"with the exact UDF of a sphere the projected points must lie on it; |q| misses r by {err:.3g}"
    return None


# ---------------------------------------------------------------- 01.sphere_trace_step

def _trace_cases():
    g = _g(7)
    t = torch.rand(64, generator=g)
    d = torch.rand(64, generator=g) * 0.1
    d[::8] = 1e-4
    return [
        Case("a few rays", (torch.tensor([0.0, 0.5, 1.0]), torch.tensor([0.3, 5e-4, 0.02]))
             , note="the middle ray is closer than epsilon = 1e-3: it has hit, t stays"),
        Case("64 rays", (t, d), grad_args=(0, 1), note="every 8th ray has hit"),
        Case("epsilon and step scale", (t, d), kwargs={"epsilon": 0.02, "step_scale": 0.5},
             grad_args=(0, 1), note="hit when u < 0.02; march by 0.5 u"),
        Case("exactly epsilon", (torch.zeros(3), torch.tensor([1e-3, 1e-3, 0.5])),
             note="u = epsilon is not a hit (strict u < epsilon)"),
    ]


def _trace_hidden():
    g = _g(8)
    return [
        Case("float64", (torch.rand(100, generator=g, dtype=torch.float64),
                         0.01 * torch.rand(100, generator=g, dtype=torch.float64), 0.005, 0.9),
             grad_args=(0, 1)),
        Case("all hit", (torch.rand(10, generator=g), torch.zeros(10))),
        Case("a thousand rays", (torch.rand(1000, generator=g), 2e-3 * torch.rand(1000, generator=g)),
             kwargs={"epsilon": 1e-3}, grad_args=(0, 1), note="about half of them have hit"),
    ]


# ---------------------------------------------------------------- 01.grid_iou

def _grids(shape, seed, p=0.3):
    g = _g(seed)
    return torch.rand(shape, generator=g) < p


def _iou_cases():
    a = _grids((16, 16, 16), 10)
    ball = (torch.stack(torch.meshgrid(*[torch.linspace(-1, 1, 20)] * 3, indexing="ij"), -1).norm(dim=-1))
    return [
        Case("identical grids", (a, a.clone()), note="IoU = 1"),
        Case("two balls", (ball < 0.8, ball < 0.6), note="IoU = |small| / |large|"),
        Case("random, batched", (_grids((3, 8, 8, 8), 11), _grids((3, 8, 8, 8), 12)),
             note="(3, 8, 8, 8): one IoU per grid, shape (3,)"),
        Case("probabilities", (torch.rand(10, 10, 10, generator=_g(13)), torch.rand(10, 10, 10, generator=_g(14))),
             note="float grids are occupied where >= 0.5"),
        Case("exactly 0.5", (torch.full((4, 4, 4), 0.5), (torch.arange(64).reshape(4, 4, 4) % 2).float()),
             note="0.5 counts as occupied (>= 0.5): IoU = 1/2"),
        Case("empty grids", (torch.zeros(2, 3, 3, 3, dtype=torch.bool), torch.zeros(2, 3, 3, 3, dtype=torch.bool)),
             note="both grids empty: IoU = 1, no NaN"),
        Case("two batch dimensions", (_grids((2, 3, 4, 4, 4), 17), _grids((2, 3, 4, 4, 4), 18)),
             note="(2, 3, 4, 4, 4): the IoU is over the last three dimensions only, shape (2, 3)"),
    ]


def _iou_hidden():
    empty = torch.zeros(6, 6, 6, dtype=torch.bool)
    return [
        Case("both empty", (empty, empty.clone()), note="define IoU = 1 when the union is empty"),
        Case("disjoint", (torch.arange(216).reshape(6, 6, 6) % 2 == 0, torch.arange(216).reshape(6, 6, 6) % 2 == 1)),
        Case("batch of 2 x 2", (_grids((2, 2, 5, 5, 5), 15), _grids((2, 2, 5, 5, 5), 16))),
    ]


# ---------------------------------------------------------------- 01.udf_to_points (capstone)

def _sheet_udf(p, half=0.3):
    """Exact UDF of the open square sheet |x|, |y| <= half, z = 0."""
    dx = (p[:, 0].abs() - half).clamp(min=0)
    dy = (p[:, 1].abs() - half).clamp(min=0)
    return torch.sqrt(dx ** 2 + dy ** 2 + p[:, 2] ** 2)


def _sphere_udf(p, radius=0.35):
    return (p.norm(dim=-1) - radius).abs()


def _circle_udf(p, radius=0.5):
    return (p.norm(dim=-1) - radius).abs()


# shape -> (exact UDF, dimension D, half side of the box)
_SHAPES = {"sheet": (_sheet_udf, 3, 0.6), "wide sheet": (lambda p: _sheet_udf(p, 0.7), 3, 0.6),
           "sphere": (_sphere_udf, 3, 0.6), "circle": (_circle_udf, 2, 0.8)}


def _points_case(name, shape, seed, n_seeds=300, note="", margin=3e-4, seed_spread=1.0, **kwargs):
    """Distance samples of a shape (2/3 within 5 cm of it), seeds uniform in the box
    (scaled by ``seed_spread``: above 1 some seeds start, and may end, outside it).

    Seeds whose reference u at the end lies within ``margin`` of the threshold are
    dropped, so that rounding cannot flip a point across the filter."""
    udf, D, half = _SHAPES[shape]
    g = _g(seed)
    box = torch.tensor([[-half] * D, [half] * D])
    n = 3000
    uniform = (2 * torch.rand(n // 3, D, generator=g) - 1) * half
    near = torch.randn(n - n // 3, D, generator=g)
    near = near / near.norm(dim=-1, keepdim=True) * {"sphere": 0.35, "circle": 0.5}.get(shape, 0.2)
    if shape.endswith("sheet"):
        near = torch.cat([(2 * torch.rand(len(near), 2, generator=g) - 1) * (0.3 if shape == "sheet" else 0.6),
                          torch.zeros(len(near), 1)], -1)
    near = (near + 0.05 * torch.randn(near.shape, generator=g)).clamp(-half, half)
    points = torch.cat([uniform, near])
    distances = udf(points).clamp(max=0.1)
    seeds = (2 * torch.rand(n_seeds, D, generator=g) - 1) * half * seed_spread
    # the reference's field and final points, to drop seeds that end near the filter's edges
    field, _ = train_udf(points, distances, box, kwargs.get("train_steps", 200), batch=512,
                         hidden=kwargs.get("hidden", 32), seed=0, progress=False)
    q = seeds
    for _ in range(kwargs.get("steps", 7)):
        u, grad = udf_and_gradient(field, q)
        q = projection_step(q, u, grad)
    with torch.no_grad():
        u = field(q)
    near_threshold = (u - kwargs.get("threshold", 0.005)).abs() <= margin
    near_face = ((q - box[0]).abs() <= margin) | ((q - box[1]).abs() <= margin)
    safe = ~near_threshold & ~near_face.any(-1)
    return Case(name, (points, distances, box, seeds[safe]), kwargs=kwargs, note=note)


def _points_cases():
    return [
        _points_case("open sheet", "sheet", 40, note="a 60 x 60 cm open square sheet, 3000 distance "
                     "samples, 300 seeds, defaults (7 steps, 5 mm)"),
        _points_case("2D circle, other settings", "circle", 41, note="a circle of radius 50 cm in 2D "
                     "(D = 2), 3 steps, threshold 1 cm, a smaller network (hidden = 24) fit for "
                     "train_steps = 150", steps=3, threshold=0.01, train_steps=150, hidden=24),
        _points_case("sheet wider than the box", "wide sheet", 45, seed_spread=1.3,
                     note="the sheet (1.4 m wide) leaves the 1.2 m box, seeds start up to 30% beyond "
                          "it: points that end outside the box must be dropped"),
    ]


def _points_hidden():
    return [
        _points_case("2D circle", "circle", 42),
        _points_case("one step", "sheet", 43, steps=1, threshold=0.02),
        _points_case("wider network, longer fit", "sphere", 44, train_steps=300, hidden=48),
    ]


def _on_surface(case, outputs):
    q = outputs[0]
    if q.ndim != 2 or q.shape[1] != case.args[3].shape[1]:
        return None
    bounds = case.args[2].numpy()
    if len(q) and ((q < bounds[0] - 1e-6) | (q > bounds[1] + 1e-6)).any():
        return "some kept points lie outside the bounds: the filter must drop them"
    return None


EXERCISES = [
    Exercise(name="01.occupancy_from_sdf", points=2, function="occupancy_from_sdf", reference=occupancy_from_sdf,
             cases=_occ_cases, hidden_cases=_occ_hidden,
             atol=1e-6, rtol=1e-5, properties=(_occ_in_unit_range,),
             description="Occupancy [s < 0] (T = 0) or sigmoid(-s / T) from signed distances."),
    Exercise(name="01.projection_step", points=3, function="projection_step", reference=projection_step,
             cases=_proj_cases, hidden_cases=_proj_hidden,
             atol=1e-5, rtol=1e-4, properties=(_on_sphere,),
             description="One NDF projection step q = p - u grad u / |grad u|."),
    Exercise(name="01.sphere_trace_step", points=2, function="sphere_trace_step", reference=sphere_trace_step,
             cases=_trace_cases, hidden_cases=_trace_hidden,
             atol=1e-6, rtol=1e-5,
             outputs=("t", "hit"),
             description="One sphere-tracing step: hit where u < epsilon, else t + alpha u."),
    Exercise(name="01.grid_iou", points=2, function="grid_iou", reference=grid_iou,
             cases=_iou_cases, hidden_cases=_iou_hidden, atol=1e-9, rtol=1e-9,
             description="IoU of two occupancy grids over their last three dimensions."),
    Exercise(name="01.udf_to_points", points=4, function="udf_to_points", reference=udf_to_points,
             cases=_points_cases, hidden_cases=_points_hidden, atol=1e-4, rtol=1e-4,
             properties=(_on_surface,), time_limit=30.0,
             description="Capstone: fit a UDF network to distance samples, project seeds onto "
                         "its zero set with your projection_step, keep those within the threshold."),
]
