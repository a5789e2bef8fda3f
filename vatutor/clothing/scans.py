"""Simulated scans of clothed bodies and the garment template that plain LBS poses (lecture 08).

- ``clothed_scan``: n points uniform by area on each pose's clothed surface, with face normals
- ``garment_template``: the rest-pose scan with w(x) = the weights of the nearest body vertex
- ``skin_template``: x' = (sum_k w_k B_k) (sum_k w_k B0_k)^-1 x, n' = normalize(R n)
"""
from __future__ import annotations

from typing import NamedTuple

import torch

from ..body import BodyModel, blend_transforms
from ..checks import check_tensor
from ..geometry import nearest, sample_surface
from .outfits import Outfit, clothed_mesh

__all__ = ["clothed_scan", "GarmentTemplate", "garment_template", "skin_template"]


def clothed_scan(body: BodyModel, pose: torch.Tensor, clothes: Outfit | str, n: int = 20000,
                 seed: int = 0, betas: torch.Tensor | None = None):
    """Simulated scans: n points sampled uniformly by area on each pose's clothed surface.

    pose (B, J, 3) axis-angle; betas (B, K) or None. Returns points (B, n, 3) and unit
    outward normals (B, n, 3) (the normal of the face each point lies on). Deterministic for a
    seed (pose b uses seed + b).
    """
    check_tensor("pose", pose, ("B", body.num_joints, 3))
    out = body(betas, pose)
    pts, nrm = [], []
    for b in range(len(pose)):
        m = clothed_mesh(out.vertices[b], clothes)
        p, nb, *_ = sample_surface(m.vertices, m.faces, n, seed + b)
        pts.append(p)
        nrm.append(nb)
    return torch.stack(pts), torch.stack(nrm)


class GarmentTemplate(NamedTuple):
    """A clothed surface in the rest pose as points with normals, each with the skinning weights
    of its nearest body vertex: points (N, 3), normals (N, 3), weights (N, J)."""
    points: torch.Tensor
    normals: torch.Tensor
    weights: torch.Tensor


def garment_template(body: BodyModel, clothes: Outfit | str, n: int = 20000, seed: int = 0,
                     pose: torch.Tensor | None = None) -> GarmentTemplate:
    """The garment template for plain LBS: the clothed scan in the rest pose (or ``pose``
    (1, J, 3)), with w(x) = w_nearest body vertex(x).  -> GarmentTemplate (points, normals, weights)."""
    pose = torch.zeros(1, body.num_joints, 3) if pose is None else pose
    check_tensor("pose", pose, (1, body.num_joints, 3))
    pts, nrm = clothed_scan(body, pose, clothes, n, seed)
    rest = body(pose=pose).vertices[0]
    _, idx = nearest(pts[0], rest)
    return GarmentTemplate(pts[0], nrm[0], body.lbs_weights[idx])


def skin_template(template: GarmentTemplate, transforms: torch.Tensor,
                  rest_transforms: torch.Tensor | None = None):
    """Pose a garment template with linear blend skinning.

    x' = (sum_k w_k B_k) (sum_k w_k B0_k)^{-1} x,  n' = normalize(R n)  with R the 3x3 part.
    transforms (B, J, 4, 4) bone transforms of the target poses; rest_transforms (1, J, 4, 4)
    those of the template's pose (None: the rest pose, B0 = I).
    Returns points (B, N, 3) and normals (B, N, 3).
    """
    check_tensor("transforms", transforms, ("B", "J", 4, 4))
    B = transforms.shape[0]
    T = blend_transforms(template.weights.expand(B, -1, -1), transforms)
    if rest_transforms is not None:
        check_tensor("rest_transforms", rest_transforms, (1, transforms.shape[1], 4, 4))
        T0 = blend_transforms(template.weights[None], rest_transforms)
        T = T @ torch.linalg.inv(T0)
    pts = (T[..., :3, :3] @ template.points[..., None])[..., 0] + T[..., :3, 3]
    nrm = torch.nn.functional.normalize((T[..., :3, :3] @ template.normals[..., None])[..., 0], dim=-1)
    return pts, nrm
