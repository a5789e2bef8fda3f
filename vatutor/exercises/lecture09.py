"""Exercises of lecture 09: meta-learned avatars (SIREN, IGR, Reptile)."""
from __future__ import annotations

import numpy as np
import torch

from ..igr import eikonal_loss
from ..meta import reptile_step, reptile_update, siren_init, siren_layer
from ._core import Case, Exercise, seeded as _g


# ---------------------------------------------------------------- 09.siren_layer

def _layer_args(N, n, out, seed, dtype=torch.float32, lead=()):
    g = _g(seed)
    x = 2 * torch.rand(*lead, N, n, generator=g, dtype=dtype) - 1
    u = torch.rand(out, n, generator=g, dtype=dtype)
    b = 0.5 * (2 * torch.rand(out, generator=g, dtype=dtype) - 1)
    return x, u, b


def _layer_cases():
    return [
        Case("first layer", (*_layer_args(6, 3, 8, 0), True),
             note="x (N=6, 3) in [-1, 1]; u (8, 3); bound 1/3"),
        Case("hidden layer", (*_layer_args(10, 16, 16, 1), False), grad_args=(0, 2),
             note="x (N=10, 16), u (16, 16): bound sqrt(6/16)/30, with gradients"),
        Case("hidden layer, omega_0 = 10", (*_layer_args(8, 12, 6, 5), False), kwargs={"omega0": 10.0},
             note="omega0 is in the bound sqrt(6/n)/omega0 as well as in the sine"),
        Case("batched points", (*_layer_args(4, 3, 5, 6, lead=(3,)), True),
             note="x (3, N=4, 3): any leading dimensions -> (3, 4, 5)"),
    ]


def _layer_hidden():
    return [
        Case("float64, batched points", (*_layer_args(7, 32, 12, 2, torch.float64, (2,)), False),
             grad_args=(0,)),
        Case("other omega_0", (*_layer_args(5, 4, 6, 3), False), kwargs={"omega0": 15.0}),
        Case("wide hidden layer", (*_layer_args(20, 64, 64, 4), False), kwargs={"omega0": 30.0}),
    ]


# ---------------------------------------------------------------- 09.eikonal_loss

def _with_zeros(g, n):
    """g (S, N, 3) with its first n gradients of shape 0 set to exactly zero."""
    g = g.clone()
    g[0, :n] = 0
    return g


def _eik_cases():
    g = _g(10)
    unit = torch.nn.functional.normalize(torch.randn(2, 25, 3, generator=g), dim=-1)
    return [
        Case("unit gradients", (unit,), note="(S=2, N=25, 3), |g| = 1 everywhere: the loss of each shape is 0"),
        Case("random gradients", (torch.randn(3, 40, 3, generator=g),), grad_args=(0,),
             note="(S=3, N=40, 3), with the gradient of the losses"),
        Case("zero gradients", (_with_zeros(torch.randn(2, 10, 3, generator=g), 4),), grad_args=(0,),
             note="g = 0 at 4 points of shape 0: the value there is |0 - 1| = 1, value and gradient finite"),
        Case("one shape", (torch.randn(20, 3, generator=g),), note="(N=20, 3) -> a scalar"),
        Case("two batch dimensions", (torch.randn(2, 2, 6, 3, generator=g),),
             note="(2, 2, N=6, 3) -> (2, 2): the mean over N, the last but one axis"),
    ]


def _eik_hidden():
    g = _g(11)
    zero = _with_zeros(torch.randn(2, 15, 3, generator=g), 5)
    return [
        Case("two batch dimensions, float64", (torch.randn(2, 3, 25, 3, generator=g, dtype=torch.float64),),
             grad_args=(0,)),
        Case("zero gradients", (zero,), grad_args=(0,), note="some g = 0: no NaN in value or gradient"),
        Case("large gradients", (10 * torch.randn(1, 100, 3, generator=g),), grad_args=(0,)),
    ]


# ---------------------------------------------------------------- 09.reptile_update

def _rep_cases():
    g = _g(20)
    meta = torch.randn(12, generator=g)
    return [
        Case("one subject, epsilon 1", (meta, torch.randn(1, 12, generator=g), 1.0),
             note="epsilon = 1 with one subject: the new weights are the adapted ones"),
        Case("four subjects", (meta, torch.randn(4, 12, generator=g), 0.3), grad_args=(0, 1),
             note="S = 4, P = 12, epsilon = 0.3, with gradients"),
    ]


def _rep_hidden():
    g = _g(21)
    meta = torch.randn(500, generator=g, dtype=torch.float64)
    return [
        Case("epsilon 0", (meta, torch.randn(3, 500, generator=g, dtype=torch.float64), 0.0)),
        Case("many subjects, float64", (meta, torch.randn(16, 500, generator=g, dtype=torch.float64), 0.1),
             grad_args=(1,)),
    ]


# ---------------------------------------------------------------- 09.reptile_step (capstone)

def _step_args(S, N, hidden, layers, seed, dtype=torch.float64):
    g = _g(seed)
    meta = siren_init(3, hidden, layers, seed).to(dtype)
    surface = 0.5 * torch.nn.functional.normalize(torch.randn(S, N, 3, generator=g, dtype=dtype), dim=-1)
    normals = torch.nn.functional.normalize(surface + 0.05 * torch.randn(S, N, 3, generator=g, dtype=dtype), dim=-1)
    free = 2 * torch.rand(S, N, 3, generator=g, dtype=dtype) - 1
    return meta, surface, normals, free


def _step_cases():
    return [
        Case("two spheres, 2 inner steps", _step_args(2, 64, 8, 2, 30),
             kwargs={"inner_steps": 2, "inner_lr": 1e-3, "epsilon": 0.5, "hidden": 8, "layers": 2},
             note="S = 2 noisy spheres of radius 0.5, N = M = 64 points, SIREN 2 x 8"),
        Case("one subject, epsilon 1", _step_args(1, 48, 8, 2, 31),
             kwargs={"inner_steps": 3, "inner_lr": 1e-3, "epsilon": 1.0, "hidden": 8, "layers": 2},
             note="epsilon = 1 with one subject: plain fine-tuning"),
    ]


def _step_hidden():
    return [
        Case("three subjects, wider", _step_args(3, 40, 16, 2, 32),
             kwargs={"inner_steps": 3, "inner_lr": 2e-3, "epsilon": 0.3, "hidden": 16, "layers": 2}),
        Case("epsilon 0", _step_args(2, 32, 8, 3, 33),
             kwargs={"inner_steps": 2, "inner_lr": 1e-3, "epsilon": 0.0, "hidden": 8, "layers": 3},
             note="the meta weights must not move"),
        Case("one inner step", _step_args(2, 32, 8, 2, 34),
             kwargs={"inner_steps": 1, "inner_lr": 5e-3, "epsilon": 0.7, "hidden": 8, "layers": 2}),
    ]


def _no_grad_output(case, outputs):
    if not np.all(np.isfinite(outputs[0])):
        return "the new meta weights contain NaN or inf"
    return None


EXERCISES = [
    Exercise("09.siren_layer", 2, "siren_layer", siren_layer, _layer_cases, _layer_hidden,
             atol=1e-5, rtol=1e-4,
             description="A SIREN layer with its initialisation: W = c (2u - 1), sin(omega_0 (W x + b))."),
    Exercise("09.eikonal_loss", 2, "eikonal_loss", eikonal_loss, _eik_cases, _eik_hidden,
             atol=1e-6, rtol=1e-5,
             description="The eikonal term mean_N | |grad f| - 1 |, one per shape."),
    Exercise("09.reptile_update", 2, "reptile_update", reptile_update, _rep_cases, _rep_hidden,
             atol=1e-6, rtol=1e-5,
             description="Reptile's outer step phi + epsilon (mean_s theta_s - phi)."),
    Exercise("09.reptile_step", 5, "reptile_step", reptile_step, _step_cases, _step_hidden,
             atol=1e-6, rtol=1e-4, properties=(_no_grad_output,), time_limit=30.0,
             description="Capstone: one Reptile iteration of a SIREN SDF with the IGR loss, "
                         "built from your eikonal loss and Reptile update."),
]
