"""Reconstruction metrics: the Occupancy Networks definitions, and Tatarchenko et al.'s F-score.

For a predicted surface P and a ground truth G (each sampled with many
points; 100k in the papers):

- IoU           = |A and B| / |A or B| of occupancies (o >= 0.5) on points
                  uniform in the padded box (and, separately, near the surface)
- accuracy      = mean_{p in P} min_{g in G} |p - g|        (prediction -> GT)
- completeness  = mean_{g in G} min_{p in P} |g - p|        (GT -> prediction)
- Chamfer-L1    = (accuracy + completeness) / 2
- Chamfer-L2    = (mean_p d(p, G)^2 + mean_g d(g, P)^2) / 2
- F-score(tau)  = 2 P R / (P + R),  precision P = frac{p : d(p, G) < tau},
                  recall R = frac{g : d(g, P) < tau};  tau = 1 cm by default
                  (Tatarchenko et al. 2019, "What do single-view 3D reconstruction
                  networks learn?"; not an Occupancy Networks metric)
- normal consistency = (mean_p |n_p . n_g(p)| + mean_g |n_g . n_p(g)|) / 2,
                  g(p) the nearest GT point of p (and vice versa)
- point-to-surface = mean_{p in P} min_{q in mesh G} |p - q| (exact, to triangles)

Distances are in the units of the input (metres here; the notebooks print mm).
"""
from __future__ import annotations

import numpy as np
import torch

from .checks import check_tensor
from .geometry import bounding_box, evaluate_field, labelled_points, nearest, sample_surface, unsigned_distance

__all__ = ["iou", "nearest_distances", "chamfer", "fscore", "normal_consistency",
           "point_to_surface", "surface_distance", "mesh_metrics", "occupancy_iou"]


def iou(occ_a: torch.Tensor, occ_b: torch.Tensor, threshold: float = 0.5) -> torch.Tensor:
    """|A and B| / |A or B| over the last dimension.

    occ_a, occ_b: (..., N) booleans or occupancy probabilities (inside where >= threshold).
    Returns (...,) IoU; 1 where both sets are empty.
    """
    if not isinstance(occ_a, torch.Tensor) or not isinstance(occ_b, torch.Tensor):
        raise ValueError("iou: expected two torch.Tensors of occupancies")
    if occ_a.shape != occ_b.shape:
        raise ValueError(f"iou: occupancies must have the same shape, got {tuple(occ_a.shape)} "
                         f"and {tuple(occ_b.shape)}")
    a = occ_a if occ_a.dtype == torch.bool else occ_a >= threshold
    b = occ_b if occ_b.dtype == torch.bool else occ_b >= threshold
    inter = (a & b).sum(-1).double()
    union = (a | b).sum(-1).double()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))


def _np(x, name):
    check_tensor(name, x, ("N", 3))
    return x.detach().double().cpu().numpy()


def nearest_distances(source: torch.Tensor, target: torch.Tensor):
    """d(s, T) = min_t |s - t| for every s, and the index of that t.

    source (N, 3), target (M, 3) -> distances (N,) float64, indices (N,).
    """
    return nearest(_np(source, "source"), _np(target, "target"))


def chamfer(pred: torch.Tensor, gt: torch.Tensor) -> dict:
    """Accuracy, completeness, Chamfer-L1 and Chamfer-L2 of point sets (N, 3) and (M, 3)."""
    d_pg, _ = nearest_distances(pred, gt)
    d_gp, _ = nearest_distances(gt, pred)
    acc, comp = float(d_pg.mean()), float(d_gp.mean())
    return {"accuracy": acc, "completeness": comp, "chamfer_l1": (acc + comp) / 2,
            "chamfer_l2": (float((d_pg ** 2).mean()) + float((d_gp ** 2).mean())) / 2}


def fscore(pred: torch.Tensor, gt: torch.Tensor, tau: float = 0.01) -> dict:
    """Precision, recall and F-score at distance tau (metres) of point sets (N, 3), (M, 3).

    Tatarchenko et al.'s definition: F = 2 P R / (P + R) with P the share of pred within tau
    of gt and R the share of gt within tau of pred.
    """
    d_pg, _ = nearest_distances(pred, gt)
    d_gp, _ = nearest_distances(gt, pred)
    p, r = float((d_pg < tau).double().mean()), float((d_gp < tau).double().mean())
    f = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return {"precision": p, "recall": r, "fscore": f}


def normal_consistency(pred: torch.Tensor, pred_normals: torch.Tensor, gt: torch.Tensor,
                       gt_normals: torch.Tensor) -> float:
    """(mean_p |n_p . n_g(p)| + mean_g |n_g . n_p(g)|) / 2 with nearest-neighbour matches.

    pred, pred_normals (N, 3); gt, gt_normals (M, 3); normals of unit length.
    """
    check_tensor("pred_normals", pred_normals, (pred.shape[0], 3))
    check_tensor("gt_normals", gt_normals, (gt.shape[0], 3))
    _, i_pg = nearest_distances(pred, gt)
    _, i_gp = nearest_distances(gt, pred)
    npn, ngn = pred_normals.double(), gt_normals.double()
    a = (npn * ngn[i_pg]).sum(-1).abs().mean()
    b = (ngn * npn[i_gp]).sum(-1).abs().mean()
    return float((a + b) / 2)


def point_to_surface(points: torch.Tensor, vertices: torch.Tensor, faces: torch.Tensor) -> float:
    """mean_p min_{q in mesh} |p - q|, exact to the triangles.  points (N, 3).

    The direction is the caller's: points of one surface to the mesh of the other. UNIF,
    SCANimate and Neural-GIF report it from the scan to the reconstruction:
    ``point_to_surface(scan_points, recon_vertices, recon_faces)``; see ``surface_distance``.
    """
    return float(unsigned_distance(points, vertices, faces).double().mean())


DIRECTIONS = ("scan_to_reconstruction", "reconstruction_to_scan")


def surface_distance(recon_vertices, recon_faces, scan_vertices, scan_faces, n: int = 20_000,
                     direction: str = "scan_to_reconstruction", seed: int = 0) -> float:
    """Point-to-surface distance between two meshes in one direction (metres).

    scan_to_reconstruction: mean over n points sampled on the scan of the exact distance to the
    reconstruction's triangles (UNIF, SCANimate, Neural-GIF); reconstruction_to_scan: the other
    way. Vertices (V, 3), faces (F, 3).
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"direction: expected one of {DIRECTIONS}, got {direction!r}")
    if direction == "scan_to_reconstruction":
        src_v, src_f, dst_v, dst_f = scan_vertices, scan_faces, recon_vertices, recon_faces
    else:
        src_v, src_f, dst_v, dst_f = recon_vertices, recon_faces, scan_vertices, scan_faces
    if len(src_f) == 0 or len(dst_f) == 0:
        return float("inf")
    pts, *_ = sample_surface(src_v, src_f, n, seed)
    return point_to_surface(pts, dst_v, dst_f)


def mesh_metrics(pred_vertices, pred_faces, gt_vertices, gt_faces, n: int = 100_000,
                 tau: float = 0.01, seed: int = 0) -> dict:
    """Chamfer-L1/L2, accuracy, completeness, F-score(tau) and normal consistency of two meshes,
    each sampled with n surface points (seeded)."""
    if len(pred_faces) == 0:
        return {"accuracy": float("inf"), "completeness": float("inf"), "chamfer_l1": float("inf"),
                "chamfer_l2": float("inf"), "precision": 0.0, "recall": 0.0, "fscore": 0.0,
                "normal_consistency": 0.0}
    p, pn, *_ = sample_surface(pred_vertices, pred_faces, n, seed)
    g, gn, *_ = sample_surface(gt_vertices, gt_faces, n, seed + 1)
    out = chamfer(p, g)
    out.update(fscore(p, g, tau))
    out["normal_consistency"] = normal_consistency(p, pn, g, gn)
    return out


def occupancy_iou(occupancy, vertices, faces, n: int = 100_000, sigma: float = 0.01,
                  padding: float = 0.1, seed: int = 0) -> dict:
    """IoU of a predicted occupancy field against a watertight mesh, NASA/SNARF style:
    on n points uniform in the padded box, and on n points near the surface (sigma).

    occupancy: batched function (M, 3) -> (M,) probabilities or booleans.
    Returns {"iou_uniform": ..., "iou_near": ...}.
    """
    box = bounding_box(vertices, padding)
    points, inside = labelled_points(vertices, faces, box, n, n, (sigma,), seed, seed + 1)
    out = {}
    for name, pts, truth in (("iou_uniform", points[:n], inside[:n]), ("iou_near", points[n:], inside[n:])):
        pred = evaluate_field(lambda x: occupancy(x).float(), pts) >= 0.5
        out[name] = float(iou(pred, truth))
    return out
