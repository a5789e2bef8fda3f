"""Outfits on the posed body: offset shirts that sag under gravity, and a skirt (lecture 08's data).

A clothed body in pose theta is built from the posed body M(theta) in two parts:

- **Offset garments** (a shirt, its sleeves): every covered vertex moves out along its normal and
  its loose parts sag under gravity,

      y_v = v + d_v n_v + s_v g,        g = (0, -1, 0) (world down),

  where d_v is the garment's offset (it grows towards the hem and the sleeve ends: a *wide* shirt)
  and s_v the sag of its loose parts. Because g is fixed in the world, a sleeve slides down the
  arm when it hangs and back towards the shoulder when the arm is raised: a pose-dependent effect
  that skinning a garment template with the body cannot produce.
- **A skirt**: a separate open surface that hangs from the waist in the world's vertical. Its ring
  at height t below the waist, at angle phi, has radius

      r(t, phi) = max( r_waist(phi) (1 + flare t),  h_t(phi) + offset ),
      h_t(phi)  = softmax_v <v - c(t), e_phi>   over leg vertices v near height t,

  the (soft) support function of the legs' cross-section: the skirt covers both legs and
  stretches between them when they part, as cloth does (and as LBS of a skirt template, which
  follows one leg or the other, does not).

The *scan* of a clothed body is the outer surface only: body faces hidden under the skirt are
dropped, and n points are sampled uniformly by area, each with its face normal.

Notation: B poses, V body vertices, N scan points. Metres, Y up, the body faces +Z.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import numpy as np
import torch

from ..body import load
from ..checks import check_tensor
from ..geometry import vertex_normals
from .regions import REGIONS
from .topology import smooth_vertex_values

__all__ = ["Outfit", "OUTFITS", "outfit", "ClothedMesh", "garment_fields", "clothed_mesh", "GRAVITY"]

GRAVITY = (0.0, -1.0, 0.0)


@dataclasses.dataclass(frozen=True)
class Outfit:
    """Parameters of a generated outfit (metres).

    shirt_offset: offset d of the shirt at the chest; shirt_flare: extra offset at the hem and
    the sleeve ends (a wide shirt); shirt_sag: gravity sag s of the loose parts;
    hem_height: rest height of the shirt's hem; sleeve: sleeve length as a fraction of the
    upper arm (0: sleeveless); skirt_length: length of the skirt below the waist (0: none);
    skirt_flare: relative widening of the skirt per unit t; skirt_offset: gap between the legs'
    envelope and the skirt.
    """
    name: str
    shirt_offset: float = 0.012
    shirt_flare: float = 0.04
    shirt_sag: float = 0.03
    hem_height: float = 0.10
    sleeve: float = 0.7
    skirt_length: float = 0.0
    skirt_flare: float = 0.25
    skirt_offset: float = 0.015


OUTFITS = {
    "wide_shirt": Outfit("wide_shirt", shirt_offset=0.015, shirt_flare=0.05, shirt_sag=0.035,
                         hem_height=0.02, sleeve=0.8),
    "shirt_skirt": Outfit("shirt_skirt", shirt_offset=0.01, shirt_flare=0.015, shirt_sag=0.015,
                          hem_height=0.20, sleeve=0.5, skirt_length=0.5, skirt_flare=0.3),
}


def outfit(name: str) -> Outfit:
    """An outfit of OUTFITS by name ("wide_shirt", "shirt_skirt")."""
    if name not in OUTFITS:
        raise ValueError(f"unknown outfit {name!r}; outfits are: {', '.join(OUTFITS)}")
    return OUTFITS[name]


@functools.lru_cache(maxsize=8)
def garment_fields(clothes: Outfit) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-vertex offset d_v and sag s_v of the outfit's shirt on the rest body.

    Coverage: the torso (not head, neck, legs or arms) above the hem, and the upper arm up to
    ``sleeve`` of its length. Looseness l_v in [0, 1] grows towards the hem and the sleeve end;
    d_v = c_v (offset + flare l_v^2), s_v = c_v sag l_v^2 with the coverage c_v smoothed over the
    mesh (a few neighbour averages) so the garment's edge is a short ramp, not a step.
    Returns d (V,), s (V,) float32.
    """
    a = load()
    v, labels, names = a.vertices, a.part_labels, a.joint_names
    j = {n: i for i, n in enumerate(names)}
    torso_parts = [j[n] for n in REGIONS["torso"]]
    neck_y = a.joints[j["neck"]][1] - 0.03
    torso = np.isin(labels, torso_parts) & (v[:, 1] > clothes.hem_height) & (v[:, 1] < neck_y)
    loose = np.clip((neck_y - v[:, 1]) / (neck_y - clothes.hem_height), 0, 1) ** 2 * torso
    covered = torso.astype(np.float64)
    for side in ("left", "right"):
        sh, el = a.joints[j[f"{side}_shoulder"]], a.joints[j[f"{side}_elbow"]]
        axis = el - sh
        t = (v - sh) @ axis / (axis @ axis)
        arm = (labels == j[f"{side}_shoulder"]) & (t < clothes.sleeve)
        covered = np.maximum(covered, arm)
        if clothes.sleeve > 0:
            loose = np.maximum(loose, arm * np.clip(t / clothes.sleeve, 0, 1) ** 2)
    c = np.clip(smooth_vertex_values(covered, a.faces, 3), 0, 1)
    looseness = smooth_vertex_values(loose, a.faces, 3)
    d = c * (clothes.shirt_offset + clothes.shirt_flare * looseness)
    s = c * clothes.shirt_sag * looseness
    return torch.as_tensor(d, dtype=torch.float32), torch.as_tensor(s, dtype=torch.float32)


class ClothedMesh(NamedTuple):
    """The outer surface of a clothed body: vertices (V', 3), faces (F', 3), and which faces
    belong to the skirt (F',) bool."""
    vertices: torch.Tensor
    faces: torch.Tensor
    is_skirt: torch.Tensor


# ---------------------------------------------------------------- the skirt

@functools.lru_cache(maxsize=1)
def _skirt_rest_data():
    a = load()
    j = {n: i for i, n in enumerate(a.joint_names)}
    legs = np.isin(a.part_labels, [j[n] for n in REGIONS["legs"]])
    waist_y = a.joints[j["pelvis"]][1] + 0.07
    ring = legs & (np.abs(a.vertices[:, 1] - waist_y) < 0.012)
    return torch.as_tensor(np.nonzero(legs)[0]), torch.as_tensor(np.nonzero(ring)[0])


def _soft_support(points: torch.Tensor, center: torch.Tensor, directions: torch.Tensor,
                  temperature: float) -> torch.Tensor:
    """Soft support function h(phi) = tau log sum_v exp(<v - c, e_phi> / tau).

    points (P, 2) horizontal (x, z) coordinates; center (2,); directions (M, 2) -> (M,).
    """
    proj = (points - center) @ directions.T                          # (P, M)
    return temperature * torch.logsumexp(proj / temperature, 0)


def _skirt(vertices: torch.Tensor, clothes: Outfit, rings: int = 40, angles: int = 96):
    """Skirt grid (rings x angles) hanging from the posed waist, and the body faces it hides.

    vertices (V, 3) posed body. Returns skirt vertices (rings * angles, 3), skirt faces
    (2 (rings - 1) angles, 3) (outward), and a function hidden(q (Q, 3)) -> (Q,) bool telling
    which body points lie inside the skirt.
    """
    leg_idx, ring_idx = _skirt_rest_data()
    legs, ring = vertices[leg_idx], vertices[ring_idx]
    c_waist = ring.mean(0)
    phi = torch.arange(angles, dtype=vertices.dtype) * (2 * torch.pi / angles)
    e = torch.stack([torch.sin(phi), torch.cos(phi)], -1)            # (M, 2): (x, z); phi=0 faces +Z
    r_waist = _soft_support(ring[:, [0, 2]], c_waist[[0, 2]], e, 0.01)
    t = torch.linspace(0, 1, rings, dtype=vertices.dtype)
    ys = c_waist[1] - t * clothes.skirt_length
    radius = []
    for k in range(rings):
        near = (legs[:, 1] - ys[k]).abs() < 0.02
        r = r_waist * (1 + clothes.skirt_flare * t[k])
        if bool(near.any()) and k > 0:
            h = _soft_support(legs[near][:, [0, 2]], c_waist[[0, 2]], e, 0.01) + clothes.skirt_offset
            r = torch.maximum(r, h)
        radius.append(r)
    radius = torch.stack(radius)                                     # (K, M)
    # cloth does not fold inwards: smooth around each ring and never narrow going down
    kernel = torch.tensor([1.0, 2.0, 3.0, 2.0, 1.0], dtype=radius.dtype) / 9
    padded = torch.cat([radius[:, -2:], radius, radius[:, :2]], 1)
    radius = torch.nn.functional.conv1d(padded[:, None], kernel[None, None])[:, 0]
    radius = torch.cummax(radius, 0).values
    xz = c_waist[[0, 2]] + radius[..., None] * e                     # (K, M, 2)
    verts = torch.stack([xz[..., 0], ys[:, None].expand(-1, angles), xz[..., 1]], -1).reshape(-1, 3)
    k, m = torch.meshgrid(torch.arange(rings - 1), torch.arange(angles), indexing="ij")
    a, b = k * angles + m, k * angles + (m + 1) % angles
    c, d = a + angles, b + angles
    # phi grows clockwise seen from above (x = sin, z = cos); this winding points outward
    faces = torch.cat([torch.stack([a, c, b], -1), torch.stack([b, c, d], -1)]).reshape(-1, 3)

    def hidden(q: torch.Tensor) -> torch.Tensor:
        tq = (c_waist[1] - q[:, 1]) / clothes.skirt_length
        inside_height = (tq > 0) & (tq < 1)
        rel = q[:, [0, 2]] - c_waist[[0, 2]]
        ang = torch.atan2(rel[:, 0], rel[:, 1]) % (2 * torch.pi)
        ki = (tq.clamp(0, 1) * (rings - 1)).round().long()
        mi = (ang / (2 * torch.pi) * angles).round().long() % angles
        return inside_height & (rel.norm(dim=-1) < radius[ki, mi])

    return verts, faces, hidden


# ---------------------------------------------------------------- clothed surfaces

def clothed_mesh(vertices: torch.Tensor, clothes: Outfit | str) -> ClothedMesh:
    """The clothed surface of one posed body.

    y_v = v + d_v n_v + s_v g on the body (d, s from ``garment_fields``), then, if the outfit has
    a skirt, the skirt surface is added and the body faces whose centroid it hides are dropped.

    vertices (V, 3) posed body vertices -> ClothedMesh (vertices, faces, is_skirt).
    """
    clothes = outfit(clothes) if isinstance(clothes, str) else clothes
    a = load()
    check_tensor("vertices", vertices, (len(a.vertices), 3))
    faces = torch.as_tensor(a.faces)
    d, s = garment_fields(clothes)
    d, s = d.to(vertices.dtype), s.to(vertices.dtype)
    n = vertex_normals(vertices, faces)
    g = torch.tensor(GRAVITY, dtype=vertices.dtype)
    dressed = vertices + d[:, None] * n + s[:, None] * g
    if clothes.skirt_length <= 0:
        return ClothedMesh(dressed, faces, torch.zeros(len(faces), dtype=torch.bool))
    sv, sf, hidden = _skirt(vertices, clothes)
    keep = ~hidden(vertices[faces].mean(1))
    body_faces = faces[keep]
    all_v = torch.cat([dressed, sv])
    all_f = torch.cat([body_faces, sf + len(dressed)])
    is_skirt = torch.cat([torch.zeros(len(body_faces), dtype=torch.bool),
                          torch.ones(len(sf), dtype=torch.bool)])
    return ClothedMesh(all_v, all_f, is_skirt)
