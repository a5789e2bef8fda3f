"""Exercises of lecture 02: implicit feature networks."""
from __future__ import annotations

import numpy as np
import torch

from ..ifnet import cube_bounds, fit_point_decoder, multiscale_features, sample_grid, voxelize
from ._core import Case, Exercise, seeded as _g


def _box(seed, dtype=torch.float32):
    """A random axis-aligned box (2, 3) (not a cube, not centred)."""
    g = _g(seed)
    lo = torch.randn(3, generator=g, dtype=dtype)
    return torch.stack([lo, lo + 0.5 + torch.rand(3, generator=g, dtype=dtype)])


def _points_in(box, n, seed, margin=0.0, batch=None):
    g = _g(seed)
    shape = (n, 3) if batch is None else (batch, n, 3)
    u = (1 + 2 * margin) * torch.rand(*shape, generator=g, dtype=box.dtype) - margin
    return box[..., :1, :] + u * (box[..., 1:, :] - box[..., :1, :])


# ---------------------------------------------------------------- 02.voxelize

def _voxelize_cases():
    box = _box(0)
    unit = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    one = torch.tensor([[0.1, 0.6, 0.9]])
    return [
        Case("one point", (one, unit, 2), note="(0.1, 0.6, 0.9) in the unit box, R = 2: cell (0, 1, 1)"),
        Case("a cloud of 500 points", (_points_in(box, 500, 1), box, 8), note="box not a cube, R = 8"),
        Case("points outside the box", (_points_in(box, 300, 2, margin=0.3), box, 6),
             note="points outside are dropped, not clamped"),
        Case("on the faces", (torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.5, 0.2]]), unit, 4),
             note="the min face is inside, the max face is not (p = max would be cell R): dropped"),
        Case("batch of 2 boxes", (_points_in(torch.stack([box, _box(10)]), 50, 11, batch=2),
                                  torch.stack([box, _box(10)]), 3),
             note="points (2, N, 3), bounds (2, 2, 3) -> (2, R, R, R)"),
        Case("default resolution", (_points_in(box, 200, 12), box),
             note="resolution not given: R = 32, grid (32, 32, 32)"),
    ]


def _voxelize_hidden():
    boxes = torch.stack([_box(3), _box(4)])
    return [
        Case("batch of 2", (_points_in(boxes, 400, 5, margin=0.1, batch=2), boxes, 5), note="(2, N, 3)"),
        Case("R = 32", (_points_in(_box(6), 3000, 7), _box(6), 32)),
        Case("float64", (_points_in(_box(8, torch.float64), 200, 9), _box(8, torch.float64), 4)),
    ]


# ---------------------------------------------------------------- 02.sample_grid

def _grid_case(name, B, C, size, N, seed, margin=0.0, dtype=torch.float32, note="", grad=True):
    g = _g(seed)
    grid = torch.randn(B, C, *size, generator=g, dtype=dtype)
    points = (1 + 2 * margin) * (torch.rand(B, N, 3, generator=g, dtype=dtype) - 0.5)
    return Case(name, (grid, points), grad_args=(0, 1) if grad else (), note=note)


def _axis_case():
    """A grid whose value is its x cell index: F(x) tells whether the axes are swapped."""
    size = (4, 3, 2)
    grid = torch.arange(4.0)[:, None, None].expand(*size).reshape(1, 1, *size).clone()
    points = torch.tensor([[[-0.375, 0.0, 0.0], [0.125, 0.2, -0.1], [0.25, -0.3, 0.2]]])
    return Case("value = x cell index", (grid, points),
                note="grid (1, 1, 4, 3, 2) with F[i, j, k] = i: tests the axis order")


def _sample_cases():
    return [
        _axis_case(),
        _grid_case("one grid, 50 points", 1, 1, (5, 5, 5), 50, 10, grad=False, note="(1, 1, 5, 5, 5)"),
        _grid_case("batch, channels, uneven sizes", 2, 3, (4, 6, 5), 64, 11,
                   note="(2, 3, 4, 6, 5), with gradients"),
        _grid_case("near and past the border", 1, 2, (3, 3, 3), 80, 12, margin=0.2,
                   note="zero padding: values fade to 0 within half a cell of the border"),
    ]


def _sample_hidden():
    return [
        _grid_case("float64", 2, 4, (8, 7, 6), 100, 13, dtype=torch.float64),
        _grid_case("1 x 1 x 1 grid", 1, 2, (1, 1, 1), 20, 14, margin=0.3),
        _grid_case("many points", 3, 5, (16, 16, 16), 2000, 15, margin=0.05),
    ]


# ---------------------------------------------------------------- 02.multiscale_features

def _ms_case(name, B, N, sizes, channels, delta, seed, note=""):
    g = _g(seed)
    grids = [torch.randn(B, c, s, s, s, generator=g) for c, s in zip(channels, sizes)]
    points = 0.9 * (torch.rand(B, N, 3, generator=g) - 0.5)
    return Case(name, (grids, points, delta), grad_args=(1,), note=note)


def _ms_cases():
    return [
        _ms_case("one scale", 1, 10, (4,), (1,), 0.25, 20, note="one 4^3 grid, delta = 1/4: output (1, 10, 7)"),
        _ms_case("three scales", 2, 30, (8, 4, 2), (3, 4, 5), 0.125, 21,
                 note="channels 3, 4, 5: output (2, 30, 84), gradient w.r.t. points"),
    ]


def _ms_hidden():
    return [
        _ms_case("IF-Net sizes", 2, 50, (32, 16, 8, 4), (5, 8, 16, 16), 1 / 32, 22),
        _ms_case("zero offset", 1, 20, (6, 3), (2, 2), 0.0, 23, note="delta = 0: seven equal copies"),
    ]


# ---------------------------------------------------------------- 02.fit_point_decoder (capstone)

def _ellipsoids(B, N, M, seed, dtype=torch.float32):
    """B random ellipsoids: N observed surface points, M queries (half near the surface)
    with their occupancy, and the cube around each (``cube_bounds``)."""
    g = _g(seed)
    centre = 0.2 * (2 * torch.rand(B, 1, 3, generator=g, dtype=dtype) - 1)
    radii = 0.2 + 0.25 * torch.rand(B, 1, 3, generator=g, dtype=dtype)
    on = lambda n: torch.nn.functional.normalize(torch.randn(B, n, 3, generator=g, dtype=dtype), dim=-1)  # noqa: E731
    points = centre + radii * on(N)
    bounds = cube_bounds(points, 0.1)
    lo, hi = bounds[:, :1], bounds[:, 1:]
    uniform = lo + (hi - lo) * torch.rand(B, M - M // 2, 3, generator=g, dtype=dtype)
    near = centre + radii * on(M // 2) * (1 + 0.15 * torch.randn(B, M // 2, 1, generator=g, dtype=dtype))
    queries = torch.cat([uniform, near], 1)
    occupancy = ((((queries - centre) / radii) ** 2).sum(-1) < 1).to(dtype)
    return points, bounds, queries, occupancy


def _decoder_cases():
    return [
        Case("two ellipsoids", _ellipsoids(2, 300, 400, 30),
             note="B = 2, 300 observed points, 400 queries; R = 16, 3 scales, 30 Adam steps"),
        Case("one ellipsoid, other settings", _ellipsoids(1, 500, 300, 31),
             kwargs={"resolution": 8, "scales": 2, "steps": 20, "lr": 5e-3, "hidden": 16},
             note="R = 8, 2 scales, 20 steps of lr 5e-3, hidden 16"),
    ]


def _decoder_hidden():
    return [
        Case("four ellipsoids", _ellipsoids(4, 200, 250, 32), kwargs={"steps": 25}),
        Case("four scales", _ellipsoids(2, 400, 300, 33), kwargs={"resolution": 16, "scales": 4,
                                                                  "steps": 15}),
        Case("sparse points", _ellipsoids(2, 40, 300, 34), kwargs={"steps": 20}),
    ]


def _loss_falls(case, outputs):
    losses = outputs[0]
    if losses.ndim == 1 and len(losses) > 1 and np.isfinite(losses).all() and losses[-1] >= losses[0]:
        return (f"the training loss must fall: it went from {losses[0]:.4g} to {losses[-1]:.4g} "
                f"(is the optimiser stepping the decoder's parameters?)")
    return None


EXERCISES = [
    Exercise(name="02.voxelize", points=2, function="voxelize", reference=voxelize,
             cases=_voxelize_cases, hidden_cases=_voxelize_hidden,
             atol=0, rtol=0,
             description="Occupancy grid (R, R, R) of a point cloud in a box; drop points outside."),
    Exercise(name="02.sample_grid", points=3, function="sample_grid", reference=sample_grid,
             cases=_sample_cases, hidden_cases=_sample_hidden,
             atol=1e-5, rtol=1e-4,
             description="Trilinear interpolation of a cell-centred grid (B, C, X, Y, Z) at points "
                         "(B, N, 3) in the unit cube, -> (B, N, C)."),
    Exercise(name="02.multiscale_features", points=3, function="multiscale_features", reference=multiscale_features,
             cases=_ms_cases,
             hidden_cases=_ms_hidden, atol=1e-5, rtol=1e-4,
             description="Concatenate every grid sampled at the point and its 6 axis neighbours."),
    Exercise(name="02.fit_point_decoder", points=4, function="fit_point_decoder",
             reference=fit_point_decoder, cases=_decoder_cases, hidden_cases=_decoder_hidden,
             atol=1e-4, rtol=1e-3, properties=(_loss_falls,), time_limit=20.0,
             outputs=("losses", "probabilities"),
             description="Capstone: your voxelize and multiscale_features feed an IF-Net decoder "
                         "that trains with Adam on BCE."),
]
