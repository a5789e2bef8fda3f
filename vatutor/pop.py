"""Point-based clothing: UV position maps, local frames and a POP-style point decoder (lecture 08).

Notation (POP, SCALE):

- UV position map: texel i of an R x R map over the body's UV layout lies in UV triangle f_i
  with barycentric coordinates (a, b, c)_i; its **body point** is

      p_i = a v_{f_i,0} + b v_{f_i,1} + c v_{f_i,2}              (posed body vertices v)

  Texels outside every UV triangle are invalid (the mask is False there).
- **Local frame** T_i: the 3x3 part of the interpolated LBS transform
  sum_k w_ik B_k (w_i interpolated like p_i), made a rotation by the polar decomposition
  (nearest rotation, U V^T of its SVD). SCALE's frame instead takes the triangle's first edge,
  its normal and their cross product: T = [t, n x t, n].
- **Decoder**: r_i, m_i = f_w(u_i; z_i) with u_i the texel's UV coordinates and
  z_i = [pose feature (a small conv net over the posmap), geometry feature (an auto-decoded
  map per outfit)] sampled at u_i; then

      x_i = T_i r_i + p_i,     n_i = normalize(T_i m_i).

- **Losses** with Y a scan (points y_j, normals n_j) and X the decoded points x_i:

      L_chamfer = mean_j min_i |y_j - x_i|^2                        (scan -> model)
      L_plane   = mean_i ((x_i - y_{j(i)}) . n_{j(i)})^2,  j(i) = argmin_j |x_i - y_j|  (model -> scan)
      L_normal  = mean_i |n_i - n_{j(i)}|_1
      L_reg     = mean_i |r_i|^2

- **Seams**: UV triangles that meet across a UV cut are far apart in the map, so the decoder
  sees two different inputs for the same body point and puts two different points there.

Shapes: B poses, R map resolution, N points (texels), M scan points, V vertices, J joints.
The lecture's seeded claims (POP vs LBS, the seam gap, timings) live in
``vatutor.experiments.lecture08``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from .body import load
from .checks import check_tensor
from .clothing import clothed_scan
from .geometry import nearest
from .metrics import chamfer
from .nn import MLP, fit, positional_encoding, seeded

__all__ = ["UVRaster", "uv_rasterize", "texel_uv", "barycentric_lookup", "posmap", "lbs_frames",
           "scale_frames", "nearest_rotation", "local_to_world", "sample_texels", "uv_islands",
           "nearest_neighbors", "chamfer_scan_to_model", "point_to_plane", "normal_l1",
           "residual_l2", "pop_losses", "PoseEncoder", "POPDecoder", "PointOutput",
           "ClothingData", "make_dataset", "train_pop", "decode", "evaluate_points",
           "seam_edges", "SeamSamples", "seam_samples", "frame_jumps",
           "texel_neighbour_pairs"]


# ---------------------------------------------------------------- UV position maps

class UVRaster(NamedTuple):
    """Which UV triangle covers each texel: face (R, R) long (-1 where invalid),
    bary (R, R, 3) barycentric coordinates, mask (R, R) bool, island (R, R) long the UV island
    (connected chart) of the texel's triangle (-1 where invalid). Row i has v = (i + 0.5) / R,
    column j has u = (j + 0.5) / R (show it with ``origin="lower"``)."""
    face: torch.Tensor
    bary: torch.Tensor
    mask: torch.Tensor
    island: torch.Tensor


def uv_islands(uv_faces: torch.Tensor) -> torch.Tensor:
    """UV island (connected chart) of every face: faces sharing a UV vertex are in the same
    island.  uv_faces (F, 3) -> (F,) long island ids 0..I-1."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    check_tensor("uv_faces", uv_faces, ("F", 3), floating=False)
    f = uv_faces.numpy()
    U = int(f.max()) + 1
    rows = np.repeat(np.arange(len(f)), 3)
    A = sp.coo_matrix((np.ones(rows.size), (rows, f.ravel())), shape=(len(f), U)).tocsr()
    n, vertex_island = connected_components(sp.bmat([[None, A], [A.T, None]]), directed=False)
    return torch.as_tensor(vertex_island[:len(f)], dtype=torch.long).unique(return_inverse=True)[1]


def texel_uv(resolution: int) -> torch.Tensor:
    """UV coordinates of texel centres, ((j + 0.5) / R, (i + 0.5) / R) at [i, j].  -> (R, R, 2)."""
    c = (torch.arange(resolution, dtype=torch.float32) + 0.5) / resolution
    v, u = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([u, v], -1)


def uv_rasterize(uv: torch.Tensor, uv_faces: torch.Tensor, resolution: int) -> UVRaster:
    """Rasterise a UV layout: for each texel centre q, the triangle f with q inside and
    q = a uv_{f,0} + b uv_{f,1} + c uv_{f,2}, a, b, c >= 0.

    uv (U, 2) in [0, 1]; uv_faces (F, 3) indices into uv; resolution R.
    Where triangles overlap, the one containing q most deeply (largest min(a, b, c)) wins.
    Returns UVRaster(face (R, R), bary (R, R, 3), mask (R, R)).
    """
    check_tensor("uv", uv, ("U", 2))
    check_tensor("uv_faces", uv_faces, ("F", 3), floating=False)
    if uv_faces.is_floating_point() or (len(uv_faces) and int(uv_faces.max()) >= len(uv)):
        raise ValueError(f"uv_faces: expected integer indices into uv (< {len(uv)})")
    if not isinstance(resolution, int) or resolution < 1:
        raise ValueError(f"resolution: expected a positive int, got {resolution!r}")
    R = resolution
    tri = uv.detach().double().numpy()[uv_faces.numpy()] * R - 0.5      # texel-centre units
    lo = np.clip(np.ceil(tri.min(1)), 0, R - 1).astype(np.int64)        # (F, 2) x, y
    hi = np.clip(np.floor(tri.max(1)), 0, R - 1).astype(np.int64)
    span = np.maximum(hi - lo + 1, 0)
    span[(tri.max(1) < 0).any(1) | (tri.min(1) > R - 1).any(1)] = 0
    counts = span[:, 0] * span[:, 1]
    f = np.repeat(np.arange(len(tri)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    w = np.repeat(span[:, 0], counts)
    x = np.repeat(lo[:, 0], counts) + local % np.maximum(w, 1)
    y = np.repeat(lo[:, 1], counts) + local // np.maximum(w, 1)
    t = tri[f]
    q = np.stack([x, y], 1).astype(np.float64)
    e1, e2, d = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0], q - t[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    safe = np.where(np.abs(det) < 1e-14, 1.0, det)
    b1 = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / safe
    b2 = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / safe
    bary = np.stack([1 - b1 - b2, b1, b2], 1)
    depth = np.where(np.abs(det) < 1e-14, -np.inf, bary.min(1))
    ok = depth >= -1e-9
    f, x, y, bary, depth = f[ok], x[ok], y[ok], bary[ok], depth[ok]
    order = np.lexsort((-depth, y * R + x))                            # deepest first per texel
    cell = (y * R + x)[order]
    first = np.ones(len(cell), bool)
    first[1:] = cell[1:] != cell[:-1]
    sel = order[first]
    face = np.full(R * R, -1, np.int64)
    B = np.zeros((R * R, 3))
    face[(y * R + x)[sel]] = f[sel]
    B[(y * R + x)[sel]] = np.clip(bary[sel], 0, None) / np.clip(bary[sel], 0, None).sum(1, keepdims=True)
    face = torch.from_numpy(face.reshape(R, R))
    island = torch.where(face >= 0, uv_islands(uv_faces)[face.clamp(min=0)], -1)
    return UVRaster(face, torch.from_numpy(B.reshape(R, R, 3)).to(uv.dtype), face >= 0, island)


def barycentric_lookup(values: torch.Tensor, faces: torch.Tensor, face_index: torch.Tensor,
                       bary: torch.Tensor) -> torch.Tensor:
    """Interpolate per-vertex values at surface points: q_i = sum_k bary_ik values[faces[f_i, k]].

    values (V, C) or (B, V, C); faces (F, 3) long; face_index (N,) long; bary (N, 3).
    Returns (N, C) or (B, N, C).
    """
    check_tensor("values", values, ("B?", "V", "C"))
    check_tensor("faces", faces, ("F", 3), floating=False)
    check_tensor("face_index", face_index, ("N",), floating=False)
    check_tensor("bary", bary, (face_index.shape[0], 3))
    corners = values[..., faces[face_index], :]                        # (..., N, 3, C)
    return (bary.to(values.dtype)[..., None] * corners).sum(-2)


def posmap(vertices: torch.Tensor, faces: torch.Tensor, raster: UVRaster) -> torch.Tensor:
    """UV position map of posed bodies: P[b, i, j] = p of texel (i, j), 0 where invalid.

    vertices (B, V, 3); faces (F, 3); raster from ``uv_rasterize``.  -> (B, R, R, 3).
    """
    check_tensor("vertices", vertices, ("B", "V", 3))
    R = raster.mask.shape[0]
    m = raster.mask.reshape(-1)
    p = barycentric_lookup(vertices, faces, raster.face.reshape(-1)[m], raster.bary.reshape(-1, 3)[m])
    out = vertices.new_zeros(vertices.shape[0], R * R, 3)
    out[:, m] = p
    return out.reshape(-1, R, R, 3)


# ---------------------------------------------------------------- local frames

def nearest_rotation(M: torch.Tensor) -> torch.Tensor:
    """The rotation closest to M in the Frobenius norm: U diag(1, 1, det(U V^T)) V^T of
    M = U S V^T (the polar decomposition's rotation).  (..., 3, 3) -> (..., 3, 3)."""
    check_tensor("M", M, (..., 3, 3))
    U, _, Vh = torch.linalg.svd(M)
    d = torch.det(U @ Vh)
    D = torch.ones_like(M[..., 0])
    D[..., 2] = d
    return U @ (D[..., None] * Vh)


def lbs_frames(weights: torch.Tensor, faces: torch.Tensor, face_index: torch.Tensor,
               bary: torch.Tensor, transforms: torch.Tensor, orthonormal: bool = True) -> torch.Tensor:
    """POP's local frames: T_i = rot( sum_k w_ik B_k[:3, :3] ), w_i = sum_c bary_ic w_{f_i,c}.

    weights (V, J) vertex skinning weights; faces (F, 3); face_index (N,); bary (N, 3);
    transforms (B, J, 4, 4) bone transforms B_k. orthonormal: project the blend onto the
    nearest rotation (else return the blended 3x3 matrix, which LBS shrinks where bones disagree).
    Returns (B, N, 3, 3).
    """
    check_tensor("transforms", transforms, ("B", "J", 4, 4))
    B, J = transforms.shape[:2]
    check_tensor("weights", weights, ("V", J))
    w = barycentric_lookup(weights, faces, face_index, bary)           # (N, J)
    M = torch.einsum("nj,bjrc->bnrc", w.to(transforms.dtype), transforms[..., :3, :3])
    return nearest_rotation(M) if orthonormal else M


def scale_frames(vertices: torch.Tensor, faces: torch.Tensor, face_index: torch.Tensor) -> torch.Tensor:
    """SCALE's per-triangle frames: T = [t, n x t, n] (columns), t = normalize(v1 - v0),
    n the unit face normal.

    vertices (B, V, 3); faces (F, 3); face_index (N,).  -> (B, N, 3, 3) rotations.
    """
    check_tensor("vertices", vertices, ("B", "V", 3))
    check_tensor("face_index", face_index, ("N",), floating=False)
    tri = vertices[:, faces[face_index]]                               # (B, N, 3, 3)
    t = nn.functional.normalize(tri[:, :, 1] - tri[:, :, 0], dim=-1)
    n = nn.functional.normalize(torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0],
                                                   tri[:, :, 2] - tri[:, :, 0]), dim=-1)
    return torch.stack([t, torch.linalg.cross(n, t), n], -1)


def local_to_world(frames: torch.Tensor, residuals: torch.Tensor, body_points: torch.Tensor) -> torch.Tensor:
    """x_i = T_i r_i + p_i.

    frames (B, N, 3, 3); residuals (B, N, 3) in the local frame; body_points (B, N, 3).
    Returns (B, N, 3).
    """
    check_tensor("frames", frames, ("B", "N", 3, 3))
    B, N = frames.shape[:2]
    check_tensor("residuals", residuals, (B, N, 3))
    check_tensor("body_points", body_points, (B, N, 3))
    return (frames @ residuals[..., None])[..., 0] + body_points


def texel_neighbour_pairs(raster: UVRaster) -> torch.Tensor:
    """Index pairs (P, 2) of horizontally and vertically adjacent valid texels, into the
    valid texels in row-major order."""
    R = raster.mask.shape[0]
    idx = torch.full((R, R), -1, dtype=torch.long)
    idx[raster.mask] = torch.arange(int(raster.mask.sum()))
    pairs = []
    for a, b in ((idx[:, :-1], idx[:, 1:]), (idx[:-1], idx[1:])):
        ok = (a >= 0) & (b >= 0)
        pairs.append(torch.stack([a[ok], b[ok]], 1))
    return torch.cat(pairs)


def frame_jumps(frames: torch.Tensor, raster: UVRaster) -> torch.Tensor:
    """Angle (radians) between the frames of 4-neighbour valid texels, one value per pair:
    theta = arccos((tr(T_a^T T_b) - 1) / 2).  frames (N, 3, 3) in the order of the valid
    texels (row-major) -> (P,)."""
    pairs = texel_neighbour_pairs(raster)
    tr = (frames[pairs[:, 0]] * frames[pairs[:, 1]]).sum((-1, -2))
    return torch.arccos(((tr - 1) / 2).clamp(-1, 1))


# ---------------------------------------------------------------- features at UV points

def sample_texels(features: torch.Tensor, raster: UVRaster, uv: torch.Tensor,
                  island: torch.Tensor | None = None) -> torch.Tensor:
    """Bilinear lookup of texel features at UV points, from valid texels of the point's own UV
    island only:

        z(u) = sum_k w_k(u) a_k F_k / sum_k w_k(u) a_k      (the 4 nearest texel centres k)

    with w_k the bilinear weights and a_k = 1 if texel k is valid and in the island of u (any
    valid texel if ``island`` is None). At a texel centre z is that texel's feature exactly;
    near an island's edge neither invalid texels nor a neighbouring island leak in. Where no
    corner qualifies (an island thinner than a texel) the nearest qualifying texel is used.

    features (B, C, R, R); raster (its mask and island maps are used); uv (N, 2) in [0, 1];
    island (N,) long or None  ->  (B, N, C).
    """
    check_tensor("features", features, ("B", "C", "R", "R"))
    B, C, R = features.shape[:3]
    check_tensor("raster.mask", raster.mask, (R, R), floating=False)
    check_tensor("uv", uv, ("N", 2))
    if island is not None:
        check_tensor("island", island, (uv.shape[0],), floating=False)
    lab = torch.where(raster.mask, raster.island, -1).reshape(-1)        # (R^2,)
    xy = uv.to(features.dtype) * R - 0.5
    x0 = xy.floor()
    t = xy - x0
    x0 = x0.long()
    flat, wts = [], []
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        cx, cy = x0[:, 0] + dx, x0[:, 1] + dy
        inside = (cx >= 0) & (cx < R) & (cy >= 0) & (cy < R)
        k = cy.clamp(0, R - 1) * R + cx.clamp(0, R - 1)
        w = (t[:, 0] if dx else 1 - t[:, 0]) * (t[:, 1] if dy else 1 - t[:, 1])
        ok = inside & (lab[k] >= 0) & (lab[k] == island if island is not None else True)
        flat.append(k)
        wts.append(w * ok)
    flat, wts = torch.stack(flat, 1), torch.stack(wts, 1)                # (N, 4)
    total = wts.sum(1)
    lost = total <= 1e-12
    if bool(lost.any()):
        centres = texel_uv(R).reshape(-1, 2).to(uv.dtype)
        cand = torch.nonzero(lab >= 0)[:, 0]
        d = torch.cdist(uv[lost], centres[cand])
        if island is not None:
            d = torch.where(lab[cand][None] == island[lost][:, None], d, torch.inf)
        flat[lost, 0] = cand[d.argmin(1)]
        wts[lost] = torch.tensor([1.0, 0, 0, 0], dtype=wts.dtype)
        total = wts.sum(1)
    wts = wts / total[:, None]
    F = features.reshape(B, C, R * R)[..., flat]                         # (B, C, N, 4)
    return (F * wts).sum(-1).transpose(1, 2)


# ---------------------------------------------------------------- losses

def nearest_neighbors(source: torch.Tensor, target: torch.Tensor, method: str = "kdtree",
                      chunk: int = 2048):
    """Nearest target of every source point and nearest source of every target point, without
    autograd (the losses gather the pairs and differentiate through them).

    method "kdtree": scipy's cKDTree per sample (fast on a CPU); "brute": exact squared
    distances |s|^2 - 2 s.t + |t|^2 in torch, ``chunk`` source points at a time (memory
    chunk x M), both directions from the same distance blocks.
    source (B, N, 3); target (B, M, 3).  Returns (B, N) long argmin_j |s_i - t_j| and
    (B, M) long argmin_i |t_j - s_i|.
    """
    check_tensor("source", source, ("B", "N", 3))
    check_tensor("target", target, (source.shape[0], "M", 3))
    if method not in ("kdtree", "brute"):
        raise ValueError(f"method: expected 'kdtree' or 'brute', got {method!r}")
    B, N, M = source.shape[0], source.shape[1], target.shape[1]
    if method == "kdtree":
        s2t = torch.stack([nearest(source[b], target[b])[1] for b in range(B)])
        t2s = torch.stack([nearest(target[b], source[b])[1] for b in range(B)])
        return s2t, t2s
    s2t = torch.empty(B, N, dtype=torch.long)
    best = torch.full((B, M), float("inf"), dtype=source.dtype)
    t2s = torch.zeros(B, M, dtype=torch.long)
    with torch.no_grad():
        t, tt = target.detach(), (target.detach() ** 2).sum(-1)
        for s in range(0, N, chunk):
            q = source[:, s:s + chunk].detach()
            d = torch.baddbmm(tt[:, None], q, t.transpose(1, 2), alpha=-2) + (q ** 2).sum(-1)[..., None]
            s2t[:, s:s + chunk] = d.argmin(-1)
            v, i = d.min(1)
            better = v < best
            best = torch.where(better, v, best)
            t2s = torch.where(better, i + s, t2s)
    return s2t, t2s


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, K) -> (B, K, C)."""
    return torch.gather(x, 1, idx[..., None].expand(-1, -1, x.shape[-1]))


def chamfer_scan_to_model(points: torch.Tensor, scan: torch.Tensor,
                          nearest: torch.Tensor | None = None) -> torch.Tensor:
    """L_chamfer = mean_j min_i |y_j - x_i|^2 (every scan point must be covered).

    points (B, N, 3) model x_i; scan (B, M, 3) y_j; nearest (B, M) the index i(j) if already
    known (else found with ``nearest_neighbors``). Differentiable in points (the argmin is
    piecewise constant). Returns a scalar (squared metres).
    """
    check_tensor("points", points, ("B", "N", 3))
    check_tensor("scan", scan, (points.shape[0], "M", 3))
    if nearest is None:
        nearest = nearest_neighbors(points, scan)[1]
    return ((scan - _gather(points, nearest)) ** 2).sum(-1).mean()


def point_to_plane(points: torch.Tensor, scan: torch.Tensor, scan_normals: torch.Tensor,
                   nearest: torch.Tensor | None = None) -> torch.Tensor:
    """L_plane = mean_i ((x_i - y_{j(i)}) . n_{j(i)})^2 with j(i) the nearest scan point of x_i.

    points (B, N, 3); scan, scan_normals (B, M, 3); nearest (B, N) the index j(i) if known.
    Returns a scalar (squared metres): a model point may slide along the scan's tangent plane.
    """
    check_tensor("points", points, ("B", "N", 3))
    check_tensor("scan", scan, (points.shape[0], "M", 3))
    check_tensor("scan_normals", scan_normals, scan.shape)
    if nearest is None:
        nearest = nearest_neighbors(points, scan)[0]
    d = points - _gather(scan, nearest)
    return ((d * _gather(scan_normals, nearest)).sum(-1) ** 2).mean()


def normal_l1(normals: torch.Tensor, scan_normals: torch.Tensor, nearest: torch.Tensor) -> torch.Tensor:
    """L_normal = mean_i |n_i - n_{j(i)}|_1.  normals (B, N, 3); scan_normals (B, M, 3);
    nearest (B, N) the index j(i) of each model point's nearest scan point.  -> scalar."""
    check_tensor("normals", normals, ("B", "N", 3))
    check_tensor("scan_normals", scan_normals, (normals.shape[0], "M", 3))
    return (normals - _gather(scan_normals, nearest)).abs().sum(-1).mean()


def residual_l2(residuals: torch.Tensor) -> torch.Tensor:
    """L_reg = mean_i |r_i|^2.  residuals (B, N, 3) -> scalar."""
    check_tensor("residuals", residuals, ("B", "N", 3))
    return (residuals ** 2).sum(-1).mean()


LOSS_WEIGHTS = {"chamfer": 1e4, "plane": 1e4, "normal": 0.1, "reg": 10.0}


def pop_losses(points, normals, residuals, scan, scan_normals, weights: dict | None = None) -> dict:
    """All four losses and their weighted sum ("total"), with one nearest-neighbour search.

    points, normals, residuals (B, N, 3); scan, scan_normals (B, M, 3); weights default
    LOSS_WEIGHTS (squared metres x 1e4: 1 cm^2 counts 1). Returns a dict of scalars.
    """
    w = {**LOSS_WEIGHTS, **(weights or {})}
    s2t, t2s = nearest_neighbors(points, scan)
    out = {"chamfer": chamfer_scan_to_model(points, scan, t2s),
           "plane": point_to_plane(points, scan, scan_normals, s2t),
           "normal": normal_l1(normals, scan_normals, s2t),
           "reg": residual_l2(residuals)}
    out["total"] = sum(w[k] * out[k] for k in ("chamfer", "plane", "normal", "reg"))
    return out


# ---------------------------------------------------------------- the networks

class PoseEncoder(nn.Module):
    """A small U-Net over the posmap: (B, 4, R, R) [p - root, valid] -> (B, C, R, R) pose features.

    Three stride-2 levels down (R/2, R/4, R/8), bilinear up with skip connections, and a last
    bilinear step back to R (the finest level is the costliest on a CPU, so no conv runs at R);
    R must be divisible by 8.
    """

    def __init__(self, out_channels: int = 16, width: int = 16):
        super().__init__()
        c = width
        act = nn.LeakyReLU(0.2)
        self.down1 = nn.Sequential(nn.Conv2d(4, c, 3, stride=2, padding=1), act)
        self.down2 = nn.Sequential(nn.Conv2d(c, 2 * c, 3, stride=2, padding=1), act)
        self.down3 = nn.Sequential(nn.Conv2d(2 * c, 2 * c, 3, stride=2, padding=1), act)
        self.up2 = nn.Sequential(nn.Conv2d(4 * c, 2 * c, 3, padding=1), act)
        self.up1 = nn.Sequential(nn.Conv2d(3 * c, c, 3, padding=1), act)
        self.out = nn.Conv2d(c + 4, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_tensor("posmap input", x, ("B", 4, "R", "R"))
        if x.shape[-1] % 8:
            raise ValueError(f"posmap input: resolution must be divisible by 8, got {x.shape[-1]}")
        up = lambda t, ref: nn.functional.interpolate(t, size=ref.shape[-2:], mode="bilinear",  # noqa: E731
                                                       align_corners=False)
        h1 = self.down1(x)
        h2 = self.down2(h1)
        h3 = self.down3(h2)
        g2 = self.up2(torch.cat([up(h3, h2), h2], 1))
        g1 = self.up1(torch.cat([up(g2, h1), h1], 1))
        return self.out(torch.cat([up(g1, x), x], 1))


class PointOutput(NamedTuple):
    points: torch.Tensor     # (B, N, 3) x_i = T_i r_i + p_i
    normals: torch.Tensor    # (B, N, 3) n_i = normalize(T_i m_i)
    residuals: torch.Tensor  # (B, N, 3) r_i in the local frames


class POPDecoder(nn.Module):
    """r_i, m_i = f_w(gamma(u_i), z_pose(u_i), z_geom(u_i)): a shared per-point MLP.

    z_pose is sampled from ``PoseEncoder`` features of the posmap, z_geom from an auto-decoded
    geometry feature map per outfit (n_outfits, geom_channels, R, R), optimised with the
    network. gamma: positional encoding of the UV coordinates with ``uv_freqs`` frequencies.
    """

    def __init__(self, n_outfits: int, resolution: int, pose_channels: int = 16,
                 geom_channels: int = 16, hidden: int = 96, layers: int = 4, uv_freqs: int = 2,
                 encoder_width: int = 16):
        super().__init__()
        self.resolution, self.uv_freqs = resolution, uv_freqs
        self.encoder = PoseEncoder(pose_channels, encoder_width)
        self.geometry = nn.Parameter(torch.zeros(n_outfits, geom_channels, resolution, resolution))
        in_dim = pose_channels + geom_channels + 2 * (2 * uv_freqs + 1)
        self.mlp = MLP(in_dim, 6, hidden, layers, activation="relu")
        with torch.no_grad():             # start at x = p and n = the frame's third axis
            self.mlp.out.weight.mul_(0.01)
            self.mlp.out.bias.copy_(torch.tensor([0.0, 0, 0, 0, 0, 1]))

    def pose_features(self, posmaps: torch.Tensor, mask: torch.Tensor, root: torch.Tensor) -> torch.Tensor:
        """posmaps (B, R, R, 3); mask (R, R); root (B, 3) -> (B, C, R, R)."""
        m = mask.to(posmaps.dtype)
        x = torch.cat([((posmaps - root[:, None, None]) * m[..., None]).permute(0, 3, 1, 2),
                       m[None, None].expand(len(posmaps), 1, -1, -1)], 1)
        return self.encoder(x)

    def forward(self, pose_feat: torch.Tensor, outfit: torch.Tensor, raster: UVRaster,
                uv: torch.Tensor, island: torch.Tensor, body_points: torch.Tensor,
                frames: torch.Tensor) -> PointOutput:
        """pose_feat (B, C, R, R); outfit (B,) long; raster; uv (N, 2); island (N,) long UV
        island of each point; body_points (B, N, 3); frames (B, N, 3, 3)
        ->  PointOutput, each (B, N, 3)."""
        check_tensor("outfit", outfit, (pose_feat.shape[0],), floating=False)
        z = torch.cat([sample_texels(pose_feat, raster, uv, island),
                       sample_texels(self.geometry[outfit], raster, uv, island),
                       positional_encoding(uv, self.uv_freqs)[None].expand(len(outfit), -1, -1)], -1)
        out = self.mlp(z)
        r, m = out[..., :3], out[..., 3:]
        x = local_to_world(frames, r, body_points)
        n = nn.functional.normalize((frames @ m[..., None])[..., 0], dim=-1)
        return PointOutput(x, n, r)


# ---------------------------------------------------------------- data and training

class ClothingData(NamedTuple):
    """Clothed scans with their bodies' posmaps, for S (outfit, pose) samples.

    posmaps (S, R, R, 3); root (S, 3) posed root joint; outfit (S,) long; body_points (S, N, 3)
    and frames (S, N, 3, 3) at the N valid texels (row-major); scan, scan_normals (S, M, 3);
    transforms (S, J, 4, 4); pose (S, J, 3); raster of the posmaps; uv (N, 2) the query texel
    centres, island (N,) their UV islands, query the raster they come from; outfits' names.
    """
    posmaps: torch.Tensor
    root: torch.Tensor
    outfit: torch.Tensor
    body_points: torch.Tensor
    frames: torch.Tensor
    scan: torch.Tensor
    scan_normals: torch.Tensor
    transforms: torch.Tensor
    pose: torch.Tensor
    raster: UVRaster
    uv: torch.Tensor
    island: torch.Tensor
    query: UVRaster
    outfits: tuple


def _raster(resolution: int) -> UVRaster:
    a = load()
    return uv_rasterize(torch.as_tensor(a.uv), torch.as_tensor(a.uv_faces), resolution)


def make_dataset(body, poses: torch.Tensor, outfits=("wide_shirt", "shirt_skirt"),
                 resolution: int = 64, n_scan: int = 8000, seed: int = 0,
                 query_resolution: int | None = None) -> ClothingData:
    """Every outfit in every pose: scans from ``vatutor.clothing`` and the body's posmaps.

    The posmaps (input of the pose encoder, and the size of the geometry maps) have
    ``resolution``; the decoded points sit at the valid texel centres of a ``query_resolution``
    map (default the same): POP also decodes more points than its posmap has texels.
    poses (P, J, 3) -> ClothingData with S = len(outfits) * P samples (outfit-major).
    """
    check_tensor("poses", poses, ("P", body.num_joints, 3))
    raster = _raster(resolution)
    query = raster if query_resolution in (None, resolution) else _raster(query_resolution)
    m = query.mask.reshape(-1)
    fi, bary = query.face.reshape(-1)[m], query.bary.reshape(-1, 3)[m]
    out = body(pose=poses)
    pm = posmap(out.vertices, body.faces, raster)
    pts = barycentric_lookup(out.vertices, body.faces, fi, bary)
    frames = lbs_frames(body.lbs_weights, body.faces, fi, bary, out.transforms)
    scans, normals = [], []
    for k, name in enumerate(outfits):
        s, n = clothed_scan(body, poses, name, n_scan, seed + 1000 * k)
        scans.append(s)
        normals.append(n)
    K = len(outfits)
    rep = lambda t: t.repeat(K, *([1] * (t.ndim - 1)))  # noqa: E731
    return ClothingData(rep(pm), rep(out.joints[:, 0]), torch.arange(K).repeat_interleave(len(poses)),
                        rep(pts), rep(frames), torch.cat(scans), torch.cat(normals),
                        rep(out.transforms), rep(poses), raster, texel_uv(query.mask.shape[0]).reshape(-1, 2)[m],
                        query.island.reshape(-1)[m], query, tuple(outfits))


def decode(model: POPDecoder, data: ClothingData, index=None, uv=None, island=None,
           body_points=None, frames=None) -> PointOutput:
    """Decoded points of samples ``index`` (default all) at the valid texels, or at other UV
    points: uv (N, 2), island (N,), body_points (B, N, 3) and frames (B, N, 3, 3)."""
    idx = torch.arange(len(data.outfit)) if index is None else torch.as_tensor(index)
    feat = model.pose_features(data.posmaps[idx], data.raster.mask, data.root[idx])
    if uv is None:
        uv, island = data.uv, data.island
        body_points, frames = data.body_points[idx], data.frames[idx]
    return model(feat, data.outfit[idx], data.raster, uv, island, body_points, frames)


def train_pop(data: ClothingData, steps: int = 300, batch: int = 4, points: int = 2000,
              scan_points: int = 3000, lr: float = 3e-3, seed: int = 0, progress: bool = True,
              **model_kw):
    """Fit a POPDecoder (network and geometry maps) to the scans of ``data``.

    Each step: ``batch`` random samples, ``points`` random texels and ``scan_points`` random
    scan points of each; loss ``pop_losses``. Adam, learning rate decayed 10x over the run.
    Returns (model, loss history).
    """
    with seeded(seed):
        model = POPDecoder(len(data.outfits), data.raster.mask.shape[0], **model_kw)
    S, N, M = len(data.outfit), len(data.uv), data.scan.shape[1]
    g = torch.Generator().manual_seed(seed)

    def loss_fn(step):
        idx = torch.randperm(S, generator=g)[:batch]
        ti = torch.randperm(N, generator=g)[:points]
        si = torch.randperm(M, generator=g)[:scan_points]
        out = decode(model, data, idx, data.uv[ti], data.island[ti], data.body_points[idx][:, ti],
                     data.frames[idx][:, ti])
        return pop_losses(out.points, out.normals, out.residuals, data.scan[idx][:, si],
                          data.scan_normals[idx][:, si])["total"]

    history = fit(model, loss_fn, steps, lr, seed, desc="POP", progress=progress, lr_decay=0.1)
    return model, history


def evaluate_points(points: torch.Tensor, scan: torch.Tensor) -> dict:
    """Mean Chamfer distances in mm over samples: model -> scan and scan -> model.

    points (S, N, 3); scan (S, M, 3)  ->  {"model_to_scan_mm", "scan_to_model_mm", "chamfer_mm"}.
    """
    check_tensor("points", points, ("S", "N", 3))
    check_tensor("scan", scan, (points.shape[0], "M", 3))
    acc = np.mean([chamfer(p, s)["accuracy"] for p, s in zip(points, scan)]) * 1000
    comp = np.mean([chamfer(p, s)["completeness"] for p, s in zip(points, scan)]) * 1000
    return {"model_to_scan_mm": float(acc), "scan_to_model_mm": float(comp),
            "chamfer_mm": float((acc + comp) / 2)}


# ---------------------------------------------------------------- seams

def seam_edges(faces: torch.Tensor, uv_faces: torch.Tensor) -> torch.Tensor:
    """Mesh edges cut by the UV layout: edges whose two faces give an end point different UV
    vertices.

    faces, uv_faces (F, 3) long (a closed, consistently oriented mesh). Returns (E, 2, 3) long:
    for seam edge e with end points a, b, out[e, 0] = (f_A, corner of a in f_A, corner of b in
    f_A) and out[e, 1] the same for the face f_B on the other side of the cut.
    """
    check_tensor("faces", faces, ("F", 3), floating=False)
    check_tensor("uv_faces", uv_faces, faces.shape, floating=False)
    F, UF = faces.numpy(), uv_faces.numpy()
    c0, c1 = np.array([0, 1, 2]), np.array([1, 2, 0])
    a, b = F[:, c0].ravel(), F[:, c1].ravel()                          # directed edges a -> b
    face = np.repeat(np.arange(len(F)), 3)
    k0, k1 = np.tile(c0, len(F)), np.tile(c1, len(F))
    key = np.minimum(a, b) * (int(F.max()) + 1) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    pair = np.nonzero(key[order][1:] == key[order][:-1])[0]
    i, j = order[pair], order[pair + 1]
    # the neighbour runs the edge the other way: a is at its corner k1, b at k0
    cut = (UF[face[i], k0[i]] != UF[face[j], k1[j]]) | (UF[face[i], k1[i]] != UF[face[j], k0[j]])
    i, j = i[cut], j[cut]
    out = np.stack([np.stack([face[i], k0[i], k1[i]], 1), np.stack([face[j], k1[j], k0[j]], 1)], 1)
    return torch.from_numpy(out)


class SeamSamples(NamedTuple):
    """Points on the UV cuts, seen from both sides: face (2, S), bary (2, S, 3), uv (2, S, 2),
    island (2, S); index 0 is side A, 1 side B (the same body points)."""
    face: torch.Tensor
    bary: torch.Tensor
    uv: torch.Tensor
    island: torch.Tensor


def seam_samples(samples_per_edge: int = 2) -> SeamSamples:
    """Points at (k + 0.5) / n along every seam edge of the body asset, on both sides of the cut."""
    a = load()
    faces, uv_all, uvf = torch.as_tensor(a.faces), torch.as_tensor(a.uv), torch.as_tensor(a.uv_faces)
    seams = seam_edges(faces, uvf)
    E, n = len(seams), samples_per_edge
    s = (torch.arange(n, dtype=torch.float32) + 0.5) / n
    islands = uv_islands(uvf)
    out = []
    for k in range(2):
        f, c0, c1 = seams[:, k, 0], seams[:, k, 1], seams[:, k, 2]
        bary = torch.zeros(E, n, 3)
        bary.scatter_(2, c0[:, None, None].expand(-1, n, 1), (1 - s)[None, :, None].expand(E, -1, 1))
        bary.scatter_add_(2, c1[:, None, None].expand(-1, n, 1), s[None, :, None].expand(E, -1, 1))
        f = f[:, None].expand(-1, n).reshape(-1)
        bary = bary.reshape(-1, 3)
        out.append((f, bary, barycentric_lookup(uv_all, uvf, f, bary), islands[f]))
    return SeamSamples(*(torch.stack(t) for t in zip(*out)))


