"""Mesh topology: edges, boundaries, connected pieces, UV islands and seams, smoothing.

A mesh is faces (F, 3) of vertex indices. An undirected edge {a, b} is the key
min(a, b) (V + 1) + max(a, b) (``edge_keys``); an edge used by one face only is on
the boundary; a closed (watertight) mesh has none.

- ``boundary_edges``      directed edges (a, b) of exactly one face
- ``prune_teeth``         drop faces with two or more boundary edges (saw teeth of a cut)
- ``largest_component``   the edge-connected piece with the most faces
- ``uv_islands``          connected charts of a UV layout (faces sharing a UV vertex)
- ``seam_edges``          mesh edges cut by the UV layout, seen from both sides
- ``smooth_vertex_values`` x <- D^-1 (A + I) x, the mean over each vertex and its neighbours
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import connected_components

from ..checks import check_tensor

__all__ = ["edge_keys", "boundary_edges", "prune_teeth", "largest_component", "uv_islands", "seam_edges",
           "smooth_vertex_values"]


def edge_keys(faces: np.ndarray) -> np.ndarray:
    """Undirected edges of every face as int64 keys, (F, 3)."""
    a, b = faces, np.roll(faces, -1, 1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return lo * (int(faces.max()) + 1) + hi


def boundary_edges(faces: torch.Tensor) -> torch.Tensor:
    """Directed edges (a, b) that belong to exactly one face, in that face's orientation.

    faces (F, 3) int  ->  (E, 2) int64. Empty for a closed (watertight) mesh.
    """
    check_tensor("faces", faces, ("F", 3), floating=False, finite=False)
    f = faces.numpy().astype(np.int64)
    directed = np.stack([f, np.roll(f, -1, 1)], -1).reshape(-1, 2)
    keys = edge_keys(f).ravel()
    uniq, counts = np.unique(keys, return_counts=True)
    single = counts[np.searchsorted(uniq, keys)] == 1
    return torch.as_tensor(directed[single])


def prune_teeth(faces: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Drop selected faces with two or three boundary edges (saw teeth along the cut)."""
    keys = edge_keys(faces)
    keep = keep.copy()
    for _ in range(10):
        k = keys[keep]
        uniq, counts = np.unique(k, return_counts=True)
        boundary = counts[np.searchsorted(uniq, k)] == 1
        teeth = boundary.sum(1) >= 2
        if not teeth.any():
            break
        keep[np.flatnonzero(keep)[teeth]] = False
    return keep


def largest_component(faces: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The selected faces that are edge-connected to the largest selected component."""
    idx = np.flatnonzero(keep)
    keys = edge_keys(faces[idx]).ravel()
    face_of = np.repeat(np.arange(len(idx)), 3)
    order = np.argsort(keys, kind="stable")
    same = keys[order][1:] == keys[order][:-1]
    a, b = face_of[order][:-1][same], face_of[order][1:][same]
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(len(idx), len(idx)))
    _, label = connected_components(graph, directed=False)
    biggest = np.bincount(label).argmax()
    out = np.zeros_like(keep)
    out[idx[label == biggest]] = True
    return out


def uv_islands(uv_faces: torch.Tensor) -> torch.Tensor:
    """UV island (connected chart) of every face: faces sharing a UV vertex are in the same
    island.  uv_faces (F, 3) -> (F,) long island ids 0..I-1."""
    check_tensor("uv_faces", uv_faces, ("F", 3), floating=False)
    f = uv_faces.numpy()
    U = int(f.max()) + 1
    rows = np.repeat(np.arange(len(f)), 3)
    A = sp.coo_matrix((np.ones(rows.size), (rows, f.ravel())), shape=(len(f), U)).tocsr()
    n, vertex_island = connected_components(sp.bmat([[None, A], [A.T, None]]), directed=False)
    return torch.as_tensor(vertex_island[:len(f)], dtype=torch.long).unique(return_inverse=True)[1]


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


def smooth_vertex_values(values: np.ndarray, faces: np.ndarray, iterations: int) -> np.ndarray:
    """Average each vertex value with its mesh neighbours, ``iterations`` times.  (V,) -> (V,)."""
    V = len(values)
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]])
    A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(V, V)).tocsr()
    A.data[:] = 1.0
    A = A + sp.identity(V, format="csr")
    A = sp.diags(1.0 / np.asarray(A.sum(1)).ravel()) @ A
    out = values.astype(np.float64)
    for _ in range(iterations):
        out = A @ out
    return out
