"""Lecture 04's seeded experiments: unstructured, NASA rigid / deformable and COAP-style part
models of articulated occupancy, trained alike and scored on seen and unseen poses.

- ``articulated_experiment``: train every kind, then ``iou_table`` (in / out of
  distribution) and ``joint_band_table`` (errors near the limb joints vs away)
- ``composition_table``: hard max vs soft blends of the parts
- ``field_iou_table``: the same IoU for any occupancy function (a student's ``nasa_occupancy``)
- ``format_table``: any of these tables as text
"""
from __future__ import annotations

from typing import NamedTuple

import torch

from ..body import default_body, load
from ..metrics import iou
from ..parts import (LIMB_JOINTS, EvaluationSet, evaluation_set, make_model, occupancy_dataset, predict,
                     train_occupancy)
from ..poses import split

__all__ = ["iou_table", "field_iou_table", "composition_table", "joint_band_table", "format_table", "Experiment",
           "articulated_experiment"]


_PREDICTIONS: dict = {}   # (id(model), id(points)) -> (model, points, prediction, parameter versions)


def _cached_predict(model, points, transforms, compute=None):
    """predict(), remembered for the last few (model, point set) pairs so that the IoU,
    composition and joint-band tables of the same models do not evaluate the networks twice.
    ``compute``: a function giving the prediction (B, N), if not ``predict`` itself."""
    key = (id(model), id(points))
    hit = _PREDICTIONS.get(key)
    if hit is not None and hit[0] is model and hit[1] is points and hit[3] == _version(model):
        return hit[2]
    out = compute() if compute is not None else predict(model, points, transforms)
    if len(_PREDICTIONS) > 64:
        _PREDICTIONS.clear()
    _PREDICTIONS[key] = (model, points, out, _version(model))
    return out


def _version(model) -> tuple:
    return (tuple(p._version for p in model.parameters()) + (getattr(model, "sharpness", None),)
            + (getattr(model, "composition", None),))


def _mean_iou(model, ev: EvaluationSet) -> dict:
    res = {}
    for name, pts, occ in (("iou_uniform", ev.uniform, ev.uniform_occ), ("iou_near", ev.near, ev.near_occ)):
        res[name] = float(iou(_cached_predict(model, pts, ev.transforms) >= 0.5, occ).mean())
    return res


def iou_table(models: dict, sets: dict) -> dict:
    """IoU (uniform and near-surface, threshold 0.5, mean over poses) of every model on every set.

    models {name: model}; sets {split name: EvaluationSet}.
    Returns {model name: {split name: {"iou_uniform": ..., "iou_near": ...}}}.
    """
    return {m: {s: _mean_iou(model, ev) for s, ev in sets.items()} for m, model in models.items()}


def field_iou_table(fields: dict, sets: dict, chunk: int = 4096) -> dict:
    """``iou_table`` for plain occupancy functions as well as models.

    fields {name: f(points (B, M, 3), transforms (B, J, 4, 4)) -> (B, M)}, evaluated
    by ``predict`` (``chunk`` points at a time over the batch, without autograd); a model
    (an ``nn.Module``) is scored as in ``iou_table``, whose predictions it shares, so that
    a model in both tables is evaluated once. sets {split: EvaluationSet}.
    Returns {name: {split: {"iou_uniform": ..., "iou_near": ...}}}.
    """
    out = {}
    for name, f in fields.items():
        out[name] = {}
        for s, ev in sets.items():
            if isinstance(f, torch.nn.Module):
                out[name][s] = _mean_iou(f, ev)
                continue
            row = {}
            for metric, pts, occ in (("iou_uniform", ev.uniform, ev.uniform_occ), ("iou_near", ev.near, ev.near_occ)):
                pred = predict(f, pts, ev.transforms, chunk)
                row[metric] = float(iou(pred >= 0.5, occ).mean())
            out[name][s] = row
    return out


def composition_table(model, ev: EvaluationSet, sharpness=(1.0, 5.0)) -> dict:
    """IoU of one part model with the hard max and with soft blends of several sharpness s.

    The part occupancies o_b (P, n, K) are evaluated once per point set and composed each
    way (``model.compose``, which is the model's forward after ``part_occupancy``); the
    model's own composition is remembered for ``iou_table`` and ``joint_band_table``.
    Returns {"max": {...}, "softmax s=5": {...}, ...} with iou_uniform and iou_near.
    """
    ways = [("max", "max", None)] + [(f"softmax s={s:g}", "softmax", float(s)) for s in sharpness]
    out = {name: {} for name, _, _ in ways}
    keep = model.sharpness
    for metric, pts, occ in (("iou_uniform", ev.uniform, ev.uniform_occ), ("iou_near", ev.near, ev.near_occ)):
        part_occ = predict(model.part_occupancy, pts, ev.transforms)
        try:
            for name, how, s in ways:
                if s is not None:
                    model.sharpness = s
                pred = model.compose(part_occ, how)
                if how == model.composition and model.sharpness == keep:
                    _cached_predict(model, pts, ev.transforms, compute=lambda: pred)
                out[name][metric] = float(iou(pred >= 0.5, occ).mean())
        finally:
            model.sharpness = keep
    return out


def joint_band_table(models: dict, ev: EvaluationSet, near: float = 0.08, far: float = 0.16,
                     joints=LIMB_JOINTS) -> dict:
    """Error at joints vs away from them, on the near-surface points.

    d(p) = min over the limb joints k of |p - j_k(theta)| (posed joints). Points
    with d < ``near`` form the joint band, points with d > ``far`` the rest.
    In each band: error = fraction of points whose label O >= 0.5 is wrong,
    miss = fraction of the truly inside points labelled outside (holes and cracks:
    a crack between two rigid parts is inside points that no part claims), and IoU.
    Returns {model: {"error_joints", "error_away", "miss_joints", "miss_away",
    "iou_joints", "iou_away", "points_joints", "points_away"}} (pooled over poses).
    """
    names = load().joint_names
    ids = [names.index(j) for j in joints]
    d = torch.cdist(ev.near, ev.joints[:, ids]).min(-1).values          # (P, n)
    bands = {"joints": d < near, "away": d > far}
    out = {}
    for m, model in models.items():
        pred = _cached_predict(model, ev.near, ev.transforms) >= 0.5
        row = {}
        for b, mask in bands.items():
            p, t = pred[mask], ev.near_occ[mask]
            row[f"error_{b}"] = float((p != t).double().mean())
            row[f"miss_{b}"] = float((~p[t.bool()]).double().mean())
            row[f"iou_{b}"] = float(iou(p, t))
            row[f"points_{b}"] = int(mask.sum())
        out[m] = row
    return out


def format_table(table: dict, digits: int = 3) -> str:
    """A nested {row: {split: {metric: value}}} or {row: {metric: value}} table as text."""
    rows = list(table)
    first = table[rows[0]]
    nested = isinstance(next(iter(first.values())), dict)
    if nested:
        cols = [(s, k) for s, d in first.items() for k in d]
        head = ["model"] + [f"{s}:{k}" for s, k in cols]
        body = [[r] + [f"{table[r][s][k]:.{digits}f}" for s, k in cols] for r in rows]
    else:
        cols = list(first)
        head = ["model"] + cols
        body = [[r] + [(f"{table[r][c]:.{digits}f}" if isinstance(table[r][c], float)
                        else str(table[r][c])) for c in cols] for r in rows]
    widths = [max(len(x[i]) for x in [head] + body) for i in range(len(head))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(line, widths)) for line in [head] + body)


class Experiment(NamedTuple):
    models: dict        # {"U": model, "R": ..., "D": ..., "C": ...}
    sets: dict          # {"test_in": EvaluationSet, "test_ood": EvaluationSet}
    iou: dict           # iou_table(models, sets)
    bands: dict         # joint_band_table on test_in and test_ood: {split: {model: {...}}}
    losses: dict        # training loss curves


def articulated_experiment(kinds=("U", "R", "D", "C"), n_train: int = 16, n_test: int = 4,
                           steps: int = 300, n_eval: int = 10000, seed: int = 0,
                           progress: bool = True, dense_parts: float = 10.0, lr: float = 1e-2,
                           steps_by_kind: dict | None = None) -> Experiment:
    """Train each model kind on ``split("train", n_train)`` and score it on
    ``split("test_in", n_test)`` and ``split("test_ood", n_test)`` (seeded, deterministic).

    Claims it measures: D >= R in IoU on test_in; U loses the most IoU from
    test_in to test_ood; R misses more of the inside near the limb joints than
    away from them (cracks), while its error rate is about the same in both bands.
    """
    body = default_body()
    data = occupancy_dataset(split("train", n_train), seed=seed, body=body)
    sets = {s: evaluation_set(split(s, n_test), n_eval, seed=seed + 1000, body=body)
            for s in ("test_in", "test_ood")}
    models, losses = {}, {}
    for k in kinds:
        models[k] = make_model(k, body, seed=seed)
        n = (steps_by_kind or {}).get(k, steps)
        losses[k] = train_occupancy(models[k], data, n, lr=lr, seed=seed, progress=progress,
                                    dense_parts=dense_parts)
    table = iou_table(models, sets)
    bands = {s: joint_band_table(models, ev) for s, ev in sets.items()}
    return Experiment(models, sets, table, bands, losses)
