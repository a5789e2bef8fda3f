"""Exercises of lecture 06: implicit differentiation and learning forward skinning."""
from __future__ import annotations

import numpy as np
import torch

from ..rootfind import implicit_correction, implicit_gradient
from ..skinning import joint_targets, soft_max_occupancy
from ..skinning.step import ARM_CAPSULE, ARM_JOINTS, ARM_PARENTS, arm_data, find_roots, implicit_training_step
from ._core import Case, Exercise, seeded as _g
from .inputs import candidates as _occ_args, random_joints as _tree, random_transforms as _transforms


def _jacobians(M, D, seed, dtype=torch.float32):
    """(M, D, D) well-conditioned Jacobians I + 0.3 n."""
    return torch.eye(D, dtype=dtype) + 0.3 * torch.randn(M, D, D, generator=_g(seed), dtype=dtype)


# ---------------------------------------------------------------- 06.implicit_gradient

def _cubic_roots():
    """g(x; a, b) = x^3 + a x - b at its real root x*: dg/dx = 3x^2 + a, dg/d(a, b) = (x, -1)."""
    a = torch.tensor([1.0, 2.0, 0.5, 3.0])
    x = torch.tensor([0.5, -1.0, 1.2, 0.1])          # choose the root, then b = x^3 + a x
    dg_dx = (3 * x ** 2 + a)[:, None, None]
    dg_ds = torch.stack([x, -torch.ones_like(x)], -1)[:, None, :]
    return dg_dx, dg_ds


def _ig_cases():
    g = _g(1)
    return [
        Case("1-D cubic", _cubic_roots(),
             note="x^3 + a x - b = 0 at 4 roots: (M=4, D=1, D=1) and (M=4, D=1, P=2); "
                  "dx*/db = 1 / (3x^2 + a)"),
        Case("3-D, 5 parameters", (_jacobians(6, 3, 2), torch.randn(6, 3, 5, generator=g)),
             grad_args=(0, 1), note="(M=6, D=3, D=3), (M=6, D=3, P=5), with gradients"),
    ]


def _ig_hidden():
    return [
        Case("float64, many", (_jacobians(200, 3, 3, torch.float64),
                               torch.randn(200, 3, 7, generator=_g(4), dtype=torch.float64))),
        Case("2-D, one parameter", (_jacobians(5, 2, 5), torch.randn(5, 2, 1, generator=_g(6)))),
    ]


# ---------------------------------------------------------------- 06.implicit_correction

def _correction_args(M, seed, dtype=torch.float32, D=3):
    g = _g(seed)
    x_star = torch.randn(M, D, generator=g, dtype=dtype)
    residual = 1e-3 * torch.randn(M, D, generator=g, dtype=dtype)     # near a root, not exactly 0
    J_inv = torch.linalg.inv(_jacobians(M, D, seed + 1, dtype))
    return x_star, residual, J_inv


def _correction_cases():
    return [
        Case("value", _correction_args(4, 10), note="(M=4): the output must equal x_star"),
        Case("gradient", _correction_args(16, 11), grad_args=(1,),
             note="(M=16): d output / d g = -J_inv, through g only"),
        Case("no gradient into x_star", _correction_args(6, 13), grad_args=(0, 1, 2),
             note="x_star and J_inv carry gradients too: none may flow into them (sg[.])"),
        Case("1-D roots", _correction_args(5, 14, D=1), grad_args=(1,),
             note="(M=5, D=1): any dimension D, not only 3"),
    ]


def _correction_hidden():
    x, g, J = _correction_args(100, 12, torch.float64)
    return [
        Case("float64", (x, g, J), grad_args=(1,)),
        Case("identity Jacobian", (x[:5], g[:5], torch.eye(3, dtype=torch.float64).expand(5, 3, 3).clone()),
             grad_args=(1,)),
    ]


def _equals_x_star(case, outputs):
    err = np.abs(outputs[0].astype(np.float64) - case.args[0].double().numpy()).max()
    if err > 1e-5:
        return f"the value must be x_star itself (the correction is zero), but it differs by up to {err:.2g}"
    return None


# ---------------------------------------------------------------- 06.joint_targets

def _chain():
    """Three joints in a chain 0 -> 1 -> 2 along x."""
    return torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]), torch.tensor([-1, 0, 1])


def _joints_cases():
    return [
        Case("chain of 3", _chain(), note="parents (-1, 0, 1): 3 + 2 samples"),
        Case("branching tree", _tree(6, 20), note="6 joints, random parents (parents[k] < k)"),
        Case("one joint", (torch.zeros(1, 3), torch.tensor([-1])), note="no bones: one sample, (1, 3) and (1, 1)"),
    ]


def _joints_hidden():
    from ..skinning import canonical_space
    space = canonical_space()
    return [
        Case("course skeleton", (space.joints.double(), space.parents)),
        Case("one joint, float64", (torch.tensor([[0.1, 0.9, -0.2]], dtype=torch.float64), torch.tensor([-1])),
             note="no bones: one sample"),
    ]


# ---------------------------------------------------------------- 06.soft_max_occupancy

def _softmax_cases():
    occ, valid = _occ_args(1, 6, 3, 30)
    valid[0, 0] = False
    small = Case("small", (occ, valid), grad_args=(0,), note="(B=1, N=6, I=3); point 0 has no valid candidate")
    return [small, Case("nine starts", _occ_args(2, 40, 9, 31), grad_args=(0,), note="(B=2, N=40, I=9)"),
            Case("sharpness 20", _occ_args(1, 12, 4, 34), kwargs={"sharpness": 20.0}, grad_args=(0,),
                 note="the sharpness argument scales the softmax's logits")]


def _softmax_hidden():
    occ, valid = _occ_args(2, 30, 9, 32, p_valid=0.2)
    occ_all, _ = _occ_args(1, 10, 4, 33)
    return [
        Case("mostly invalid", (occ, valid), grad_args=(0,)),
        Case("all invalid", (occ_all, torch.zeros(1, 10, 4, dtype=torch.bool)), grad_args=(0,),
             note="no candidate counts: 0 everywhere, and no NaN"),
        Case("sharper", (occ, valid), kwargs={"sharpness": 50.0}),
    ]


# ---------------------------------------------------------------- 06.implicit_training_step (capstone)

def _arm_step_args(pose, n, seed, dtype=torch.float64):
    """The two-bone arm in one pose: n posed samples, weights and capsule a little off the truth,
    roots found with the library's solver for those weights."""
    g = _g(seed)
    data = arm_data(n=n, seed=seed)
    W = (torch.tensor([[-4.0, 0, 0, 4], [4, 0, 0, -4]]) + 0.3 * torch.randn(2, 4, generator=g)).to(dtype)
    theta = (ARM_CAPSULE + 0.05 * torch.randn(7, generator=g)).to(dtype)
    T, x = data.transforms[pose].to(dtype), data.points[pose].to(dtype)
    roots, valid = find_roots(W, T, x)
    return (W, theta, T, x, data.inside[pose].to(dtype), roots, valid, ARM_JOINTS.to(dtype), ARM_PARENTS)


def _tree_step_args(J, n, seed, dtype=torch.float64):
    """A random skeleton of J joints with random bone transforms (small turns) and random affine
    weights: some starts converge, some do not."""
    g = _g(seed)
    joints, parents = _tree(J, seed)
    joints = (0.5 * joints).to(dtype)
    T = _transforms(1, J, seed + 1, dtype=dtype, angle=0.3, translation=0.1)[0]
    W = torch.randn(J, 4, generator=g, dtype=dtype)
    theta = torch.cat([joints[0], joints[-1], torch.tensor([0.4], dtype=dtype)])
    x = 0.8 * torch.randn(n, 3, generator=g, dtype=dtype)
    inside = (torch.rand(n, generator=g) < 0.4).to(dtype)
    roots, valid = find_roots(W, T, x)
    return (W, theta, T, x, inside, roots, valid, joints, parents)


def _no_valid_args():
    args = list(_tree_step_args(3, 6, 60))
    args[6] = torch.zeros_like(args[6])
    return tuple(args)


def _step_cases():
    return [
        Case("arm bent by 60 degrees", _arm_step_args(1, 40, 50),
             note="J = 2 bones, N = 40 posed points, I = 2 starts (float64)"),
        Case("random skeleton, no joint loss", _tree_step_args(4, 30, 51),
             kwargs={"joint_weight": 0.0, "sharpness": 10.0},
             note="J = 4, N = 30, joint_weight 0 and sharpness 10; some starts did not converge"),
        Case("no valid candidate", _no_valid_args(),
             note="every candidate invalid: o = 0, the occupancy gradient is zeros (not None)"),
    ]


def _step_hidden():
    return [
        Case("float32 arm", _arm_step_args(2, 60, 52, torch.float32)),
        Case("larger skeleton, sharper soft max", _tree_step_args(6, 50, 53),
             kwargs={"joint_weight": 1.0, "sharpness": 20.0}),
        Case("arm bent backwards", _arm_step_args(3, 80, 54)),
    ]


def _finite_step(case, outputs):
    if not all(np.all(np.isfinite(o)) for o in outputs):
        return "the loss or a gradient contains NaN or inf"
    return None


EXERCISES = [
    Exercise(name="06.implicit_gradient", points=2, function="implicit_gradient", reference=implicit_gradient,
             cases=_ig_cases, hidden_cases=_ig_hidden,
             atol=1e-5, rtol=1e-4,
             description="The implicit function theorem dx*/dsigma = -(dg/dx*)^-1 dg/dsigma, batched."),
    Exercise(name="06.implicit_correction", points=3, function="implicit_correction", reference=implicit_correction,
             cases=_correction_cases,
             hidden_cases=_correction_hidden, atol=1e-6, rtol=1e-5, properties=(_equals_x_star,),
             description="SNARF's correction x = x* - sg[J^-1] (g - sg[g]): value x*, gradient -J^-1 dg."),
    Exercise(name="06.joint_targets", points=2, function="joint_targets", reference=joint_targets,
             cases=_joints_cases, hidden_cases=_joints_hidden,
             atol=1e-6, rtol=1e-6,
             outputs=("points", "targets"),
             description="SNARF's joint-loss samples: joint positions and their one-hot target weights."),
    Exercise(name="06.soft_max_occupancy", points=2, function="soft_max_occupancy", reference=soft_max_occupancy,
             cases=_softmax_cases,
             hidden_cases=_softmax_hidden, atol=1e-5, rtol=1e-4,
             description="Training-time soft maximum of the candidates' occupancy."),
    Exercise(name="06.implicit_training_step", points=5, function="implicit_training_step",
             reference=implicit_training_step, cases=_step_cases, hidden_cases=_step_hidden,
             atol=1e-6, rtol=1e-4, properties=(_finite_step,), time_limit=20.0,
             outputs=("loss", "grad_weight_params", "grad_occupancy_params"),
             description="Capstone: one SNARF training step (implicit correction at the roots, soft "
                         "maximum, BCE + joint loss) and its gradients, built from your earlier functions."),
]
