"""Lecture 06's seeded experiments: learning forward skinning from posed occupancy, and the
implicit gradient through the root finder checked three ways.

- ``training_poses``: the "train" split with every joint turned a little (so every bone moves)
- ``learning_experiment``: SNARF's losses vs the ablation without priors vs the true weights
  (``weights_agreement``, ``agreement_per_bone``, ``posed_iou``; ``format_learning`` prints it)
- ``RootProblem`` / ``root_problem`` / ``root_residual``: float64 test beds with known roots
- ``implicit_gradient_check``: finite differences, unrolled autograd, a custom Function, gradcheck
- ``unrolling_study``: memory and error of backpropagating through k solver steps
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from ..body import default_body, rodrigues
from ..checks import check_tensor
from ..geometry import sample_near_surface, sample_surface
from ..poses import clamp_to_limits, named_pose, split as pose_split
from ..rootfind import ImplicitRoot, broyden, broyden_unrolled, implicit_root, row_jacobian, saved_bytes
from ..skinning import (CanonicalSpace, ForwardSkinning, MLPWeights, VoxelWeights, canonical_space,
                        default_weights, forward_lbs, posed_training_data, relative_transforms,
                        train_forward_skinning)
from .lecture05 import mean_posed_iou

__all__ = ["training_poses", "joint_turns", "weights_agreement", "agreement_per_bone", "posed_iou", "LEARNING_VARIANTS", "LEARNING_SEARCH", "learning_experiment", "format_learning",
           "RootProblem", "root_problem", "root_residual", "implicit_gradient_check", "unrolling_study"]


def weights_agreement(weights: nn.Module, space: CanonicalSpace | None = None, n_points: int = 20_000,
                      seed: int = 0) -> dict:
    """How close a canonical weight field is to the body's own weights, on its surface.

    On n points uniform by area on the canonical surface, with true weights
    w_true interpolated from the vertices (barycentric):

        l1     = mean_x sum_k |w_k(x) - w_true,k(x)|       (0 = equal, 2 = disjoint)
        argmax = share of points with argmax_k w_k(x) = argmax_k w_true,k(x)

    Returns {"l1", "argmax", "points" (n, 3), "bone" (n,) the learned argmax,
    "true_bone" (n,)}.
    """
    space = space if space is not None else canonical_space()
    pts, _, face, bary = sample_surface(space.vertices, space.faces, n_points, seed)
    w_true = (space.weights[space.faces[face]] * bary[..., None].to(space.weights.dtype)).sum(1)
    with torch.no_grad():
        w = weights(pts)
    bone, true_bone = w.argmax(-1), w_true.argmax(-1)
    return {"l1": float((w - w_true).abs().sum(-1).mean()), "argmax": float((bone == true_bone).float().mean()),
            "points": pts, "bone": bone, "true_bone": true_bone}


def agreement_per_bone(agreement: dict, num_joints: int = 24) -> dict:
    """Per true bone k, from a ``weights_agreement`` result: the share of the surface samples
    whose true argmax is k ("share", summing to 1 over the bones) and the share of those whose
    learned argmax is k too ("argmax"; NaN for a bone that owns no sample).

    Returns {"share": (J,), "argmax": (J,)} float tensors.
    """
    bone, true_bone = agreement["bone"], agreement["true_bone"]
    count = torch.bincount(true_bone, minlength=num_joints).float()
    hits = torch.bincount(true_bone[bone == true_bone], minlength=num_joints).float()
    return {"share": count / count.sum(), "argmax": hits / count}


def training_poses(n: int = 8, jitter_degrees: float = 15.0, seed: int = 0) -> torch.Tensor:
    """Lecture 06's training poses: ``n`` poses of the "train" split (walks, arm swings, shallow
    squats) with every joint turned a little more, so that every bone moves against its
    neighbours in some pose:

        theta_j = clamp(theta_train,j + u_j),   u_j ~ U(-a, a)^3,  a = jitter_degrees

    per joint j but the root (axis-angle components, clamped to ``poses.JOINT_LIMITS``; turning
    the root would turn the whole body, which tells no bones apart). jitter_degrees 0 gives the
    plain "train" split.
    Returns (n, J, 3).
    """
    if jitter_degrees < 0:
        raise ValueError(f"jitter_degrees: expected a non-negative angle, got {jitter_degrees}")
    base = pose_split("train", n)
    g = torch.Generator().manual_seed(seed + 1000)
    u = (2 * torch.rand(base.shape, generator=g, dtype=base.dtype) - 1) * (jitter_degrees * math.pi / 180)
    u[:, 0] = 0.0                               # the root: turning the whole body tells no bones apart
    return clamp_to_limits(base + u)


def joint_turns(poses: torch.Tensor, canonical: str = "star") -> torch.Tensor:
    """How far each joint turns away from the canonical pose, at most over a set of poses.

        turn_j = max_p angle(R_j(theta_p) R_j(theta_star)^T)     (degrees)

    R_j is joint j's rotation in its parent's frame, so turn_j is how much bone j moves
    against its parent: bone j is told apart from its parent by posed shapes only where it is
    not 0.  poses (P, J, 3) -> (J,) degrees.
    """
    check_tensor("poses", poses, ("P", "J", 3))
    R = rodrigues(poses)                                                  # (P, J, 3, 3)
    R0 = rodrigues(named_pose(canonical, dtype=poses.dtype))              # (1, J, 3, 3)
    cos = ((R @ R0.transpose(-1, -2)).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).amax(0)


def posed_iou(model: ForwardSkinning, split: str = "test_ood", n_poses: int = 2, n_points: int = 5000,
              seed: int = 0, space: CanonicalSpace | None = None) -> dict:
    """Mean IoU (uniform / near surface, ``metrics.occupancy_iou``) of a forward-skinning
    model's posed occupancy against the posed body, over ``n_poses`` poses of ``split``."""
    fields = {"model": lambda x, pose, T: model(x[None], T)[0]}
    return mean_posed_iou(fields, split, n_poses, n_points, seed, space)["model"]


LEARNING_VARIANTS = {
    "learned": {"learn_weights": True},                                   # SNARF: BCE + joint + bone losses
    "no_priors": {"learn_weights": True, "joint_loss": 0.0, "bone_loss": 0.0},   # the ablation
    "true_weights": {"learn_weights": False},                             # reference: the body's weights
}


# the training search: baked roots of one posed point closer than 0.1 mm are refined once
LEARNING_SEARCH = {"merge_below": 1e-4}


def learning_experiment(seed: int = 0, n_train: int = 8, steps: int = 600, n_points: int = 2000,
                        variants=tuple(LEARNING_VARIANTS), eval_poses: int = 2, eval_points: int = 5000,
                        jitter_degrees: float = 15.0, progress: bool = True) -> dict:
    """The lecture's experiment, seeded: train each variant of ``LEARNING_VARIANTS`` on the same
    posed samples of ``n_train`` training poses (``training_poses(n_train, jitter_degrees)``) with
    the same budget and search (``LEARNING_SEARCH``), then measure the weights
    (``weights_agreement``) and the posed IoU on unseen "test_ood" poses (``posed_iou``).

    Returns {"table": {variant: {"l1", "argmax", "iou_uniform", "iou_near"}},
    "models": {variant: ForwardSkinning}, "agreement": {variant: weights_agreement(...)},
    "poses": (n_train, J, 3) the training poses}.
    """
    space = canonical_space()
    poses = training_poses(n_train, jitter_degrees)
    data = posed_training_data(poses, n_points, seed, space=space)
    table, models, agreement = {}, {}, {}
    for name in variants:
        model = train_forward_skinning(poses, steps=steps, seed=seed, progress=progress, desc=name, data=data,
                                       space=space, **LEARNING_SEARCH, **LEARNING_VARIANTS[name])
        agreement[name] = weights_agreement(model.weights, space, seed=seed)
        iou = posed_iou(model, "test_ood", eval_poses, eval_points, seed, space)
        table[name] = {"l1": agreement[name]["l1"], "argmax": agreement[name]["argmax"], **iou}
        models[name] = model
    return {"table": table, "models": models, "agreement": agreement, "poses": poses}


def format_learning(table: dict) -> str:
    """The experiment's table as text: one row per variant."""
    lines = [f"{'variant':14s} {'weights L1':>10s} {'argmax match':>13s} {'IoU uniform':>12s} {'IoU near':>9s}"]
    for name, r in table.items():
        lines.append(f"{name:14s} {r['l1']:10.3f} {r['argmax']:13.3f} {r['iou_uniform']:12.3f} {r['iou_near']:9.3f}")
    return "\n".join(lines)


class RootProblem(NamedTuple):
    """Posed points whose canonical roots are known, in float64 (lecture 06's test bed).

    weights: the field w(x) (VoxelWeights or MLPWeights); params: {name: tensor}
    the differentiable parameters sigma (posed points x' (N, 3), transforms
    (1, J, 4, 4), and the field's own tensors); canonical: (N, 3) the true
    roots x with d(x) = x'.
    """
    weights: nn.Module
    params: dict
    canonical: torch.Tensor


def root_problem(field: str = "body", n_points: int = 8, seed: int = 0) -> RootProblem:
    """A float64 root problem d(x) = x': "body" uses the course body's voxel weights, an
    unseen pose and canonical points 1 cm around the surface; "random" a random 4-bone
    field (MLPWeights 2 x 16), random rigid bones and random points in a 1 m box."""
    g = torch.Generator().manual_seed(seed)
    if field == "body":
        body = default_body()
        space = canonical_space(body)
        grid = default_weights(space)
        weights = VoxelWeights(grid.grid.double(), grid.bounds.double())
        pose = pose_split("test_ood", 1, seed=seed + 1)
        T = relative_transforms(body(pose=pose).transforms, space.transforms).double()
        x = sample_near_surface(space.vertices, space.faces, n_points, (0.01,), seed).double()
    elif field == "random":
        weights = MLPWeights(4, hidden=16, layers=2, seed=seed).double()
        T = torch.eye(4, dtype=torch.float64).repeat(1, 4, 1, 1)
        T[0, :, :3, :3] = rodrigues(0.5 * torch.randn(4, 3, generator=g, dtype=torch.float64))
        T[0, :, :3, 3] = 0.2 * torch.randn(4, 3, generator=g, dtype=torch.float64)
        x = torch.rand(n_points, 3, generator=g, dtype=torch.float64) - 0.5
    else:
        raise ValueError(f"field: expected 'body' or 'random', got {field!r}")
    with torch.no_grad():
        posed = forward_lbs(x[None], weights(x)[None], T)[0]
    params = {"posed": posed, "transforms": T, **{f"w.{k}": v for k, v in _field_tensors(weights).items()}}
    return RootProblem(weights, params, x)


def _field_tensors(weights: nn.Module) -> dict:
    return dict(weights.named_parameters()) if isinstance(weights, MLPWeights) else {"grid": weights.grid}


def root_residual(problem: RootProblem, params: dict):
    """g(x; sigma) = d(x) - x' of a ``RootProblem``, with sigma taken from ``params``
    (same keys as ``problem.params``).  Returns g: x (M, 3) [, index (M,)] -> (M, 3)."""
    tensors = {k[2:]: v for k, v in params.items() if k.startswith("w.")}

    def g(x, index=None):
        xp = params["posed"] if index is None else params["posed"][index]
        w = torch.func.functional_call(problem.weights, tensors, (x,))
        return forward_lbs(x[None], w[None], params["transforms"])[0] - xp
    return g


def _solve(problem: RootProblem, params: dict, max_steps: int = 50, x0: torch.Tensor | None = None):
    """Roots (M, 3) for parameters ``params`` (no graph), Broyden from x0 (default: the
    known roots at sigma_0) to |g| < 1e-12."""
    g = root_residual(problem, params)
    x0 = problem.canonical if x0 is None else x0
    with torch.no_grad():
        J0 = torch.linalg.inv(row_jacobian(g, x0))
        r = broyden(g, x0, J0, max_steps, converged_below=1e-12, diverged_above=10.0)
    return r.x


def _leaves(problem: RootProblem) -> dict:
    """Fresh leaf copies of the problem's parameters, requiring gradients."""
    return {k: t.detach().clone().requires_grad_(True) for k, t in problem.params.items()}


def _gradients(problem: RootProblem, loss: torch.Tensor, leaves: dict) -> dict:
    """{name: dloss/dleaf}, zeros for parameters the loss does not depend on."""
    gs = torch.autograd.grad(loss, list(leaves.values()), allow_unused=True)
    return {k: torch.zeros_like(problem.params[k]) if g is None else g for k, g in zip(leaves, gs)}


def _flat(grads: dict) -> torch.Tensor:
    return torch.cat([g.reshape(-1) for g in grads.values()])


def implicit_gradient_check(field: str = "body", n_points: int = 8, unrolled_steps: int = 50,
                            eps: float = 1e-6, seed: int = 0, gradcheck: bool = True,
                            fast_gradcheck: bool = True) -> dict:
    """Check dx*/dsigma three ways (lecture 06), in float64, for L = sum v . x*(sigma).

    - finite differences: for each parameter group s and a random direction
      delta, (L(s + eps delta) - L(s - eps delta)) / 2 eps against <dL/ds, delta>
      from ``rootfind.implicit_root``;
    - unrolled autograd: the gradient through ``unrolled_steps`` Broyden
      steps from starts 1 cm off the roots (``rootfind.broyden_unrolled``);
    - the custom autograd Function ``rootfind.ImplicitRoot`` (same formula,
      other mechanism);
    - ``torch.autograd.gradcheck`` of x*(x', transforms) (``fast_gradcheck``: torch's
      fast mode, which checks random projections of the Jacobian).

    Relative errors are |a - b| / |b| over all entries of a group.
    Returns {"finite_differences": {group: rel}, "unrolled": rel,
    "custom_function": rel, "gradcheck": bool or None, "max_rel_error"}.
    """
    problem = root_problem(field, n_points, seed)
    g0 = torch.Generator().manual_seed(seed + 1)
    v = torch.randn(n_points, 3, generator=g0, dtype=torch.float64)
    names = list(problem.params)

    def root_of(params):
        return implicit_root(root_residual(problem, params), _solve(problem, params))

    leaves = _leaves(problem)
    grads = _gradients(problem, (root_of(leaves) * v).sum(), leaves)
    ref = _flat(grads)

    def rel(a, b):
        return float((a - b).norm() / b.norm().clamp_min(1e-300))

    fd = {}
    for k in names:
        delta = torch.randn(problem.params[k].shape, generator=g0, dtype=torch.float64)
        delta = delta / delta.norm()
        with torch.no_grad():
            plus = {**problem.params, k: problem.params[k] + eps * delta}
            minus = {**problem.params, k: problem.params[k] - eps * delta}
            lp = (_solve(problem, plus) * v).sum()
            lm = (_solve(problem, minus) * v).sum()
        fd[k] = rel((lp - lm) / (2 * eps), (grads[k] * delta).sum())

    # unrolled: the same iterations recorded by autograd
    leaves_u = _leaves(problem)
    g_u = root_residual(problem, leaves_u)
    x0 = problem.canonical + 0.01 * torch.randn(n_points, 3, generator=g0, dtype=torch.float64)
    J0 = torch.linalg.inv(row_jacobian(g_u, x0)).detach()
    xu = broyden_unrolled(g_u, x0, J0, unrolled_steps)
    unrolled = rel(_flat(_gradients(problem, (xu * v).sum(), leaves_u)), ref)

    # the custom autograd Function
    leaves_c = _leaves(problem)

    def residual_c(x, *tensors):
        return root_residual(problem, dict(zip(names, tensors)))(x)

    xc = ImplicitRoot.apply(residual_c, _solve(problem, problem.params), *leaves_c.values())
    custom = rel(_flat(_gradients(problem, (xc * v).sum(), leaves_c)), ref)

    passed = None
    if gradcheck:
        def root_of_posed(posed, transforms):
            return root_of({**problem.params, "posed": posed, "transforms": transforms})
        passed = torch.autograd.gradcheck(root_of_posed, (leaves["posed"], leaves["transforms"]), eps=eps,
                                          atol=1e-6, rtol=1e-4, fast_mode=fast_gradcheck)
    return {"finite_differences": fd, "unrolled": unrolled, "custom_function": custom, "gradcheck": passed,
            "max_rel_error": max(max(fd.values()), unrolled, custom)}


def unrolling_study(steps=(1, 2, 5, 10, 20, 50), field: str = "body", n_points: int = 1000,
                    start_offset: float = 0.02, seed: int = 0) -> dict:
    """Backpropagating through the solver's iterations vs the implicit gradient, per number of steps.

    For L = sum v . x* on ``n_points`` points of ``root_problem(field)``, with
    starts ``start_offset`` m off the roots:

    - unrolled: autograd through k Broyden steps (``rootfind.broyden_unrolled``);
    - implicit: the solver run without a graph for at most k steps, then
      ``rootfind.implicit_root``.

    Memory is the bytes autograd keeps for the backward pass
    (``rootfind.saved_bytes``). The gradient error is relative to the
    implicit gradient at the converged root (all parameters together).
    Returns {k: {"unrolled_bytes", "implicit_bytes", "unrolled_error", "residual"
    (max |g| after k unrolled steps)}}.
    """
    problem = root_problem(field, n_points, seed)
    gen = torch.Generator().manual_seed(seed + 2)
    v = torch.randn(n_points, 3, generator=gen, dtype=torch.float64)
    x0 = problem.canonical + start_offset * torch.randn(n_points, 3, generator=gen, dtype=torch.float64)

    def grad_of(x, params):
        return _flat(_gradients(problem, (x * v).sum(), params))

    def implicit(params, k):
        return implicit_root(root_residual(problem, params), _solve(problem, params, k, x0))

    p = _leaves(problem)
    reference = grad_of(implicit(p, 50), p)
    out = {}
    for k in steps:
        p = _leaves(problem)
        g = root_residual(problem, p)
        J0 = torch.linalg.inv(row_jacobian(g, x0)).detach()
        xu, unrolled_bytes = saved_bytes(lambda: broyden_unrolled(g, x0, J0, k))
        err = float((grad_of(xu, p) - reference).norm() / reference.norm())
        p = _leaves(problem)
        _, implicit_bytes = saved_bytes(lambda: implicit(p, k))
        with torch.no_grad():
            res = float(g(xu).norm(dim=-1).max())
        out[k] = {"unrolled_bytes": unrolled_bytes, "implicit_bytes": implicit_bytes, "unrolled_error": err,
                  "residual": res}
    return out
