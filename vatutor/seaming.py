"""Adjacent part seaming (APS), UNIF's fix for the cracks of rigid parts at the joints (lecture 10).

A rigid part p sees a posed point x in its bone frame, x_p = B_p^-1 x (``parts.to_bone_frames``).
Next to a joint Q shared with a neighbour part q, the surface of a real body does not move
rigidly with p: it is partly carried by q. With M = B_p^-1 B_q the neighbour's motion seen from
p (a rotation R(theta) about Q, both bones share the joint), a point that moves with weight w
with q sits at M^w applied to its rest position, so UNIF moves it back by the partial rotation

    x_p  <-  x_p + sum_{(p, q, Q)} ( R(w theta)^T (x_p - Q) + Q - x_p )        (one term per joint of p)

before part p's network sees it. The weight comes from "competing parts": with A the far end
of the neighbour's bone and B the far end of p's own bone (both seen from p, in p's frame),

    r_n = (x_p - Q).(A - Q) / |A - Q|^2,       r_s = (x_p - Q).(B - Q) / |B - Q|^2
    w   = e^(a r_n + b_n) / (e^(a r_n + b_n) + e^(a r_s + b_s)) = sigmoid(a (r_n - r_s) + beta),

beta = b_n - b_s; a and beta are learned per (part, joint) pair. At the joint w = sigmoid(beta)
(one half at beta = 0); deep inside part p, r_s > 0 > r_n and w -> 0: no correction.

Notation: B poses, N points, K parts, E (part, joint) pairs. Functional core only
(``rotation_vector``, ``section_normals``, ``seam_weights``, ``seam_local_points``); the model
that uses them is ``vatutor.unif.UNIF``.
"""
from __future__ import annotations

import torch

from .checks import check_tensor

__all__ = ["rotation_vector", "section_normals", "seam_weights", "seam_local_points"]


def rotation_vector(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle vector theta of rotation matrices (the inverse of ``body.rodrigues``).

    angle = atan2(|v|, (tr R - 1) / 2),  v = (R_32 - R_23, R_13 - R_31, R_21 - R_12) / 2,
    theta = angle v / |v|  (theta ~ v near the identity). Accurate for angles below ~175 deg.

    Args:
        R: (..., 3, 3) rotation matrices.
    Returns:
        (..., 3) axis-angle vectors (radians).
    """
    check_tensor("R", R, (..., 3, 3))
    v = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], -1) / 2
    s = v.norm(dim=-1, keepdim=True)                                  # sin(angle)
    c = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2])[..., None] - 1) / 2
    angle = torch.atan2(s, c)
    small = s < 1e-6
    factor = torch.where(small, torch.ones_like(s), angle / torch.where(small, torch.ones_like(s), s))
    return v * factor


def section_normals(joints: torch.Tensor, self_ends: torch.Tensor,
                    neighbour_ends: torch.Tensor) -> torch.Tensor:
    """The outward normal of a part's cut at a joint: the bisector plane of the two bones.

    n = normalize( u_n - u_s ),  u_n = (A - Q) / |A - Q|,  u_s = (B - Q) / |B - Q|

    with Q the joint, B the far end of the part's own bone and A that of the neighbour. The
    plane through Q normal to n halves the angle between the bones; n points out of the part,
    towards the neighbour (for a straight limb n = -u_s, along the bone).

    Args:
        joints, self_ends, neighbour_ends: (..., 3) Q, B and A (broadcastable).
    Returns:
        (..., 3) unit normals.
    """
    for name, x in (("joints", joints), ("self_ends", self_ends), ("neighbour_ends", neighbour_ends)):
        check_tensor(name, x, (..., 3))
    u_n = torch.nn.functional.normalize(neighbour_ends - joints, dim=-1)
    u_s = torch.nn.functional.normalize(self_ends - joints, dim=-1)
    return torch.nn.functional.normalize(u_n - u_s, dim=-1)


def seam_weights(points: torch.Tensor, joints: torch.Tensor, self_ends: torch.Tensor,
                 neighbour_ends: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """UNIF's "competing parts" weight of the neighbour bone for points near a joint.

    w = sigmoid( alpha (r_n - r_s) + beta ),   r_n = (P - Q).(A - Q) / |A - Q|^2,
                                               r_s = (P - Q).(B - Q) / |B - Q|^2

    (P a point, Q the joint, A / B the far ends of the neighbour / own bone), the same as
    e^(a r_n + b_n) / (e^(a r_n + b_n) + e^(a r_s + b_s)) with beta = b_n - b_s.

    Args:
        points: (..., 3) P; joints, self_ends, neighbour_ends: (..., 3) Q, B, A;
        alpha, beta: (...) per-pair parameters. All broadcast against each other.
    Returns:
        (...) weights in (0, 1), differentiable in every argument.
    """
    for name, x in (("points", points), ("joints", joints), ("self_ends", self_ends),
                    ("neighbour_ends", neighbour_ends)):
        check_tensor(name, x, (..., 3))
    d = points - joints
    qa, qb = neighbour_ends - joints, self_ends - joints
    r_n = (d * qa).sum(-1) / (qa * qa).sum(-1)
    r_s = (d * qb).sum(-1) / (qb * qb).sum(-1)
    return torch.sigmoid(alpha * (r_n - r_s) + beta)


def seam_local_points(local: torch.Tensor, self_part: torch.Tensor, joints: torch.Tensor,
                      self_ends: torch.Tensor, neighbour_ends: torch.Tensor, rotvecs: torch.Tensor,
                      alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Adjacent part seaming of the points in every part frame.

    x'_p = x_p + sum_{e : s(e) = p} ( R(w_e theta_e)^T (x_p - Q_e) + Q_e - x_p ),
    w_e  = seam_weights(x_p, Q_e, B_e, A_e, alpha_e, beta_e)

    for each pair e = (part s(e), joint Q_e, neighbour) with theta_e the rotation vector of the
    neighbour relative to the part (M_e = B_s^-1 B_n), R(.) Rodrigues' formula.

    Args:
        local: (B, N, K, 3) points in the K part frames, x_p.
        self_part: (E,) int64 part s(e) of each pair.
        joints: (E, 3) joint Q_e in the frame of s(e);  self_ends: (E, 3) far end B_e of the
            part's own bone (same frame);  neighbour_ends: (B, E, 3) far end A_e of the
            neighbour's bone seen from s(e) in each pose.
        rotvecs: (B, E, 3) theta_e per pose;  alpha, beta: (E,).
    Returns:
        (B, N, K, 3) seamed points (unchanged where a part has no pair).
    """
    check_tensor("local", local, ("B", "N", "K", 3))
    B, N, K, _ = local.shape
    check_tensor("self_part", self_part, ("E",), dtype=torch.int64)
    E = self_part.shape[0]
    check_tensor("joints", joints, (E, 3), dtype=local.dtype)
    check_tensor("self_ends", self_ends, (E, 3), dtype=local.dtype)
    check_tensor("neighbour_ends", neighbour_ends, (B, E, 3), dtype=local.dtype)
    check_tensor("rotvecs", rotvecs, (B, E, 3), dtype=local.dtype)
    check_tensor("alpha", alpha, (E,), dtype=local.dtype)
    check_tensor("beta", beta, (E,), dtype=local.dtype)
    if E and (int(self_part.min()) < 0 or int(self_part.max()) >= K):
        raise ValueError(f"self_part: expected part indices in [0, {K}), got {self_part.tolist()}")
    x = local[:, :, self_part]                                         # (B, N, E, 3)
    w = seam_weights(x, joints, self_ends, neighbour_ends[:, None], alpha, beta)   # (B, N, E)
    # R(phi k)^T d = d cos(phi) - (k x d) sin(phi) + k (k . d)(1 - cos(phi)),  phi = w |theta|:
    # Rodrigues' formula applied to the vector, without building the (B, N, E, 3, 3) matrices
    angle = rotvecs.norm(dim=-1, keepdim=True)                        # (B, E, 1)
    k = (rotvecs / angle.clamp(min=1e-12))[:, None]                   # (B, 1, E, 3)
    phi = w[..., None] * angle[:, None]                               # (B, N, E, 1)
    d = x - joints
    c, s = torch.cos(phi), torch.sin(phi)
    rotated = d * c - torch.cross(k.expand_as(d), d, dim=-1) * s + k * (k * d).sum(-1, keepdim=True) * (1 - c)
    return local.index_add(2, self_part, rotated - d)                 # R^T (x - Q) + Q - x
