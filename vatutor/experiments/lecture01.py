"""Lecture 01's seeded experiments: what representations cost, occupancy vs UDF on an open
garment, and regression vs a UDF on a multi-valued curve.

- ``representation_table``: memory and Chamfer-L1 of voxels, point clouds and a mesh
- ``open_surface_claim``: the UDF's dense points beat the occupancy's marching cubes on an
  open garment, and lie within 2 mm of it
- ``function_regression_claim``: a UDF's zero set follows every branch of a curve that
  ordinary regression y = h(x) averages
"""
from __future__ import annotations

import dataclasses
import math

import torch

from ..checks import check_tensor
from ..clothing import garment
from ..geometry import bounding_box, sample_surface, unsigned_distance
from ..grids import marching_cubes, voxelize_mesh
from ..implicit import (OccupancyNetwork, UDFNetwork, curve_distance, curve_from_udf, curve_points,
                        dense_point_cloud, memory_bytes, meshes_at_levels, occupancy_training_data,
                        train_curve_udf, train_occupancy_network, train_regression, train_udf,
                        udf_training_data)
from ..metrics import chamfer, fscore, nearest_distances

__all__ = ["representation_table", "OpenSurfaceResult", "open_surface_claim", "function_regression_claim"]


def representation_table(vertices: torch.Tensor, faces: torch.Tensor, resolutions=(16, 32, 64),
                         point_counts=(1_000, 10_000, 100_000), n_eval: int = 20_000,
                         seed: int = 0) -> list:
    """Memory and accuracy of voxels, point clouds and the mesh of one watertight shape.

    Voxels: R^3 booleans (1 byte each in torch), surface by marching cubes at 1/2.
    Point clouds: N float32 points sampled on the surface (12 N bytes).
    Mesh: V float32 vertices and F int64 faces.
    Accuracy: Chamfer-L1 (mm) of the representation's surface (n_eval points) to the mesh.
    Returns rows {"representation", "size", "bytes", "chamfer_mm"}.
    """
    check_tensor("vertices", vertices, ("V", 3))
    if len(faces) == 0:
        raise ValueError("faces: expected a non-empty mesh (F, 3) with F > 0")
    box = bounding_box(vertices, 0.05)
    side = float((box[1] - box[0]).max())
    cube = torch.stack([box.mean(0) - side / 2, box.mean(0) + side / 2])
    gt, *_ = sample_surface(vertices, faces, n_eval, seed)
    rows = []
    for R in resolutions:
        grid = voxelize_mesh(vertices, faces, R, cube)
        mv, mf = marching_cubes(grid.float(), cube.double(), 0.5, centred=True)
        cd = chamfer(sample_surface(mv, mf, n_eval, seed + 1)[0], gt)["chamfer_l1"] if len(mf) else math.inf
        rows.append({"representation": "voxels", "size": f"{R}^3", "bytes": memory_bytes(grid),
                     "chamfer_mm": 1000 * cd})
    for n in point_counts:
        pts, *_ = sample_surface(vertices, faces, n, seed + 2)
        rows.append({"representation": "point cloud", "size": f"{n} points",
                     "bytes": memory_bytes(pts.float()), "chamfer_mm": 1000 * chamfer(pts, gt)["chamfer_l1"]})
    surf, *_ = sample_surface(vertices, faces, n_eval, seed + 3)
    rows.append({"representation": "mesh", "size": f"{len(vertices)} V / {len(faces)} F",
                 "bytes": memory_bytes((vertices.float(), faces.long())),
                 "chamfer_mm": 1000 * chamfer(surf, gt)["chamfer_l1"]})
    return rows


@dataclasses.dataclass
class OpenSurfaceResult:
    """What ``open_surface_claim`` measured and built.

    table: {"UDF (dense points)" | "occupancy (marching cubes)": {metric: value}} with
        chamfer_l1_mm, accuracy_mm, completeness_mm, chamfer_l2_mm2, precision_1cm,
        recall_1cm (precision: share of the reconstruction within 1 cm of the garment).
    median_projected_mm: median distance of the projected UDF points to the garment.
    """
    table: dict
    median_projected_mm: float
    garment: tuple
    udf: UDFNetwork
    occupancy: OccupancyNetwork
    cloud: torch.Tensor
    occupancy_mesh: tuple
    history: list
    bounds: torch.Tensor


def _scores(pred: torch.Tensor, gt: torch.Tensor) -> dict:
    c, f = chamfer(pred, gt), fscore(pred, gt, 0.01)
    return {"chamfer_l1_mm": 1000 * c["chamfer_l1"], "accuracy_mm": 1000 * c["accuracy"],
            "completeness_mm": 1000 * c["completeness"], "chamfer_l2_mm2": 1e6 * c["chamfer_l2"],
            "precision_1cm": f["precision"], "recall_1cm": f["recall"]}


def open_surface_claim(kind: str = "shirt", seed: int = 0, n_train: int = 24_000, steps: int = 600,
                       hidden: int = 64, layers: int = 3, freqs: int = 4, resolution: int = 64,
                       n_eval: int = 50_000, progress: bool = True) -> OpenSurfaceResult:
    """Occupancy vs UDF on an open garment (rest-pose body, ``vatutor.clothing.garment``).

    Both fields are the same MLP (layers x hidden, positional encoding with ``freqs``),
    trained for the same steps on n_train points:
    - occupancy: BCE on ray-parity labels (``occupancy_labels``), surface by marching
      cubes at 1/2 on a resolution^3 grid, n_eval points sampled on it;
    - UDF: L1 on clamped distances, n_eval dense points by ``dense_point_cloud``.
    Both are compared with n_eval points sampled on the true garment.
    Claims: the UDF's Chamfer-L1 is below the occupancy's; the projected points lie
    within 2 mm of the garment (median).
    """
    v, f = garment(kind)
    pts, dist, box = udf_training_data(v, f, n_train, seed=seed)
    udf, _ = train_udf(pts, dist, box, steps, hidden=hidden, layers=layers, freqs=freqs, seed=seed,
                     progress=progress)
    opts, labels, _ = occupancy_training_data(v, f, n_train, box, seed=seed + 10)
    occ, _ = train_occupancy_network(opts, labels, box, steps, hidden=hidden, layers=layers, freqs=freqs,
                           seed=seed, progress=progress)
    cloud, history = dense_point_cloud(udf, box, n_eval, seed=seed)
    (mv, mf), = meshes_at_levels(occ.probability, box, [0.5], resolution)
    gt, *_ = sample_surface(v, f, n_eval, seed + 20)
    table = {"UDF (dense points)": _scores(cloud, gt)}
    if len(mf):
        table["occupancy (marching cubes)"] = _scores(sample_surface(mv, mf, n_eval, seed + 21)[0], gt)
    else:
        table["occupancy (marching cubes)"] = {k: math.inf for k in table["UDF (dense points)"]}
    median = 1000 * float(unsigned_distance(cloud, v, f).median()) if len(cloud) else math.inf
    return OpenSurfaceResult(table, median, (v, f), udf, occ, cloud, (mv, mf), history, box)


def function_regression_claim(kind: str = "spiral", seed: int = 0, steps: int = 500,
                              n_query: int = 400, progress: bool = True) -> dict:
    """Ordinary regression y = h(x) vs the zero set of a UDF u(x, y) on a multi-valued curve.

    Both read out points: (x, h(x)) for n_query x in the curve's x-range, and the hits of
    curve_from_udf along the same x. Scores (in curve units, the box is [-1, 1]^2):
    accuracy (mean distance of the read-out points to the curve), completeness (mean
    distance of the curve's points to the read-out points) and their mean, Chamfer-L1.
    Returns {"regression": {...}, "UDF": {...}, "curve", "h", "udf", "udf_points", "xs"}.
    """
    curve = curve_points(kind)
    udf, _ = train_curve_udf(curve, steps=steps, seed=seed, progress=progress)
    h, _ = train_regression(curve, steps=steps, seed=seed, progress=progress)
    xs = torch.linspace(float(curve[:, 0].min()), float(curve[:, 0].max()), n_query)
    reg_points = torch.stack([xs, h(xs)], -1)
    udf_points = curve_from_udf(udf, xs)
    out = {"curve": curve, "h": h, "udf": udf, "udf_points": udf_points, "xs": xs}
    pad = lambda p: torch.cat([p, torch.zeros(len(p), 1)], 1)  # noqa: E731  (3D for the KD-tree)
    for name, p in (("regression", reg_points), ("UDF", udf_points)):
        if len(p) == 0:
            out[name] = {"accuracy": math.inf, "completeness": math.inf, "chamfer_l1": math.inf}
            continue
        acc = float(curve_distance(p, curve).double().mean())
        comp = float(nearest_distances(pad(curve), pad(p))[0].mean())
        out[name] = {"accuracy": acc, "completeness": comp, "chamfer_l1": (acc + comp) / 2}
    return out
