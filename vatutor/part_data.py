"""Data, training and evaluation of the articulated occupancy models of ``vatutor.parts`` (lecture 04).

- ``occupancy_dataset``: per pose, points uniform in the posed body's box and near its surface,
  labelled by the exact inside test, with the part of the nearest vertex
- ``train_occupancy``: BCE on those points plus NASA's part loss (re-exported by ``parts``)
- ``evaluation_set`` / ``predict`` / ``part_label_accuracy``: NASA's test protocol
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from .body import BodyModel, default_body, load
from .checks import check_tensor
from .geometry import bounding_box, labelled_points, nearest
from .memory import reuse_freed_blocks
from .nn import fit

__all__ = ["OccupancyData", "occupancy_dataset", "train_occupancy", "EvaluationSet", "evaluation_set", "predict",
           "part_label_accuracy"]


# ---------------------------------------------------------------- data

class OccupancyData(NamedTuple):
    """Posed bodies with labelled points.

    points (P, N, 3), occupancy (P, N) float 0/1, part (P, N) int64 part of the
    nearest surface vertex (its skinning argmax), transforms (P, J, 4, 4),
    vertices (P, V, 3) posed surfaces, pose (P, J, 3).
    """
    points: torch.Tensor
    occupancy: torch.Tensor
    part: torch.Tensor
    transforms: torch.Tensor
    vertices: torch.Tensor
    pose: torch.Tensor


def _posed(body, pose):
    check_tensor("pose", pose, ("P", body.num_joints, 3))
    with torch.no_grad():
        return body(pose=pose)


def occupancy_dataset(pose: torch.Tensor, n_uniform: int = 4000, n_near: int = 8000,
                      sigmas=(0.01, 0.04), padding: float = 0.05, seed: int = 0,
                      body: BodyModel | None = None) -> OccupancyData:
    """Training points for each pose: uniform in the posed body's padded box and near its
    surface (Gaussian offsets of scale sigma), labelled by ``inside_mesh``.

    pose (P, J, 3)  ->  OccupancyData with N = n_uniform + n_near points per pose.
    """
    body = body if body is not None else default_body()
    labels = torch.as_tensor(body.asset.part_labels)
    out = _posed(body, pose)
    pts, occ, part = [], [], []
    for i, v in enumerate(out.vertices):
        p, inside = labelled_points(v, body.faces, bounding_box(v, padding), n_uniform, n_near, sigmas,
                                    seed + 2 * i, seed + 2 * i + 1)
        pts.append(p)
        occ.append(inside.float())
        part.append(labels[nearest(p, v)[1]])
    return OccupancyData(torch.stack(pts), torch.stack(occ), torch.stack(part), out.transforms,
                         out.vertices, pose)


def train_occupancy(model: nn.Module, data: OccupancyData, steps: int = 300, poses_per_step: int = 4,
                    points_per_pose: int = 512, lr: float = 1e-2, aux_weight: float = 0.1,
                    aux_vertices: int = 128, seed: int = 0, desc: str | None = None,
                    progress: bool = True, dense_parts: float = 0.0) -> list:
    """Fit a model by binary cross-entropy on the labelled points, plus NASA's part loss.

    L = BCE(O(p | theta), o*) + lambda [ mean_{v, b} (o_b(v) - [b = l_v])^2
                                          + mu mean_{p, b} s_p (o_b(p) - o*(p) [b = l_p])^2 ]

    where v are surface vertices of the posed body and l_v = argmax_b w_vb the
    part of the largest skinning weight (NASA's part loss; only for part
    models; lambda = ``aux_weight``). The second term (mu = ``dense_parts``,
    off by default) extends the same one-hot targets to the training points
    p, with l_p the part of the nearest surface vertex and s_p = 1 where part
    l_p is evaluated (inside its box for ``BoxedParts``): not in NASA, but it
    trains a CPU-sized model in far fewer steps. Each step draws
    ``poses_per_step`` poses and ``points_per_pose`` points of each.
    Returns the loss per step. The step's part activations, (K, b n, hidden) tensors of
    10 MB, would otherwise be given back to the system and faulted in again at every step
    (``memory.reuse_freed_blocks``).
    """
    reuse_freed_blocks()
    labels = torch.as_tensor(load().part_labels)
    P, N = data.occupancy.shape
    V = data.vertices.shape[1]
    has_parts = hasattr(model, "part_occupancy")
    K = getattr(model, "num_parts", 0)

    def loss(step):
        which = torch.randint(P, (poses_per_step,))
        idx = torch.randint(N, (poses_per_step, points_per_pose))
        pts = data.points[which[:, None], idx]
        target = data.occupancy[which[:, None], idx]
        T = data.transforms[which]
        if not has_parts:
            return nn.functional.binary_cross_entropy(model(pts, T).clamp(1e-6, 1 - 1e-6), target)
        vid = torch.randint(V, (aux_vertices,))
        both = torch.cat([pts, data.vertices[which][:, vid]], 1)
        parts = model.part_occupancy(both, T)                            # (b, n + a, K)
        occ = model.compose(parts[:, :points_per_pose])
        bce = nn.functional.binary_cross_entropy(occ.clamp(1e-6, 1 - 1e-6), target)
        onehot = nn.functional.one_hot(labels[vid], K).to(parts.dtype)
        aux = ((parts[:, points_per_pose:] - onehot) ** 2).mean()
        if dense_parts:
            owner = nn.functional.one_hot(data.part[which[:, None], idx], K).to(parts.dtype)
            # only where the owner part can answer (inside its box for boxed models)
            weight = (model.part_support(pts, T).to(parts.dtype) * owner).sum(-1, keepdim=True)
            err = (parts[:, :points_per_pose] - owner * target[..., None]) ** 2
            aux = aux + dense_parts * (weight * err).mean()
        return bce + aux_weight * aux

    name = desc or f"training {getattr(model, 'kind', type(model).__name__)}"
    return fit(model, loss, steps, lr, seed=seed, desc=name, progress=progress, lr_decay=0.1)


# ---------------------------------------------------------------- evaluation

class EvaluationSet(NamedTuple):
    """Test points with exact labels, NASA's protocol: uniform in the padded box, and near
    the surface. uniform, near (P, n, 3); uniform_occ, near_occ (P, n) bool;
    transforms (P, J, 4, 4); joints (P, J, 3) posed joints; vertices (P, V, 3)."""
    uniform: torch.Tensor
    near: torch.Tensor
    uniform_occ: torch.Tensor
    near_occ: torch.Tensor
    transforms: torch.Tensor
    joints: torch.Tensor
    vertices: torch.Tensor


def evaluation_set(pose: torch.Tensor, n: int = 20000, sigma: float = 0.01, padding: float = 0.1,
                   seed: int = 1000, body: BodyModel | None = None) -> EvaluationSet:
    """n uniform points in the padded box and n near-surface points (sigma) per pose, with
    their exact inside/outside labels (``metrics.occupancy_iou``'s protocol, sampled once
    so that several models are scored on the same points).  pose (P, J, 3)."""
    body = body if body is not None else default_body()
    out = _posed(body, pose)
    U, Nr, Uo, No = [], [], [], []
    for i, v in enumerate(out.vertices):
        p, inside = labelled_points(v, body.faces, bounding_box(v, padding), n, n, (sigma,),
                                    seed + 2 * i, seed + 2 * i + 1)
        U.append(p[:n]), Nr.append(p[n:])
        Uo.append(inside[:n]), No.append(inside[n:])
    return EvaluationSet(torch.stack(U), torch.stack(Nr), torch.stack(Uo), torch.stack(No),
                         out.transforms, out.joints, out.vertices)


@torch.no_grad()
def predict(model, points: torch.Tensor, transforms: torch.Tensor, chunk: int = 8192,
            **kwargs) -> torch.Tensor:
    """Model occupancy in chunks without autograd.  points (B, N, 3) -> (B, N).

    Each evaluation takes at most ``chunk`` points over the whole batch (``chunk // B`` of each
    pose): a part model holds (B, n, K, hidden) activations, 31 MB per layer for 8192 points with
    K = 24 parts of width 40, whatever the number of poses.
    """
    step = max(1, chunk // max(1, points.shape[0]))
    out = [model(points[:, s:s + step], transforms, **kwargs) for s in range(0, points.shape[1], step)]
    return torch.cat(out, 1)


@torch.no_grad()
def part_label_accuracy(model, ev: EvaluationSet, chunk: int = 8192) -> float:
    """Fraction of surface vertices whose winning part argmax_b o_b is the skinning argmax
    (evaluated ``chunk`` vertices at a time)."""
    labels = torch.as_tensor(load().part_labels)
    got = torch.cat([model.part_index(v[None, s:s + chunk], T[None])[0]
                     for v, T in zip(ev.vertices, ev.transforms)
                     for s in range(0, v.shape[0], chunk)])
    return float((got == labels.repeat(len(ev.vertices))).double().mean())


