"""Open garments cut from the body's surface: open sheets (and thin closed shells) in code.

A garment is a region R of the body mesh (faces chosen in the rest pose by
the skinning weights of a set of joints and a height band), pushed outward
along the posed body's vertex normals:

    g_i = v_i + delta n_i,        i in R       (delta: the offset, metres)

Its boundary (neck, hem, sleeve ends) is left open, so the garment has no
inside: occupancy and signed distance are undefined for it, while the
unsigned distance u(p) = min_{q in garment} |p - q| is not. With
``closed=True`` the sheet gets a thickness t: an inner layer at
delta - t, stitched to the outer one along the boundary, which makes a
watertight thin shell (what a closed-surface representation would need).

Because the garment's vertices are body vertices, they move with the body:
``garment_region`` gives their indices (for skinning weights, lecture 08)
and ``garment_from_body`` cuts the same garment from any batch of posed
bodies with the same faces.
"""
from __future__ import annotations

import torch

from ..body import default_body
from ..checks import check_tensor
from ..geometry import vertex_normals
from .regions import garment_region
from .topology import boundary_edges

__all__ = ["garment_from_body", "garment"]


def garment_from_body(body_vertices: torch.Tensor, body_faces: torch.Tensor, kind: str = "shirt",
                      offset: float = 0.008, closed: bool = False,
                      thickness: float = 0.004) -> tuple[torch.Tensor, torch.Tensor]:
    """Cut a garment from posed bodies: g_i = v_i + offset n_i over the region of ``kind``.

    Args:
        body_vertices: (..., V, 3) posed body vertices (the course body's topology).
        body_faces: (F, 3) the body's faces (for the vertex normals n_i).
        kind: a key of GARMENTS ("shirt", "shorts").
        offset: delta, the distance of the garment outside the skin (metres).
        closed: False for the open sheet; True for a watertight shell with an inner
            layer at offset - thickness, stitched to the outer layer along the boundary.
        thickness: t of the closed shell (metres).
    Returns:
        vertices (..., P, 3) (P doubles when closed) and faces (Q, 3) int64, oriented
        with normals pointing away from the body.
    """
    check_tensor("body_vertices", body_vertices, (..., "V", 3))
    ids, faces = garment_region(kind)
    if int(ids.max()) >= body_vertices.shape[-2]:
        raise ValueError(f"body_vertices: expected the course body's vertices (..., V, 3) with "
                         f"V > {int(ids.max())}, got {tuple(body_vertices.shape)}")
    if closed and not 0 < thickness < 2 * offset + 1:
        raise ValueError(f"thickness: expected a positive thickness in metres, got {thickness}")
    normals = vertex_normals(body_vertices, body_faces)[..., ids, :]
    skin = body_vertices[..., ids, :]
    outer = skin + offset * normals
    if not closed:
        return outer, faces
    inner = skin + (offset - thickness) * normals
    P = len(ids)
    edges = boundary_edges(faces)                                   # (E, 2): a -> b on the outer layer
    a, b = edges[:, 0], edges[:, 1]
    # the wall runs b -> a on the outer layer (the opposite of the outer face's edge)
    wall = torch.cat([torch.stack([b, a, a + P], 1), torch.stack([b, a + P, b + P], 1)])
    all_faces = torch.cat([faces, faces.flip(1) + P, wall])
    return torch.cat([outer, inner], -2), all_faces


def garment(kind: str = "shirt", pose: torch.Tensor | None = None, betas: torch.Tensor | None = None,
            offset: float = 0.008, closed: bool = False,
            thickness: float = 0.004) -> tuple[torch.Tensor, torch.Tensor]:
    """A garment on one posed course body (rest pose and average shape by default).

    pose (1, J, 3) or None; betas (1, K) or None.
    Returns vertices (P, 3) float32 and faces (Q, 3) int64 (see garment_from_body).
    """
    body = default_body()
    if pose is not None:
        check_tensor("pose", pose, (1, body.num_joints, 3))
    if betas is not None:
        check_tensor("betas", betas, (1, body.num_betas))
    with torch.no_grad():
        out = body(betas=betas, pose=pose)
    v, f = garment_from_body(out.vertices[0], body.faces, kind, offset, closed, thickness)
    return v, f
