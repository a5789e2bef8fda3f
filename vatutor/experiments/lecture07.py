"""Lecture 07's seeded experiments: gDNA and SMPLicit in miniature.

Each function returns plain numbers (and the trained models, for pictures); the notebook prints
them and tests/test_lecture07_claims.py checks the direction of every claim.

1. ``gdna_experiment``: posed IoU in test_in vs test_ood poses (forward skinning generalises);
   a held-out body shape with and without the shape warp; held-out outfits: the minimum matching
   distance of sampled people vs the mean code.
2. ``detail_experiment``: L1 vs adversarial detail (high-frequency energy, variation with z_d,
   normal error).
3. ``smplicit_experiment``: one cloth network for all cuts vs one per cut; z_cut interpolation
   (sleeve length); z_style (offset from the body); fitting codes to silhouettes.
4. ``silhouette_fit_over_seeds``: the silhouette fit against the mean codes over several seeds (the
   one-seed comparison moves with 1e-6 differences in the posed body).
5. ``cut_networks_over_seeds``: one cloth network for all cuts vs one per cut, over seeds.
6. ``sampling_over_seeds``: claim 3 (sampled people vs the mean code on held-out outfits) over
   several seeds.
"""
from __future__ import annotations

import functools
import itertools

import torch

from ..body import BodyModel
from ..detail import detail_maps, detail_scores, train_detail
from ..generative import (HELD_OUT_SHAPE, TRAIN_SHAPES, Field, dressed_mesh, gan_losses, generate_occupancy,
                          make_scan_data, make_shape_spaces, posed_iou, random_outfit, shape_warp, train_gdna)
from ..geometry import bounding_box, mesh_from_field, sample_surface
from ..metrics import chamfer, nearest_distances
from ..poses import named_pose, split
from ..skinning import forward_lbs, relative_transforms
from ..smplicit import (CUTS, HELD_OUT, STYLES, VIEWS, body_offset, fit_silhouettes, garment_data, garment_points,
                        make_garment, silhouette, sleeve_length, surface_scores, train_cloth)

__all__ = ["gdna_setup", "gdna_experiment", "canonical_person", "pose_person", "detail_experiment",
           "smplicit_experiment", "cut_networks_over_seeds", "silhouette_fit_over_seeds", "sampling_over_seeds",
           "format_table"]


@functools.lru_cache(maxsize=2)
def _body() -> BodyModel:
    return BodyModel()


def gdna_setup(seed: int = 0, n_poses: int = 3, n_points: int = 1500) -> dict:
    """The data: 3 training shapes x 4 outfits (12 subjects) in ``n_poses`` training poses, plus a
    held-out shape and 2 held-out outfits. Returns {"body", "spaces" (4, the last held out),
    "outfits" (6, the last 2 held out), "subject_shape", "subject_outfit", "data"}."""
    body = _body()
    spaces = make_shape_spaces(body, TRAIN_SHAPES + (HELD_OUT_SHAPE,))
    g = torch.Generator().manual_seed(seed)
    outfits = [random_outfit(f"outfit {k}", g) for k in range(6)]
    subject_shape = [s for s in range(3) for _ in range(4)]
    subject_outfit = [o for _ in range(3) for o in range(4)]
    data = make_scan_data(body, spaces, subject_shape, [outfits[o] for o in subject_outfit],
                          split("train", n_poses, seed=seed), n_points, seed)
    return {"body": body, "spaces": spaces, "outfits": outfits, "subject_shape": subject_shape,
            "subject_outfit": subject_outfit, "data": data}


def canonical_person(field: Field, body: BodyModel, code: torch.Tensor | None, resolution: int = 40,
                     train_codes: torch.Tensor | None = None, eps: torch.Tensor | None = None, space=None,
                     generate=generate_occupancy, anchors_every: int = 50):
    """Marching cubes of one person in the star pose of a body shape (``space``, a ShapeSpace;
    None: the template). Either a code (D,) decoded by O(M(x), z), or train_codes and one eps
    (1, D) through ``generate`` (``generative.generate_occupancy`` or the student's), which warps
    with every ``anchors_every``-th shaped vertex. Occupancy is 0 farther than 8 cm from the body:
    outside the region the scans' roots cover, the network is unconstrained."""
    template = body(None, named_pose("star")).vertices[0]
    v = template if space is None else space.vertices
    offsets = torch.zeros_like(v) if space is None else space.offsets
    box = bounding_box(v, 0.05)
    weights = field.network.weights()
    anchors, anchor_offsets = v[::anchors_every], offsets[::anchors_every]

    def occ(x):
        with torch.no_grad():
            if eps is None:
                xt = x if space is None else shape_warp(x, v, offsets)
                o = torch.sigmoid(field.network(xt, code[None])[0][0])
            else:
                o = generate(train_codes, eps, x, anchors, anchor_offsets, *weights)[0]
            near = nearest_distances(x, v)[0].to(o.dtype) < 0.08
        return o * near

    return mesh_from_field(occ, box, resolution, chunk=16384)


def pose_person(vertices: torch.Tensor, body: BodyModel, space, pose: torch.Tensor) -> torch.Tensor:
    """Pose a canonical (star) mesh with forward skinning: x' = sum_k w_k(x) B_k x, w the body's
    baked weights of that shape, B_k relative to the star pose.  (V', 3), pose (J, 3) -> (V', 3)."""
    out = body(space.betas[None], pose[None])
    T = relative_transforms(out.transforms, space.transforms)
    return forward_lbs(vertices[None], space.skinning.weights(vertices)[None], T)[0]


def _mmd(field, body, codes, held_out, n_samples, resolution, seed):
    """Chamfer-L1 (cm) of K sampled people and of the mean code to each held-out outfit."""
    eps = torch.randn(n_samples, codes.shape[1], generator=torch.Generator().manual_seed(seed))
    gts = []
    for fit in held_out:
        verts, faces = dressed_mesh(body, torch.zeros(body.num_betas), named_pose("star")[0], fit)
        gts.append(sample_surface(verts, faces, 4000, seed)[0])

    def cds(mesh):
        if len(mesh[1]) == 0:
            return [float("inf")] * len(gts)
        pts = sample_surface(*mesh, 4000, seed)[0]
        return [100 * chamfer(pts, gt)["chamfer_l1"] for gt in gts]

    sampled = [cds(canonical_person(field, body, None, resolution, codes, eps[k:k + 1])) for k in range(n_samples)]
    mean = cds(canonical_person(field, body, codes.mean(0), resolution))
    per_outfit = [min(s[o] for s in sampled) for o in range(len(gts))]
    return {"mmd_samples_cm": sum(per_outfit) / len(per_outfit), "mean_code_cm": sum(mean) / len(mean),
            "samples_cm": sampled}


def gdna_experiment(seed: int = 0, steps: int = 500, n_eval: int = 2000, n_samples: int = 6,
                    resolution: int = 36, setup: dict | None = None, progress: bool = True) -> dict:
    """The three gDNA claims, seeded. Returns {"table": {...numbers...}, "fields": {"warp", "no_warp"},
    "setup": gdna_setup(...)}.

    - iou_test_in / iou_test_ood: near-surface posed IoU of 3 training subjects (one per shape)
      in 2 unseen in-distribution poses / 2 out-of-distribution poses (warp model);
    - iou_new_shape_warp / _no_warp: the held-out shape in each training outfit, with the mean code
      of that outfit's training subjects, in 1 test_in pose;
    - mmd_samples_cm / mean_code_cm: held-out outfits (template shape, star pose): the smallest
      Chamfer-L1 over n_samples sampled people vs the mean code's, averaged over the outfits.
    """
    s = setup if setup is not None else gdna_setup(seed)
    body, spaces, outfits, data = s["body"], s["spaces"], s["outfits"], s["data"]
    fields = {name: train_gdna(data, warp=warp, steps=steps, seed=seed, progress=progress, desc=name)
              for name, warp in (("warp", True), ("no_warp", False))}
    f = fields["warp"]
    test_in, test_ood = split("test_in", 2, seed=seed), split("test_ood", 2, seed=seed)
    subjects = [0, 5, 10]
    ious = {}
    for name, poses in (("in", test_in), ("ood", test_ood)):
        vals = []
        for k in subjects:
            sp = spaces[s["subject_shape"][k]]
            vals.append(posed_iou(f, body, sp, sp.betas, outfits[s["subject_outfit"][k]], f.codes[k], poses,
                                  n_eval, seed))
        ious[name] = sum(vals) / len(vals)
    new = spaces[3]
    shape_iou = {}
    for name, fld in fields.items():
        vals = []
        for o in range(4):
            z = fld.codes[torch.tensor(s["subject_outfit"]) == o].mean(0)
            vals.append(posed_iou(fld, body, new, new.betas, outfits[o], z, test_in[:1], n_eval, seed))
        shape_iou[name] = sum(vals) / len(vals)
    mmd = _mmd(f, body, f.codes, outfits[4:], n_samples, resolution, seed)
    table = {"iou_test_in": ious["in"], "iou_test_ood": ious["ood"],
             "iou_new_shape_warp": shape_iou["warp"], "iou_new_shape_no_warp": shape_iou["no_warp"],
             "mmd_samples_cm": mmd["mmd_samples_cm"], "mean_code_cm": mmd["mean_code_cm"]}
    return {"table": table, "fields": fields, "setup": s, "samples_cm": mmd["samples_cm"]}


def sampling_over_seeds(seeds=(0, 1, 2, 3, 4), steps: int = 500, n_samples: int = 6, resolution: int = 36,
                        progress: bool = True) -> dict:
    """Claim 3 of ``gdna_experiment`` repeated for each seed (data, outfits, training and samples all
    seeded by it; seed 0 gives the same numbers as ``gdna_experiment(seed=0)``): only the warp model
    is trained, about 7 CPU seconds per seed.

    Returns {"seeds": [...], "mmd_samples_cm": [...], "mean_code_cm": [...]} (Chamfer-L1 in cm,
    averaged over the two held-out outfits) and "difference_cm": [...] (mean code minus samples:
    positive when the samples come closer), with "mean" and "sd" (sample standard deviation) of each.
    """
    keys = ("mmd_samples_cm", "mean_code_cm", "difference_cm")
    out = {"seeds": list(seeds), **{k: [] for k in keys}}
    for seed in seeds:
        s = gdna_setup(seed)
        field = train_gdna(s["data"], warp=True, steps=steps, seed=seed, progress=progress, desc=f"warp (seed {seed})")
        m = _mmd(field, s["body"], field.codes, s["outfits"][4:], n_samples, resolution, seed)
        out["mmd_samples_cm"].append(m["mmd_samples_cm"])
        out["mean_code_cm"].append(m["mean_code_cm"])
        out["difference_cm"].append(m["mean_code_cm"] - m["mmd_samples_cm"])
    out["mean"] = {k: sum(out[k]) / len(out[k]) for k in keys}
    out["sd"] = {k: float(torch.tensor(out[k]).std()) if len(out[k]) > 1 else 0.0 for k in keys}
    return out


def detail_experiment(seed: int = 0, steps: int = 200, n_train: int = 48, n_test: int = 16,
                      field: Field | None = None, progress: bool = True, losses=gan_losses) -> dict:
    """L1 vs GAN detail on held-out maps (``detail.detail_scores``). With a gDNA field, the
    generator also sees its features f at each texel (mean code). Returns {"table": {"l1": {...},
    "gan": {...}}, "models", "train", "test"}."""
    train, test = detail_maps(n_train, seed=seed), detail_maps(n_test, seed=seed + 1)
    feats = None
    if field is not None:
        with torch.no_grad():
            feats = field.network(train.points, field.codes.mean(0)[None])[1][0]
    models, table = {}, {}
    for mode in ("l1", "gan"):
        models[mode] = train_detail(train, mode, steps, features=feats, seed=seed, progress=progress, losses=losses)
        table[mode] = detail_scores(models[mode], test, seed=seed, features=feats)
    return {"table": table, "models": models, "train": train, "test": test, "features": feats}


def smplicit_experiment(seed: int = 0, steps: int = 800, per_cut_steps: int = 800, n: int = 4500,
                        n_interp: int = 5, progress: bool = True) -> dict:
    """The SMPLicit claims, seeded (see the module docstring). Returns {"table": {...},
    "sleeve": [(t, length)], "style": [(t, offset, sleeve)], "model", "data"}.

    - one_cd_cm / one_f1 vs per_cut_cd_cm / per_cut_f1: the 4 "regular" garments reconstructed
      by the network trained on all garments vs one network per cut (trained on that cut's styles,
      ``per_cut_steps`` steps each of 512 samples; seed 0, Chamfer-L1 with 1024 samples per step, measured
      before the AVX2 pin: 8.8 cm after 200 steps, 2.4 after 400, 1.24 after 800, 1.16 after 1600; with
      the pin 1.32 after 800 of 512);
    - sleeve: sleeve length (m) along z_cut = (1-t) E(sleeveless) + t E(long), style "regular";
    - style: body offset and sleeve length along z_style from "tight" to "loose", cut "elbow";
    - fit_cd_cm vs nearest_train_cd_cm and mean_code_cd_cm: held-out garments from silhouettes.
    """
    body, combos, data, model = _cloth_model(seed, steps, n, progress)
    zc = model.cut_code(data.coverage)
    index = {c: k for k, c in enumerate(combos)}
    table = _cut_comparison(model, data, combos, per_cut_steps, seed, progress)
    sleeve = []
    a, b = zc[index[("sleeveless", "regular")]], zc[index[("long", "regular")]]
    st = model.style[index[("long", "regular")]]
    for t in torch.linspace(0, 1, n_interp).tolist():
        pts = garment_points(model, data, (1 - t) * a + t * b, st, seed=seed)
        sleeve.append((t, sleeve_length(pts, body)))
    style = []
    sa, sb = model.style[index[("elbow", "tight")] if ("elbow", "tight") in index else index[("long", "tight")]], \
        model.style[index[("elbow", "loose")]]
    ze = zc[index[("elbow", "loose")]]
    for t in (0.0, 0.5, 1.0):
        pts = garment_points(model, data, ze, (1 - t) * sa + t * sb, seed=seed)
        style.append((t, body_offset(pts, body), sleeve_length(pts, body)))
    truth = [(c, sleeve_length(data.garments[index[(c, "regular")]].vertices, body)) for c in CUTS]
    table.update(_silhouette_fits(model, data, zc, body, seed))
    return {"table": table, "sleeve": sleeve, "style": style, "true_sleeve": truth, "model": model, "data": data}


def _cut_comparison(model, data, combos, per_cut_steps: int, seed: int, progress: bool,
                    per_cut_batch: int = 512) -> dict:
    """CD-L1 (cm) and F@1cm of the 4 "regular" garments: the network trained on all garments
    (``model``) vs one network per cut, trained on that cut's styles for ``per_cut_steps`` steps
    of ``per_cut_batch`` samples (half the one network's batch, for the time budget: with 3 or 2
    garments instead of 10, each garment is still sampled more often than by the one network)."""
    zc = model.cut_code(data.coverage)
    index = {c: k for k, c in enumerate(combos)}
    one, per = [], []
    for cut in CUTS:
        k = index[(cut, "regular")]
        one.append(surface_scores(garment_points(model, data, zc[k], model.style[k], seed=seed), data.garments[k]))
        ks = [index[c] for c in combos if c[0] == cut]
        sub = data._replace(points=data.points[ks], features=data.features[ks], distances=data.distances[ks],
                            coverage=data.coverage[ks], garments=tuple(data.garments[i] for i in ks))
        m = train_cloth(sub, per_cut_steps, batch=per_cut_batch, lr=5e-3, seed=seed, progress=progress,
                        desc=f"cloth UDF ({cut})")
        j = ks.index(k)
        per.append(surface_scores(garment_points(m, sub, m.cut_code(sub.coverage)[j], m.style[j], seed=seed),
                                  data.garments[k]))
    mean = lambda rows, key: sum(r[key] for r in rows) / len(rows)  # noqa: E731
    return {"one_cd_cm": mean(one, "cd_l1_cm"), "one_f1": mean(one, "f1cm"),
            "per_cut_cd_cm": mean(per, "cd_l1_cm"), "per_cut_f1": mean(per, "f1cm")}


def cut_networks_over_seeds(seeds=(0, 1, 2), steps: int = 800, per_cut_steps: int = 800, n: int = 4500,
                            progress: bool = True) -> dict:
    """The one-network vs per-cut comparison of ``smplicit_experiment`` for each seed (data,
    training and surfaces seeded by it): about 36 CPU seconds per seed.
    Returns {"seeds": [...], key: [one number per seed]} for the keys of ``_cut_comparison``."""
    keys = ("one_cd_cm", "one_f1", "per_cut_cd_cm", "per_cut_f1")
    out = {"seeds": list(seeds), **{k: [] for k in keys}}
    for seed in seeds:
        _, combos, data, model = _cloth_model(seed, steps, n, progress)
        row = _cut_comparison(model, data, combos, per_cut_steps, seed, progress)
        for k in keys:
            out[k].append(row[k])
    return out


def _cloth_model(seed: int, steps: int, n: int, progress: bool):
    """The body, the training (cut, style) combinations, their GarmentData and the cloth UDF
    trained on all of them (seeded)."""
    body = _body()
    combos = [c for c in itertools.product(CUTS, STYLES) if c not in HELD_OUT]
    data = garment_data(body, combos, n, seed)
    model = train_cloth(data, steps, lr=5e-3, seed=seed, progress=progress, desc="cloth UDF (all cuts)")
    return body, combos, data, model


def silhouette_fit_over_seeds(seeds=(0, 1, 2, 3, 4), steps: int = 800, n: int = 4500,
                              progress: bool = True, loss: str = "course") -> dict:
    """The silhouette-fit comparison of ``smplicit_experiment`` repeated for each seed (garment
    samples, network training and fit all seeded by it): about 17 CPU seconds per seed.
    loss: the image loss of ``smplicit.fit_silhouettes`` ("course" or "smplicit").

    Returns {"seeds": [...], "fit_cd_cm": [...], "nearest_train_cd_cm": [...],
    "mean_code_cd_cm": [...]} (one Chamfer-L1 in cm per seed, averaged over the HELD_OUT
    garments) and "mean": {key: the average over seeds}.
    """
    keys = ("fit_cd_cm", "nearest_train_cd_cm", "mean_code_cd_cm")
    out = {"seeds": list(seeds), **{k: [] for k in keys}}
    for seed in seeds:
        body, _, data, model = _cloth_model(seed, steps, n, progress)
        row = _silhouette_fits(model, data, model.cut_code(data.coverage), body, seed, loss=loss)
        for k in keys:
            out[k].append(row[k])
    out["mean"] = {k: sum(out[k]) / len(out[k]) for k in keys}
    return out


def _views(garment, bounds, seed):
    pts = sample_surface(garment.vertices, garment.faces, 20_000, seed)[0]
    return {v: silhouette(pts, v, bounds) for v in VIEWS}


def _silhouette_fits(model, data, zc, body, seed, steps: int = 40, loss: str = "course") -> dict:
    """Held-out garments from front and side silhouettes: Chamfer-L1 (cm) of the fitted codes, of
    the training garment whose silhouettes overlap most (its codes, same network) and of the mean
    codes, averaged over the HELD_OUT combinations."""
    train_views = [_views(g, data.bounds, seed) for g in data.garments]
    iou2 = lambda a, b: sum(float((a[v] & b[v]).sum() / (a[v] | b[v]).sum()) for v in VIEWS)  # noqa: E731
    rows = {"fit_cd_cm": [], "nearest_train_cd_cm": [], "mean_code_cd_cm": []}
    for cut, style in HELD_OUT:
        gm = make_garment(body, cut, style)
        masks = _views(gm, data.bounds, seed)
        near = max(range(len(train_views)), key=lambda k: iou2(masks, train_views[k]))
        zc0, zs0 = zc.mean(0), model.style.mean(0)
        fc, fs, _ = fit_silhouettes(model, data, masks, zc0, zs0, steps, seed=seed, loss=loss)
        for key, (a, b) in (("fit_cd_cm", (fc, fs)), ("nearest_train_cd_cm", (zc[near], model.style[near])),
                            ("mean_code_cd_cm", (zc0, zs0))):
            rows[key].append(surface_scores(garment_points(model, data, a, b, seed=seed), gm, seed=seed)["cd_l1_cm"])
    return {k: sum(v) / len(v) for k, v in rows.items()}


def format_table(table: dict) -> str:
    """A {name: number} table as aligned text."""
    w = max(len(k) for k in table)
    return "\n".join(f"{k:<{w}s}  {v:8.3f}" for k, v in table.items())
