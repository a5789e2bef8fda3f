"""Skinning models around a canonical occupancy: forward (SNARF) and backward (Neural-GIF) (lecture 05).

- ``ForwardSkinning``: canonical weights w(x); the canonical correspondences of a posed point
  are the roots of d(x) = sum_k w_k(x) B_k x = x', found by Broyden from SNARF's starts;
  o(x') = max_{i valid} f(x_i*)
- ``find_correspondences``: the same search as a plain function of tensors (lecture 05's
  capstone): voxel weights (grid, bounds), starts, Broyden with masks, best iterate
- ``BackwardSkinning``: weights predicted in posed space, x = (sum_k w_k B_k)^-1 x',
  o(x') = f(x + f_d(x, theta)); trained by ``train_backward`` on ``posed_training_data``
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from ..body import BodyModel, blend_transforms, default_body
from ..checks import check_tensor
from ..geometry import bounding_box, labelled_points, nearest
from ..grids import grid_points, sample_corner_grid
from ..nn import MLP, fit, flush_denormals, positional_encoding, seeded
from ..rootfind import RootResult, broyden, broyden_columns
from .fields import CanonicalSpace, MLPWeights, VoxelWeights, canonical_space
from .ops import (SNARF_BONES, backward_lbs, coinciding_bones, distinct_roots, initial_guesses,
                  inverse_3x3, posed_occupancy, relative_transforms)

__all__ = ["Correspondences", "ForwardSkinning", "find_correspondences", "BackwardSkinning", "posed_training_data",
           "train_backward", "train_canonical_weights"]


class Correspondences(NamedTuple):
    """Canonical candidates of posed points, one per start.

    canonical (B, N, I, 3); valid (B, N, I) bool (converged);
    residual (B, N, I) |d(x*) - x'|; steps (B, N, I) Broyden steps taken.
    """
    canonical: torch.Tensor
    valid: torch.Tensor
    residual: torch.Tensor
    steps: torch.Tensor


class ForwardSkinning(nn.Module):
    """SNARF: pose-independent canonical weights w(x) and a canonical occupancy f.

    Posed occupancy o(x') = max over valid roots x* of d(x*) = x' of f(x*),
    with d(x) = sum_k w_k(x) B_k x.

    Args:
        weights: a field points (M, 3) -> (M, J): ``VoxelWeights`` (baked
            transforms are used when ``bake=True``) or ``MLPWeights``.
        occupancy: the canonical occupancy f, points (M, 3) -> (M,).
        bones: indices of the starting bones (default: SNARF's nine).
        max_steps, converged_below, diverged_above: Broyden's settings.
        search_grid: for a weight network, ``((X, Y, Z), bounds (2, 3))``: every search first
            bakes the current w(x) into that voxel grid, finds the roots of the baked blend
            (fast), then refines each converged one with the exact field (at most
            ``refine_steps`` Broyden steps); valid = converged in the exact field. None
            (default): Broyden on the exact field from the starts.
        merge_below: in a baked search (``bake`` or ``search_grid``), starts of one posed point
            whose iterates come within this distance (m) are solved once
            (``rootfind.broyden_columns``); with ``search_grid`` each distinct baked root is
            also refined once. 0 (default): never.
    """

    def __init__(self, weights: nn.Module, occupancy: nn.Module | None = None, bones=None,
                 bake: bool = True, max_steps: int = 50, converged_below: float = 1e-5,
                 diverged_above: float = 1.0, joint_names=None, search_grid=None, refine_steps: int = 10,
                 merge_below: float = 0.0):
        super().__init__()
        if search_grid is not None:
            resolution, bounds = search_grid
            check_tensor("search_grid bounds", bounds, (2, 3))
            if len(tuple(resolution)) != 3 or min(int(r) for r in resolution) < 2:
                raise ValueError(f"search_grid: expected ((X, Y, Z), bounds) with at least 2 samples per "
                                 f"axis, got resolution {resolution}")
            search_grid = (tuple(int(r) for r in resolution), bounds)
        self.search_grid, self.refine_steps = search_grid, refine_steps
        self.merge_below = merge_below
        self.weights, self.occupancy = weights, occupancy
        if bones is None:
            names = joint_names if joint_names is not None else default_body().joint_names
            bones = [names.index(n) for n in SNARF_BONES]
        self.register_buffer("bones", torch.as_tensor(bones, dtype=torch.long))
        self.bake = bake and isinstance(weights, VoxelWeights)
        self.max_steps, self.converged_below, self.diverged_above = max_steps, converged_below, diverged_above

    def deform(self, canonical: torch.Tensor, pose_index: torch.Tensor, transforms: torch.Tensor,
               baked: torch.Tensor | None = None):
        """d(x) = sum_k w_k(x) B_k x for points of several poses.

        canonical (M, 3); pose_index (M,) which pose each point belongs to
        (sorted); transforms (B, J, 4, 4); baked: ``VoxelWeights.bake(transforms)``
        permuted to (B, 12, Z, Y, X), or None.
        Returns posed points (M, 3) and the blended 3x3 parts A (M, 3, 3).
        """
        B, J = transforms.shape[:2]
        counts = torch.bincount(pose_index, minlength=B).tolist()
        parts = canonical.split(counts)
        if baked is not None:
            T = torch.cat([sample_corner_grid(baked[b], self.weights.bounds, x) for b, x in enumerate(parts)])
        else:
            T = torch.cat([blend_transforms(self.weights(x)[None], transforms[b:b + 1])[0, :, :3, :].reshape(-1, 12)
                           for b, x in enumerate(parts)])
        T = T.reshape(-1, 3, 4)
        A = T[:, :, :3]
        return (A * canonical[:, None, :]).sum(-1) + T[:, :, 3], A

    def correspondences(self, posed_points: torch.Tensor, transforms: torch.Tensor) -> Correspondences:
        """All canonical candidates x_i* of posed points x' (B, N, 3), from I starts each.

        Starts x_i^0 = B_i^-1 x'; J^-1 starts as the inverse of the blended
        3x3 part at x_i^0; valid = converged (|d(x*) - x'| < 1e-5). Starts
        of bones that moved alike (transforms equal to 1e-7 per entry) are
        solved once. With ``bake`` the search samples the baked blend
        sum_k w_k B_k from a ``grids.CornerTable`` (Fast-SNARF) and runs
        ``rootfind.broyden_columns`` on all starts of all poses at once.
        """
        check_tensor("transforms", transforms, ("B", "J", 4, 4))
        B, _ = transforms.shape[:2]
        check_tensor("posed_points", posed_points, (B, "N", 3))
        N, I = posed_points.shape[1], len(self.bones)
        with torch.no_grad():
            x0 = initial_guesses(posed_points, transforms, self.bones).reshape(-1, 3)    # (B N I, 3)
            first = coinciding_bones(transforms, self.bones)                      # (B, I)
            solve_bone = first == torch.arange(I)
            # problem m: pose b, point n, start i (in this order); copies take their original's row
            solved = torch.nonzero(solve_bone[:, None].expand(B, N, I).reshape(-1))[:, 0]
            row = torch.cumsum(solve_bone.long(), 1) - 1                          # (B, I) row among the solved
            count = solve_bone.sum(1)                                             # (B,) solved starts per point
            offset = torch.cumsum(count * N, 0) - count * N                       # first row of pose b
            point = torch.arange(N).repeat(B)                                     # (B N,)
            source = (offset.repeat_interleave(N) + point * count.repeat_interleave(N))[:, None] \
                + torch.gather(row, 1, first).repeat_interleave(N, 0)             # (B N, I) row of each start
            xs = x0.index_select(0, solved)
            pose_index = solved // (N * I)
            target = posed_points.reshape(-1, 3).index_select(0, solved // I)
            if self.bake:
                r = self._baked_search(xs, target, pose_index, transforms, group=solved // I)
            elif self.search_grid is not None:
                r = self._two_stage_search(xs, target, pose_index, transforms, group=solved // I)
            else:
                d0, A0 = self.deform(xs, pose_index, transforms)

                def residual(x, index):
                    return self.deform(x, pose_index[index], transforms)[0] - target[index]

                J_inv0 = torch.linalg.inv_ex(A0).inverse        # a singular blend diverges instead of raising
                r = broyden(residual, xs, J_inv0, self.max_steps, self.converged_below,
                            self.diverged_above, g0=d0 - target)
        source = source.reshape(-1)

        def spread(values):
            return values.index_select(0, source).reshape(B, N, I, *values.shape[1:])

        return Correspondences(spread(r.x), spread(r.converged), spread(r.residual), spread(r.steps))

    def _two_stage_search(self, x0, target, pose_index, transforms, group=None) -> RootResult:
        """Roots of the baked current weights, then refined in the exact field (``search_grid``).

        With ``merge_below`` > 0 and ``group`` (M,) (the posed point of each start, consecutive),
        baked roots of one point closer than ``merge_below`` are refined once: the first of them
        in start order is, its copies take its result."""
        (X, Y, Z), bounds = self.search_grid
        grid = self.weights(grid_points(bounds.to(x0.dtype), (X, Y, Z))).reshape(X, Y, Z, -1)
        coarse = self._baked_search(x0, target, pose_index, transforms, VoxelWeights(grid, bounds))
        ok = torch.nonzero(coarse.converged)[:, 0]
        source = torch.arange(len(ok))                  # converged problem -> its row among the refined
        merge = group is not None and self.merge_below > 0 and len(ok) > 0
        if merge:
            original = self._first_close_root(coarse.x[ok], group[ok])      # (K,) positions in ok
            refined_pos = torch.nonzero(original == torch.arange(len(ok)))[:, 0]
            source = torch.cumsum(original == torch.arange(len(ok)), 0).sub_(1)[original]
            refined = ok[refined_pos]
        else:
            refined = ok
        xs, index, tg = coarse.x[refined], pose_index[refined], target[refined]
        d0, A0 = self.deform(xs, index, transforms)

        def residual(x, i):
            return self.deform(x, index[i], transforms)[0] - tg[i]

        fine = broyden(residual, xs, torch.linalg.inv_ex(A0).inverse, self.refine_steps, self.converged_below,
                       self.diverged_above, g0=d0 - tg)
        fine = RootResult(*(t.index_select(0, source) for t in fine)) if merge else fine
        x, res = coarse.x.clone(), coarse.residual.clone()
        x[ok], res[ok] = fine.x, fine.residual
        converged = torch.zeros_like(coarse.converged)
        converged[ok] = fine.converged
        steps = coarse.steps.clone()
        steps[ok] += fine.steps
        diverged = coarse.diverged.clone()
        diverged[ok] = fine.diverged
        return RootResult(x, res, converged, diverged, steps)

    def _first_close_root(self, x, group):
        """For roots x (K, 3) with labels group (K,) (sorted): the position of the first root of
        the same group within ``merge_below`` of each (itself if none is earlier; a copy of a copy
        gets the first's).  -> (K,) int64."""
        K = x.shape[0]
        start = torch.searchsorted(group, group)                              # first row of each group
        pos = torch.arange(K) - start
        width = int(pos.max()) + 1
        slots = torch.full((K, width), -1, dtype=torch.long)                  # row (group start) -> members
        slots[start, pos] = torch.arange(K)
        members = slots[start]                                                # (K, width): own group's rows
        d = (x[members.clamp_min(0)] - x[:, None]).norm(dim=-1)              # (K, width)
        close = (d < self.merge_below) & (members >= 0) & (pos[:, None] >= torch.arange(width))
        first = members.gather(1, close.int().argmax(1, keepdim=True))[:, 0]
        while True:
            up = first[first]
            if torch.equal(up, first):
                return first
            first = up

    def _baked_search(self, x0, target, pose_index, transforms, weights=None, group=None) -> RootResult:
        """Broyden on the baked blend, problems as columns: x0, target (M, 3); pose_index (M,).

        d(x) = A(x) x + t(x) with [A | t](x) trilinear in the baked grid; J^-1 starts as A(x0)^-1.
        """
        table = (weights if weights is not None else self.weights).blend_table(transforms)
        first_row = pose_index.to(x0.dtype) * table.cells
        xs, target = x0.t().contiguous(), target.t().contiguous()              # (3, M)

        def residual(x, target, first_row):
            T = table(x, first_row).t().contiguous()                           # (12, K): rows of [A | t]
            out = torch.addcmul(T[3::4], T[0::4], x[0])
            return out.addcmul_(T[1::4], x[1]).addcmul_(T[2::4], x[2]).sub_(target)

        T0 = table(xs, first_row).t().contiguous()
        g0 = torch.addcmul(T0[3::4], T0[0::4], xs[0]).addcmul_(T0[1::4], xs[1]).addcmul_(T0[2::4], xs[2])
        A0 = T0.reshape(3, 4, -1)[:, :3]                                       # (3, 3, M)
        r = broyden_columns(residual, xs, inverse_3x3(A0), g0.sub_(target), (target, first_row),
                            self.max_steps, self.converged_below, self.diverged_above,
                            group=group, merge_below=self.merge_below if group is not None else 0.0,
                            keep_best=False)
        return r._replace(x=r.x.t())

    def forward(self, posed_points: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
        """Posed occupancy o(x') = max_{i valid} f(x_i*).  (B, N, 3), (B, J, 4, 4) -> (B, N)."""
        if self.occupancy is None:
            raise ValueError("occupancy: this ForwardSkinning has no canonical occupancy network")
        c = self.correspondences(posed_points, transforms)
        # copies of the same root need f only once (max ignores the zeros)
        distinct = distinct_roots(c.canonical, c.valid)
        occ = torch.zeros(c.valid.shape, dtype=posed_points.dtype)
        with torch.no_grad(), flush_denormals():
            occ[distinct] = self.occupancy(c.canonical[distinct])
        return posed_occupancy(occ, distinct)


def find_correspondences(posed_points: torch.Tensor, transforms: torch.Tensor, bones: torch.Tensor,
                         weight_grid: torch.Tensor, bounds: torch.Tensor, max_steps: int = 50,
                         converged_below: float = 1e-5, diverged_above: float = 1.0):
    """SNARF's correspondence search with voxel weights, as a function of tensors.

    For every posed point x' and every start bone i, solve g(x) = d(x) - x' = 0 with
    d(x) = sum_k w_k(x) B_k x and w(x) trilinear in ``weight_grid`` (``VoxelWeights``):

        x^0 = B_i^-1 x'                          (initial_guesses)
        J^-1 = [sum_k w_k(x^0) B_k]_{3x3}^-1      (the first inverse Jacobian)
        repeat at most max_steps times, for the problems still active:
            dx = -J^-1 g(x);  x <- x + dx;  J^-1 <- broyden_update(J^-1, dx, g(x_new) - g(x_old))
            keep the iterate with the smallest |g| seen
            converged where |g| < converged_below, diverged where |g| > diverged_above (both stop)

    Equal to ``ForwardSkinning(VoxelWeights(weight_grid, bounds), bones=bones,
    bake=False).correspondences`` (it is that solver, ``rootfind.broyden``).

    Args:
        posed_points: (B, N, 3) x'; transforms: (B, J, 4, 4) canonical -> posed B_k.
        bones: (I,) int64 start bones; weight_grid: (X, Y, Z, J) weights on a
            corner-aligned grid over bounds (2, 3).
    Returns:
        canonical (B, N, I, 3) the best iterate of every start and valid (B, N, I)
        bool (converged).
    """
    check_tensor("transforms", transforms, ("B", "J", 4, 4))
    check_tensor("posed_points", posed_points, (transforms.shape[0], "N", 3), dtype=transforms.dtype)
    check_tensor("weight_grid", weight_grid, ("X", "Y", "Z", transforms.shape[1]), dtype=transforms.dtype)
    check_tensor("bounds", bounds, (2, 3), dtype=transforms.dtype)
    search = ForwardSkinning(VoxelWeights(weight_grid, bounds), bones=torch.as_tensor(bones), bake=False,
                             max_steps=max_steps, converged_below=converged_below,
                             diverged_above=diverged_above)
    c = search.correspondences(posed_points, transforms)
    return c.canonical, c.valid


class BackwardSkinning(nn.Module):
    """Neural-GIF style backward skinning around a canonical occupancy f.

    w = softmax(f_c(gamma(x'), theta)),  x = (sum_k w_k B_k)^-1 x',  o = f(x + f_d(x, theta)).

    f_c: MLP (4 x 128) on the positional encoding gamma of the posed point
    (4 frequencies) and the flattened pose theta (3J numbers); f_d: a small
    MLP on (x, theta) whose last layer starts at zero. f is shared with the
    forward model and kept fixed, so the two models differ only in how they skin.
    """

    def __init__(self, occupancy: nn.Module, num_joints: int = 24, hidden: int = 128, layers: int = 4,
                 displacement_hidden: int = 64, n_freqs: int = 4, seed: int = 0):
        super().__init__()
        self.n_freqs, self.num_joints = n_freqs, num_joints
        with seeded(seed):
            self.weight_net = MLP(3 * (2 * n_freqs + 1) + 3 * num_joints, num_joints, hidden, layers,
                                  "softplus")
            self.displacement_net = MLP(3 + 3 * num_joints, 3, displacement_hidden, 2, "softplus")
        nn.init.zeros_(self.displacement_net.out.weight)
        self.occupancy = occupancy

    @staticmethod
    def _with_pose(features, pose):
        B, N = features.shape[:2]
        return torch.cat([features, pose.reshape(B, 1, -1).expand(B, N, -1)], -1)

    def weight_logits(self, posed_points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """f_c(gamma(x'), theta).  (B, N, 3), (B, J, 3) -> (B, N, J) logits."""
        check_tensor("pose", pose, ("B", self.num_joints, 3))
        check_tensor("posed_points", posed_points, (pose.shape[0], "N", 3))
        return self.weight_net(self._with_pose(positional_encoding(posed_points, self.n_freqs), pose))

    def weights(self, posed_points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """w = softmax(f_c(gamma(x'), theta)).  (B, N, 3), (B, J, 3) -> (B, N, J)."""
        return torch.softmax(self.weight_logits(posed_points, pose), -1)

    def displacement(self, canonical_points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """Delta x = f_d(x, theta).  (B, N, 3), (B, J, 3) -> (B, N, 3)."""
        return self.displacement_net(self._with_pose(canonical_points, pose))

    def canonicalize(self, posed_points, pose, transforms):
        """x + f_d(x, theta) with x = (sum_k w_k B_k)^-1 x'.  -> (B, N, 3)."""
        x = backward_lbs(posed_points, self.weights(posed_points, pose), transforms)
        return x + self.displacement(x, pose)

    def forward(self, posed_points: torch.Tensor, pose: torch.Tensor, transforms: torch.Tensor):
        """Posed occupancy o(x') = f(x + f_d(x, theta)).  (B, N, 3), (B, J, 3), (B, J, 4, 4) -> (B, N)."""
        return self.occupancy(self.canonicalize(posed_points, pose, transforms))


def posed_training_data(poses: torch.Tensor, n_points: int = 4000, seed: int = 0,
                        body: BodyModel | None = None, space: CanonicalSpace | None = None):
    """Posed supervision for backward skinning, per pose theta of (P, J, 3).

    Points: half within 1-4 cm of the posed surface, half uniform in its box;
    labels: exact inside test; target weights: the body's weights at the
    nearest posed vertex, as Neural-GIF supervises.
    Returns points (P, n, 3), occupancy (P, n), weights (P, n, J) and the
    relative transforms (P, J, 4, 4).
    """
    body = body if body is not None else default_body()
    space = space if space is not None else canonical_space(body)
    out = body(pose=poses)
    T = relative_transforms(out.transforms, space.transforms)
    P, O, W = [], [], []
    for i, v in enumerate(out.vertices):
        pts, inside = labelled_points(v, body.faces, bounding_box(v, 0.1), n_points // 2, n_points - n_points // 2,
                                      (0.01, 0.04), seed + 7 * i + 1, seed + 7 * i, near_first=True)
        P.append(pts), O.append(inside.float()), W.append(body.lbs_weights[nearest(pts, v)[1]])
    return torch.stack(P), torch.stack(O), torch.stack(W), T


def train_backward(occupancy: nn.Module, poses: torch.Tensor, steps: int = 500, n_points: int = 2000,
                   poses_per_step: int = 4, batch: int = 512, lr: float = 5e-3,
                   displacement_loss: float = 10.0, seed: int = 0, progress: bool = True,
                   data=None) -> BackwardSkinning:
    """Train f_c and f_d on posed training poses (P, J, 3); f stays fixed.

    L = CE(w_body, w(x', theta))                       (skinning: -sum_k w_body,k log w_k)
        + BCE(f(x + f_d(x, theta)), 1[x' inside])      (occupancy, with x from sg[w])
        + lambda_d |f_d(x, theta)|^2                   (small displacements)

    These are Neural-GIF's skinning, occupancy and displacement terms; the
    occupancy term reaches f_d only (sg = stop gradient), because through a
    fixed f it would pull the weights towards shortcuts. ``data`` reuses
    ``posed_training_data(poses, n_points, seed)``.
    """
    pts, occ, w_target, T = data if data is not None else posed_training_data(poses, n_points, seed)
    check_tensor("poses", poses, (pts.shape[0], w_target.shape[-1], 3))
    model = BackwardSkinning(occupancy, num_joints=w_target.shape[-1], seed=seed)
    model.occupancy.requires_grad_(False)
    g = torch.Generator().manual_seed(seed)
    P, n, J = w_target.shape

    def loss(step):
        b = torch.randint(0, P, (poses_per_step,), generator=g)
        i = torch.randint(0, n, (poses_per_step, batch), generator=g)
        x = torch.gather(pts[b], 1, i[..., None].expand(-1, -1, 3))
        o = torch.gather(occ[b], 1, i)
        wt = torch.gather(w_target[b], 1, i[..., None].expand(-1, -1, J))
        logits = model.weight_logits(x, poses[b])
        skin = -(wt * torch.log_softmax(logits, -1)).sum(-1).mean()
        xc = backward_lbs(x, torch.softmax(logits, -1).detach(), T[b])
        dx = model.displacement(xc, poses[b])
        occupancy_term = nn.functional.binary_cross_entropy_with_logits(model.occupancy.logits(xc + dx), o)
        return skin + occupancy_term + displacement_loss * (dx ** 2).sum(-1).mean()

    params = list(model.weight_net.parameters()) + list(model.displacement_net.parameters())
    with flush_denormals():
        fit(model, loss, steps, lr, seed, desc="backward skinning", progress=progress, params=params,
            lr_decay=0.1)
    return model.eval().requires_grad_(False)


def train_canonical_weights(data, space: CanonicalSpace | None = None, steps: int = 300, batch: int = 2048,
                            lr: float = 5e-3, seed: int = 0, resolution=(64, 64, 16),
                            progress: bool = True) -> VoxelWeights:
    """Forward (canonical) weights learned from the backward model's supervision, baked into a grid.

    The backward model learns w(x', theta) from the body's weights w* at the nearest posed
    vertex (``posed_training_data``). The same targets, taken to canonical space by the
    targets themselves, x = (sum_k w*_k B_k)^-1 x' (``backward_lbs``), supervise a canonical
    field w(x) = softmax(20 MLP(x)) (``MLPWeights``, SNARF's form) with the same cross-entropy

        L = -sum_k w*_k log w_k(x)      (training points inside the canonical box)

    which is then sampled on a voxel grid over the box (Fast-SNARF bakes its MLP the same way).

    Args:
        data: ``posed_training_data(poses, ...)``: points (P, n, 3), occupancy, target weights
            (P, n, J), transforms (P, J, 4, 4).
        space: the canonical space (its box holds the grid).
    Returns:
        ``VoxelWeights`` of shape ``resolution``.
    """
    space = space if space is not None else canonical_space()
    pts, _, w_target, T = data
    with torch.no_grad():
        x = backward_lbs(pts, w_target, T).reshape(-1, 3)
    w_target = w_target.reshape(-1, w_target.shape[-1])
    lo, hi = space.bounds
    keep = ((x >= lo) & (x <= hi)).all(-1)
    x, w_target = x[keep], w_target[keep]
    field = MLPWeights(w_target.shape[-1], seed=seed)
    g = torch.Generator().manual_seed(seed)

    def loss(step):
        i = torch.randint(0, x.shape[0], (batch,), generator=g)
        return -(w_target[i] * torch.log(field(x[i]).clamp_min(1e-12))).sum(-1).mean()

    with flush_denormals():
        fit(field, loss, steps, lr, seed, desc="canonical weights", progress=progress, lr_decay=0.1)
    X, Y, Z = resolution
    with torch.no_grad():
        grid = field(grid_points(space.bounds, resolution)).reshape(X, Y, Z, -1)
    return VoxelWeights(grid, space.bounds)

