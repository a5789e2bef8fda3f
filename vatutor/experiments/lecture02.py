"""Lecture 02's seeded experiments: a global latent vs IF-Net's local multi-scale features.

- ``compare_models``: both models trained with the same budget on the same bodies,
  evaluated per input kind on held-out poses and shapes (``comparison_table`` prints it)
- ``model_costs``: parameters, encoding size, decoder input and time per model
  (``costs_table`` prints it)
"""
from __future__ import annotations

import time

import torch
from torch import nn

from ..checks import check_tensor
from ..ifnet import GlobalOccupancyNet, IFNet, evaluate, make_shapes, multiscale_features, train
from ..implicit import memory_bytes
from ..nn import seeded

__all__ = ["DEFAULTS", "compare_models", "comparison_table", "model_costs", "costs_table"]

DEFAULTS = dict(n_train=12, n_test=4, resolution=32, n_queries=4000, steps=150, batch=8,
                points_per_shape=128, lr=3e-3, mc_resolution=32, n_eval=10_000)


def compare_models(seed: int = 0, progress: bool = True, **config) -> dict:
    """The lecture's claim, measured: train both models with the same budget on the same
    bodies (all input kinds mixed), evaluate on held-out poses and shapes per input kind.

    config overrides ``DEFAULTS`` (n_train, n_test, resolution, n_queries, steps, batch,
    points_per_shape, lr, mc_resolution, n_eval).
    Returns {"metrics": {model: {kind: {...}}}, "models": {...}, "train": ShapeSet,
    "test": ShapeSet, "history": {model: losses}, "config": ...}.
    """
    c = dict(DEFAULTS, **config)
    unknown = set(c) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown config keys {sorted(unknown)}; known: {sorted(DEFAULTS)}")
    train_set = make_shapes("train", c["n_train"], c["resolution"], c["n_queries"], seed=seed,
                            progress=progress)
    test_set = make_shapes("test_in", c["n_test"], c["resolution"], c["n_queries"] // 4,
                           seed=seed, progress=progress)
    models, history, metrics = {}, {}, {}
    for name, cls in (("global", GlobalOccupancyNet), ("ifnet", IFNet)):
        with seeded(seed):
            models[name] = cls(resolution=c["resolution"])
        history[name] = train(models[name], train_set, c["steps"], c["batch"], c["points_per_shape"],
                              c["lr"], seed, desc=f"training {name}", progress=progress)
        metrics[name] = evaluate(models[name], test_set, mc_resolution=c["mc_resolution"],
                                 n_eval=c["n_eval"], seed=seed, progress=progress)
    return {"metrics": metrics, "models": models, "train": train_set, "test": test_set,
            "history": history, "config": c}


def comparison_table(metrics: dict) -> str:
    """Printable table: IoU and Chamfer-L1 (mm) per input kind, both models, and the gap."""
    g, f = metrics["global"], metrics["ifnet"]
    lines = [f"{'input':8s} {'IoU global':>10s} {'IoU IF-Net':>10s} {'gap':>6s}   "
             f"{'CD-L1 global':>12s} {'CD-L1 IF-Net':>12s} {'gap':>7s}  (CD in mm)"]
    for kind in g:
        a, b = g[kind], f[kind]
        lines.append(f"{kind:8s} {a['iou']:10.3f} {b['iou']:10.3f} {b['iou'] - a['iou']:+6.3f}   "
                     f"{1e3 * a['chamfer_l1']:12.1f} {1e3 * b['chamfer_l1']:12.1f} "
                     f"{1e3 * (b['chamfer_l1'] - a['chamfer_l1']):+7.1f}")
    return "\n".join(lines)


def model_costs(model: nn.Module, grid: torch.Tensor, n_points: int = 100_000,
                chunk: int = 16_384, repeats: int = 3, seed: int = 0) -> dict:
    """What a model costs, measured on one observation grid (1, 1, R, R, R).

    params: number of parameters; code_bytes: the per-shape encoding (z, or all
    feature grids); decoder_input_floats: floats per query fed to the decoder
    (measured from the tensor); peak_decode_bytes: the largest decoder input
    tensor for a chunk; encode_ms, query_ms: best-of-``repeats`` wall time of one
    encoding and of decoding n_points queries (in chunks), without autograd.
    """
    check_tensor("grid", grid, (1, 1, "X", "Y", "Z"))
    x = torch.rand(1, n_points, 3, generator=torch.Generator().manual_seed(seed)) - 0.5
    with torch.no_grad():
        model.decode(model.encode(grid), x[:, :1024])                    # warm-up
        t_enc, t_dec = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            code = model.encode(grid)
            t_enc.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for s in range(0, n_points, chunk):
                model.decode(code, x[:, s:s + chunk])
            t_dec.append(time.perf_counter() - t0)
        probe = x[:, :chunk]
        if isinstance(model, IFNet):
            width = multiscale_features(code, probe, model.delta).shape[-1] + 3 * model.with_coordinates
        else:
            width = code.shape[-1] + 3
    return {"params": sum(p.numel() for p in model.parameters()), "code_bytes": memory_bytes(code),
            "decoder_input_floats": width, "peak_decode_bytes": width * probe.shape[1] * 4,
            "encode_ms": 1e3 * min(t_enc), "query_ms": 1e3 * min(t_dec), "n_points": n_points}


def costs_table(costs: dict) -> str:
    """Printable table of ``model_costs`` for {name: costs}, with IF-Net / global ratios."""
    keys = [("params", "parameters", "{:,.0f}"), ("code_bytes", "encoding per shape (KB)", "{:,.1f}"),
            ("decoder_input_floats", "decoder input per query", "{:,.0f}"),
            ("peak_decode_bytes", "decoder input per chunk (MB)", "{:,.1f}"),
            ("encode_ms", "encode one shape (ms)", "{:,.1f}"),
            ("query_ms", f"query {next(iter(costs.values()))['n_points']:,} points (ms)", "{:,.0f}")]
    scale = {"code_bytes": 1 / 1024, "peak_decode_bytes": 1 / 2 ** 20}
    names = list(costs)
    lines = [f"{'':30s}" + "".join(f"{n:>14s}" for n in names) + (f"{'ratio':>10s}" if len(names) == 2 else "")]
    for key, label, fmt in keys:
        vals = [costs[n][key] * scale.get(key, 1) for n in names]
        row = f"{label:30s}" + "".join(f"{fmt.format(v):>14s}" for v in vals)
        if len(names) == 2 and vals[0]:
            row += f"{vals[1] / vals[0]:>9.1f}x"
        lines.append(row)
    return "\n".join(lines)
