"""Learning forward skinning from posed occupancy alone: SNARF in miniature (lecture 06).

- ``joint_targets``, ``bone_samples``: where weights and occupancy are known without data
- ``soft_max_occupancy``: o(x') = sum_i softmax_i(s f(x_i*)) f(x_i*) (training-time max)
- ``differentiable_occupancy``: roots without a graph, then the implicit gradient
  dx*/dsigma = -J^-1 dd/dsigma (``rootfind.implicit_root``)
- ``train_forward_skinning``: BCE on posed occupancy plus the joint and bone priors
"""
from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from ..body import check_parents, default_body
from ..checks import check_tensor
from ..nn import fit, flush_denormals
from ..rootfind import implicit_root
from .fields import CanonicalOccupancy, CanonicalSpace, MLPWeights, canonical_space, default_weights
from .ops import distinct_roots
from .models import ForwardSkinning, posed_training_data

__all__ = ["joint_targets", "bone_samples", "soft_max_occupancy", "differentiable_occupancy",
           "ForwardTraining", "train_forward_skinning"]


def joint_targets(joints: torch.Tensor, parents: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """SNARF's joint-loss samples: where the weights are known without any data.

    Every joint k is a sample with target one-hot(k); every joint c with a
    parent p = parent(c) is also a sample with target one-hot(p) (the bone
    p -> c ends there). Under the squared error a joint between two bones
    is therefore pulled to 0.5 / 0.5.

    Args:
        joints: (J, 3) canonical joint positions; parents: (J,) int64, -1 for the root.
    Returns:
        points (K, 3) and targets (K, J), K = J + (number of joints with a parent).
    """
    check_tensor("joints", joints, ("J", 3))
    parents = check_parents(parents, joints.shape[0])
    J = joints.shape[0]
    child = torch.nonzero(parents >= 0)[:, 0]
    points = torch.cat([joints, joints[child]])
    labels = torch.cat([torch.arange(J), parents[child].long()])
    return points, nn.functional.one_hot(labels, J).to(joints.dtype)


def bone_samples(joints: torch.Tensor, parents: torch.Tensor, per_bone: int = 5,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """SNARF's bone-loss samples: points on the segments parent(c) -> c, all occupied.

    x = j_p + s (j_c - j_p),  s = clamp(linspace(0, 1, per_bone) + 0.1 n, 0, 1),  n ~ N(0, 1)

    Args:
        joints: (J, 3); parents: (J,) int64, -1 for the root.
    Returns:
        (K * per_bone, 3) points, K the number of bones.
    """
    check_tensor("joints", joints, ("J", 3))
    parents = check_parents(parents, joints.shape[0])
    child = torch.nonzero(parents >= 0)[:, 0]
    start, end = joints[parents[child].long()], joints[child]                    # (K, 3)
    s = torch.linspace(0, 1, per_bone, dtype=joints.dtype)
    s = (s + 0.1 * torch.randn(len(child), per_bone, generator=generator, dtype=joints.dtype)).clamp(0, 1)
    return (start[:, None] + s[..., None] * (end - start)[:, None]).reshape(-1, 3)


def soft_max_occupancy(canonical_occupancy: torch.Tensor, valid: torch.Tensor,
                       sharpness: float = 5.0) -> torch.Tensor:
    """SNARF's training-time composition of the candidates: a soft maximum.

        o(x') = sum_i a_i f(x_i*),   a = softmax_{i valid}(sharpness * f(x_i*))

    It tends to max_i f(x_i*) as sharpness grows, and lets the gradient
    reach every valid candidate. A point without valid candidates is empty.

    Args:
        canonical_occupancy: (B, N, I) f(x_i*) in [0, 1]; valid: (B, N, I) bool.
    Returns:
        (B, N) occupancy of the posed points.
    """
    check_tensor("canonical_occupancy", canonical_occupancy, ("B", "N", "I"))
    check_tensor("valid", valid, canonical_occupancy.shape, dtype=torch.bool)
    logits = torch.where(valid, sharpness * canonical_occupancy, torch.full_like(canonical_occupancy, -math.inf))
    a = torch.softmax(logits, -1).nan_to_num(0.0)                  # all invalid -> 0
    return (a * torch.where(valid, canonical_occupancy, torch.zeros_like(canonical_occupancy))).sum(-1)


def differentiable_occupancy(model: ForwardSkinning, posed_points: torch.Tensor,
                             transforms: torch.Tensor, sharpness: float = 5.0) -> torch.Tensor:
    """Posed occupancy with gradients for the weights and the canonical occupancy (training).

    The roots x_i* are found without a graph (``ForwardSkinning.correspondences``);
    ``rootfind.implicit_root`` then attaches dx*/dsigma = -J^-1 dd/dsigma at
    every distinct valid root, and the candidates are composed with
    ``soft_max_occupancy``.

    posed_points (B, N, 3); transforms (B, J, 4, 4)  ->  (B, N) occupancy in [0, 1].
    """
    c = model.correspondences(posed_points, transforms)
    B, N, I = c.valid.shape
    keep = distinct_roots(c.canonical, c.valid)
    pose_index = torch.arange(B)[:, None, None].expand(B, N, I)[keep]
    target = posed_points[:, :, None].expand(B, N, I, 3)[keep]
    x = implicit_root(lambda x: model.deform(x, pose_index, transforms)[0] - target, c.canonical[keep])
    occ = torch.zeros(B, N, I, dtype=posed_points.dtype).masked_scatter(keep, model.occupancy(x))
    return soft_max_occupancy(occ, keep, sharpness)


@dataclasses.dataclass(frozen=True)
class ForwardTraining:
    """Settings of ``train_forward_skinning`` (SNARF in miniature), with the course's defaults.

    steps, lr: Adam's steps and learning rate (decayed 10x over the run);
    learn_weights: False keeps the body's true (voxel-baked) weights, the reference;
    joint_loss, bone_loss: lambda_j, lambda_b (0 disables a term: the ablation), active during the
    first ``prior_fraction`` of the steps; n_points: posed samples per pose; poses_per_step,
    batch: poses and points per step; weight_net: arguments of ``MLPWeights`` (default 3 x 64);
    search_steps: Broyden's step limit while training; search_grid: the resolution of the grid the
    current weights are baked into for the first stage of the search (``ForwardSkinning``), None to
    search the exact field only; merge_below: starts of one posed point whose baked roots (learned
    weights) or baked-search iterates (true weights) come this close (m) are solved once
    (``ForwardSkinning``; 0: never).
    """
    steps: int = 300
    learn_weights: bool = True
    joint_loss: float = 10.0
    bone_loss: float = 1.0
    prior_fraction: float = 0.25
    n_points: int = 2000
    poses_per_step: int = 2
    batch: int = 256
    lr: float = 5e-3
    weight_net: dict | None = None
    search_steps: int = 20
    search_grid: tuple | None = (32, 32, 8)
    merge_below: float = 0.0


def train_forward_skinning(poses: torch.Tensor, settings: ForwardTraining | None = None, *, seed: int = 0,
                           progress: bool = True, desc: str = "forward skinning", data=None,
                           space: CanonicalSpace | None = None, **overrides) -> ForwardSkinning:
    """SNARF in miniature: learn w(x) and f(x) from posed occupancy samples only.

        L = BCE(o(x'), 1[x' inside])                             (o from differentiable_occupancy)
            + lambda_j |w(j) - w_j|^2      (first steps only)    (joint_targets)
            + lambda_b BCE(f(b), 1)        (first steps only)    (bone_samples)

    No skinning weights are given: the posed samples carry only inside
    labels (``posed_training_data``; its nearest-vertex weights are unused).
    The joint and bone terms act during the first ``prior_fraction`` of
    the steps (SNARF: the first epoch) and are off afterwards.

    Args:
        poses: (P, J, 3) training poses.
        settings: a ``ForwardTraining``; keyword ``overrides`` replace its fields
            (``steps=100, learn_weights=False``, ...). learn_weights False keeps the
            body's true weights; only f is learned then, from the same data. The roots then
            depend on no learned parameter, so they are searched once for all training
            samples (and nothing is backpropagated through them).
            search_steps is Broyden's limit while training (Fast-SNARF trains with 10
            steps; the few starts still running after 20 cost time and rarely converge);
            the returned model searches with SNARF's 50.
        data: ``posed_training_data(poses, n_points, seed)`` to reuse; space: the canonical space.
    Returns:
        ForwardSkinning with the learned weights and canonical occupancy (eval mode).
    """
    unknown = set(overrides) - {f.name for f in dataclasses.fields(ForwardTraining)}
    if unknown:
        raise ValueError(f"unknown settings {sorted(unknown)}; ForwardTraining has "
                         f"{[f.name for f in dataclasses.fields(ForwardTraining)]}")
    cfg = dataclasses.replace(settings if settings is not None else ForwardTraining(), **overrides)
    steps, learn_weights, joint_loss, bone_loss = cfg.steps, cfg.learn_weights, cfg.joint_loss, cfg.bone_loss
    n_points, poses_per_step, batch = cfg.n_points, cfg.poses_per_step, cfg.batch
    space = space if space is not None else canonical_space()
    pts, occ, _, T = data if data is not None else posed_training_data(poses, n_points, seed, space=space)
    check_tensor("poses", poses, (pts.shape[0], space.weights.shape[1], 3))
    J = space.weights.shape[1]
    weights = (MLPWeights(J, seed=seed, **(cfg.weight_net or {"hidden": 64, "layers": 3})) if learn_weights
               else default_weights(space))
    search_grid = (cfg.search_grid, space.bounds) if learn_weights and cfg.search_grid is not None else None
    model = ForwardSkinning(weights, CanonicalOccupancy(space.bounds, seed=seed),
                            bake=not learn_weights, max_steps=cfg.search_steps, joint_names=default_body().joint_names,
                            search_grid=search_grid, merge_below=cfg.merge_below)
    joint_pts, joint_w = joint_targets(space.joints, space.parents)
    g = torch.Generator().manual_seed(seed)
    P, n = occ.shape
    prior_steps = int(cfg.prior_fraction * steps)

    fixed = None
    if not learn_weights:       # the roots depend on the weights only, so with the body's: search once
        with torch.no_grad():
            c = model.correspondences(pts, T)
            fixed = c.canonical, distinct_roots(c.canonical, c.valid)      # (P, n, I, 3), (P, n, I)

    def loss(step):
        b = torch.randint(0, P, (poses_per_step,), generator=g)
        i = torch.randint(0, n, (poses_per_step, batch), generator=g)
        x = torch.gather(pts[b], 1, i[..., None].expand(-1, -1, 3))
        if fixed is None:
            o = differentiable_occupancy(model, x, T[b])
        else:                   # no gradient through fixed roots: dx*/dsigma = 0 for every learned sigma
            roots, keep = fixed[0][b], fixed[1][b]
            I = keep.shape[-1]
            roots = torch.gather(roots, 1, i[..., None, None].expand(-1, -1, I, 3))
            keep = torch.gather(keep, 1, i[..., None].expand(-1, -1, I))
            f = torch.zeros(keep.shape, dtype=x.dtype).masked_scatter(keep, model.occupancy(roots[keep]))
            o = soft_max_occupancy(f, keep)
        o = o.clamp(1e-6, 1 - 1e-6)
        total = nn.functional.binary_cross_entropy(o, torch.gather(occ[b], 1, i))
        if step < prior_steps:
            if learn_weights and joint_loss > 0:
                total = total + joint_loss * ((model.weights(joint_pts) - joint_w) ** 2).sum(-1).mean()
            if bone_loss > 0:
                bones = bone_samples(space.joints, space.parents, generator=g)
                total = total + bone_loss * nn.functional.binary_cross_entropy_with_logits(
                    model.occupancy.logits(bones), torch.ones(len(bones)))
        return total

    params = list(model.occupancy.parameters()) + (list(weights.parameters()) if learn_weights else [])
    with flush_denormals():
        fit(model, loss, steps, cfg.lr, seed, desc=desc, progress=progress, params=params, lr_decay=0.1)
    model.max_steps, model.search_grid, model.merge_below = 50, None, 0.0
    return model.eval().requires_grad_(False)


