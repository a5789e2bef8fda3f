"""gDNA in miniature: a generative, forward-skinned model of clothed people (lecture 07).

Notation (gDNA, Chen et al. 2022). A subject s is a body shape beta_s in an outfit; its scans
are posed. Canonical space is the star pose; x_s a canonical point of subject s's *shaped* body,
x its place on the template body (beta = 0), x' a posed point.

- **Shape warp** M(x_s, beta) = x: the template point of a shaped canonical point. gDNA learns
  M as a network of (x, beta); the miniature uses the body model's own shape displacement
  delta_v = v_v(beta) - v_v(0) (star pose) carried to x_s by inverse-distance weights of its
  k nearest shaped vertices::

      M(x_s) = x_s - sum_i a_i delta_{v_i},   a_i = (1 / |x_s - v_i|) / sum_j (1 / |x_s - v_j|)

- **Canonical occupancy** O(x, z) -> (o, f): an MLP on [gamma(x), z] with an auto-decoded shape
  code z_s per subject and a Gaussian prior (loss term lambda |z_s|^2)::

      h_0 = [gamma(x), z],  h_{l+1} = softplus(W_l h_l + b_l),  [logit, f] = W_2 h_2 + b_2,  o = sigmoid(logit)

- **Forward skinning** as in SNARF/lecture 05: x' = sum_k w_k(x_s) B_k(theta, beta) x_s, roots
  x_s* from nine starts; o(x') = max over valid roots of O(M(x_s*), z_s). The miniature keeps
  W(x) fixed to the body's baked weights, so the roots do not depend on what is learned and are
  found once, before training (gDNA learns W jointly, through implicit differentiation).
- **Sampling**: fit N(mu, Sigma) to the trained codes; z = mu + L eps, L L^T = Sigma, eps ~ N(0, I).

Shapes: S subjects, P poses, N points, I starts (9), D code size, F feature size, V vertices.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from .body import BodyModel
from .checks import check_tensor
from .clothing import Outfit, clothed_mesh, garment_fields
from .geometry import inside_mesh, sample_near_surface, vertex_normals
from .metrics import iou
from .nn import fit, positional_encoding
from .poses import named_pose
from .skinning import (ForwardSkinning, VoxelWeights, bake_body_weights, distinct_roots, posed_occupancy,
                       relative_transforms, soft_max_occupancy)

__all__ = ["fit_gaussian", "gaussian_codes", "shape_warp", "code_prior", "gan_losses",
           "conditional_occupancy", "generate_occupancy", "ConditionalOccupancy", "N_FREQS"]

N_FREQS = 5          # gamma(x): 5 frequencies, 3 * 11 = 33 inputs


# ---------------------------------------------------------------- functional core

def fit_gaussian(codes: torch.Tensor, ridge: float = 1e-4) -> tuple[torch.Tensor, torch.Tensor]:
    """The Gaussian fitted to trained codes: mu = mean_s z_s,
    Sigma = 1/(S-1) sum_s (z_s - mu)(z_s - mu)^T + ridge I.   codes (S, D) -> mu (D,), Sigma (D, D)."""
    check_tensor("codes", codes, ("S", "D"))
    if codes.shape[0] < 2:
        raise ValueError(f"codes: need at least 2 codes to fit a covariance, got {codes.shape[0]}")
    mu = codes.mean(0)
    c = codes - mu
    sigma = c.T @ c / (codes.shape[0] - 1) + ridge * torch.eye(codes.shape[1], dtype=codes.dtype)
    return mu, sigma


def gaussian_codes(codes: torch.Tensor, eps: torch.Tensor, ridge: float = 1e-4) -> torch.Tensor:
    """New codes from the Gaussian fitted to trained ones (``fit_gaussian``):

        z_m = mu + L eps_m,   L = cholesky(Sigma)  (lower triangular, L L^T = Sigma)

    codes (S, D) trained codes; eps (M, D) standard normal draws -> (M, D) codes.
    """
    check_tensor("codes", codes, ("S", "D"))
    check_tensor("eps", eps, ("M", codes.shape[1]), dtype=codes.dtype)
    mu, sigma = fit_gaussian(codes, ridge)
    L = torch.linalg.cholesky(sigma)
    return mu + eps @ L.T


def shape_warp(points: torch.Tensor, shaped_vertices: torch.Tensor, offsets: torch.Tensor,
               k: int = 4) -> torch.Tensor:
    """M(x_s) = x_s - sum_i a_i delta_{v_i} over the k shaped vertices v_i nearest to x_s, with
    inverse-distance weights a_i = (1/d_i) / sum_j (1/d_j), d_i = max(|x_s - v_i|, 1e-8).

    points (N, 3) canonical points of a shaped body; shaped_vertices (V, 3) its vertices;
    offsets (V, 3) delta_v = shaped vertex - template vertex  ->  (N, 3) template points.
    """
    check_tensor("points", points, ("N", 3))
    check_tensor("shaped_vertices", shaped_vertices, ("V", 3), dtype=points.dtype)
    check_tensor("offsets", offsets, (shaped_vertices.shape[0], 3), dtype=points.dtype)
    if not 1 <= k <= shaped_vertices.shape[0]:
        raise ValueError(f"k: expected 1 <= k <= V = {shaped_vertices.shape[0]}, got {k}")
    if len(points) == 0:
        return points.clone()
    tree = cKDTree(shaped_vertices.detach().double().numpy())         # the k nearest, by a k-d tree
    _, idx = tree.query(points.detach().double().numpy(), k=k)
    idx = torch.as_tensor(idx, dtype=torch.long).reshape(len(points), k)
    d = (points[:, None, :] - shaped_vertices[idx]).norm(dim=-1)
    a = 1.0 / d.clamp_min(1e-8)
    a = a / a.sum(1, keepdim=True)
    return points - (a[..., None] * offsets[idx]).sum(1)


def code_prior(codes: torch.Tensor, sigma: float = 1.0) -> torch.Tensor:
    """The auto-decoder's Gaussian prior on the codes: mean_s |z_s|^2 / sigma^2.  (S, D) -> ()."""
    check_tensor("codes", codes, ("S", "D"))
    return (codes ** 2).sum(-1).mean() / sigma ** 2


def gan_losses(real_logits: torch.Tensor, fake_logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The non-saturating GAN losses (Goodfellow et al. 2014; gDNA's detail GAN uses them):

        L_D = mean softplus(-D(real)) + mean softplus(D(fake))     (= -log s(D(real)) - log(1 - s(D(fake))))
        L_G = mean softplus(-D(fake))                              (= -log s(D(fake)), not log(1 - s(D(fake))))

    real_logits (...), fake_logits (...) discriminator logits -> (L_D, L_G) scalars.
    """
    check_tensor("real_logits", real_logits, (...,))
    check_tensor("fake_logits", fake_logits, (...,), dtype=real_logits.dtype)
    sp = nn.functional.softplus
    return sp(-real_logits).mean() + sp(fake_logits).mean(), sp(-fake_logits).mean()


def conditional_occupancy(points: torch.Tensor, codes: torch.Tensor, W0: torch.Tensor, b0: torch.Tensor,
                          W1: torch.Tensor, b1: torch.Tensor, W2: torch.Tensor, b2: torch.Tensor):
    """O(x, z): h_0 = [gamma(x), z], h_1 = softplus(W0 h_0 + b0), h_2 = softplus(W1 h_1 + b1),
    [logit, f] = W2 h_2 + b2; gamma = ``vatutor.nn.positional_encoding(x, 5)``.

    points (N, 3) template points; codes (M, D), one per person; W0 (H, 33 + D), b0 (H,),
    W1 (H, H), b1 (H,), W2 (1 + F, H), b2 (1 + F,).
    Returns logits (M, N) and features (M, N, F).
    """
    check_tensor("points", points, ("N", 3))
    check_tensor("codes", codes, ("M", "D"), dtype=points.dtype)
    g = positional_encoding(points, N_FREQS)                                   # (N, 33)
    M, N = codes.shape[0], points.shape[0]
    h = torch.cat([g[None].expand(M, -1, -1), codes[:, None].expand(-1, N, -1)], -1)
    sp = nn.functional.softplus
    h = sp(h @ W0.T + b0)
    h = sp(h @ W1.T + b1)
    out = h @ W2.T + b2
    return out[..., 0], out[..., 1:]


def generate_occupancy(train_codes: torch.Tensor, eps: torch.Tensor, points: torch.Tensor,
                       shaped_vertices: torch.Tensor, offsets: torch.Tensor, W0, b0, W1, b1, W2, b2,
                       k: int = 4) -> torch.Tensor:
    """gDNA's generation at canonical points of a (new) body shape, in three steps:

        z_m = gaussian_codes(train_codes, eps)_m               new people
        x   = shape_warp(points, shaped_vertices, offsets, k)  into the template's canonical space
        o_m(x_s) = sigmoid(logit of conditional_occupancy(x, z_m))

    train_codes (S, D); eps (M, D); points (N, 3); shaped_vertices, offsets (V, 3); the network's
    weights as in ``conditional_occupancy``. Returns occupancy (M, N) in [0, 1].
    """
    z = gaussian_codes(train_codes, eps)
    x = shape_warp(points, shaped_vertices, offsets, k)
    logits, _ = conditional_occupancy(x, z, W0, b0, W1, b1, W2, b2)
    return torch.sigmoid(logits)


# ---------------------------------------------------------------- the network

class ConditionalOccupancy(nn.Module):
    """O(x, z) -> (logit, f) with its weights as plain tensors (``conditional_occupancy``).

    in: gamma(x) (33) and z (D); hidden H; out 1 + F. ``weights()`` returns
    (W0, b0, W1, b1, W2, b2) for the functional form (and the lecture's capstone).
    """

    def __init__(self, code_dim: int = 8, hidden: int = 64, features: int = 8, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        d_in = 3 * (2 * N_FREQS + 1) + code_dim

        def layer(n_out, n_in):
            bound = (1.0 / n_in) ** 0.5
            return (nn.Parameter((torch.rand(n_out, n_in, generator=g) * 2 - 1) * bound),
                    nn.Parameter(torch.zeros(n_out)))

        self.W0, self.b0 = layer(hidden, d_in)
        self.W1, self.b1 = layer(hidden, hidden)
        self.W2, self.b2 = layer(1 + features, hidden)
        self.code_dim, self.features = code_dim, features

    def weights(self) -> tuple:
        return (self.W0, self.b0, self.W1, self.b1, self.W2, self.b2)

    def forward(self, points: torch.Tensor, codes: torch.Tensor):
        """points (N, 3), codes (M, D) -> logits (M, N), features (M, N, F)."""
        return conditional_occupancy(points, codes, *self.weights())

    def paired(self, points: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """Logits of points (R, 3) each with its own code (R, D) -> (R,) (training batches)."""
        g = positional_encoding(points, N_FREQS)
        sp = nn.functional.softplus
        h = sp(torch.cat([g, codes], -1) @ self.W0.T + self.b0)
        h = sp(h @ self.W1.T + self.b1)
        return (h @ self.W2[:1].T + self.b2[:1])[..., 0]


class Field(NamedTuple):
    """What a trained model needs to answer occupancy queries: the network and its codes (S, D)."""
    network: ConditionalOccupancy
    codes: torch.Tensor
    warp: bool


# ---------------------------------------------------------------- data: subjects and their scans

# three training body shapes and one held out (betas: gender, age, muscle, weight, height, proportions)
TRAIN_SHAPES = ((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.5, 1.5, 0.0, 0.0), (0.0, 0.5, 0.0, -0.8, 0.2, 0.0))
HELD_OUT_SHAPE = (0.6, 0.3, 0.0, 1.0, 0.12, 1.0)


def random_outfit(name: str, generator: torch.Generator) -> Outfit:
    """A shirt with random cut and fit: offset 0.8-3 cm, flare 1-6 cm, sag 0.5-3 cm, hem at
    0-20 cm, sleeve 10-100 % of the upper arm (``vatutor.clothing.Outfit``, no skirt)."""
    u = torch.rand(5, generator=generator).tolist()
    return Outfit(name, shirt_offset=0.008 + 0.022 * u[0], shirt_flare=0.01 + 0.05 * u[1],
                  shirt_sag=0.005 + 0.025 * u[2], hem_height=0.2 * u[3], sleeve=0.1 + 0.9 * u[4])


def wrinkle_heights(points: torch.Tensor, directions: torch.Tensor, phases: torch.Tensor,
                    amplitude: float = 0.004, wavelength: float = 0.08) -> torch.Tensor:
    """Random-phase wrinkles: h(p) = a / sqrt(K) sum_k sin(2 pi <d_k, p> / lambda + phi_k).

    points (N, 3); directions (K, 3) unit; phases (K,)  ->  (N,) heights (metres).
    """
    check_tensor("points", points, ("N", 3))
    check_tensor("directions", directions, ("K", 3))
    check_tensor("phases", phases, (directions.shape[0],))
    arg = 2 * torch.pi * points @ directions.T / wavelength + phases
    return amplitude * arg.sin().sum(-1) / directions.shape[0] ** 0.5


def random_wrinkles(generator: torch.Generator, k: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """K random unit directions (K, 3) and phases (K,) in [0, 2 pi) for ``wrinkle_heights``."""
    d = nn.functional.normalize(torch.randn(k, 3, generator=generator), dim=-1)
    return d, 2 * torch.pi * torch.rand(k, generator=generator)


def dressed_mesh(body: BodyModel, betas: torch.Tensor, pose: torch.Tensor, fit: Outfit,
                 wrinkles: tuple | None = None):
    """A posed, shaped, clothed body (``clothing.clothed_mesh``) with wrinkles along the normals
    on the shirt: y_v += c_v h(v_rest) n_v, c_v = 1 where the shirt covers (offset > 0).

    betas (K,), pose (J, 3) -> vertices (V, 3), faces (F, 3).
    """
    out = body(betas[None], pose[None])
    m = clothed_mesh(out.vertices[0], fit)
    v = m.vertices
    if wrinkles is not None:
        covered = (garment_fields(fit)[0] > 1e-4).float()
        h = wrinkle_heights(body.v_template, *wrinkles) * covered
        v = v + h[:, None] * vertex_normals(v, m.faces)
    return v, m.faces


class ShapeSpace(NamedTuple):
    """Canonical (star) space of one body shape betas (K,): vertices (V, 3), transforms (J, 4, 4)
    B(star), offsets (V, 3) to the template's star vertices, and its forward skinning (the body's
    weights baked into a voxel grid)."""
    betas: torch.Tensor
    vertices: torch.Tensor
    transforms: torch.Tensor
    offsets: torch.Tensor
    skinning: ForwardSkinning


def shape_space(body: BodyModel, betas: torch.Tensor, resolution=(48, 48, 12)) -> ShapeSpace:
    """The star-pose canonical space of body shape betas (K,), with the body's baked weights."""
    star = named_pose("star")
    out = body(betas[None], star)
    template = body(None, star).vertices[0]
    v = out.vertices[0]
    lo, hi = v.min(0).values, v.max(0).values
    pad = 0.1 * (hi - lo).max()
    bounds = torch.stack([lo - pad, hi + pad])
    weights = VoxelWeights(bake_body_weights(v, body.lbs_weights, bounds, resolution), bounds)
    skin = ForwardSkinning(weights, None, joint_names=body.joint_names, max_steps=30)
    return ShapeSpace(betas, v, out.transforms[0], v - template, skin)


class Correspondence(NamedTuple):
    """Posed points' canonical candidates: shaped (..., N, I, 3) and warped to the template
    (..., N, I, 3), valid (..., N, I) bool."""
    shaped: torch.Tensor
    template: torch.Tensor
    valid: torch.Tensor


def canonical_candidates(space: ShapeSpace, posed_points: torch.Tensor, transforms: torch.Tensor) -> Correspondence:
    """Roots x_s* of d(x_s) = x' (lecture 05) for posed points (B, N, 3) of poses with bone
    transforms (B, J, 4, 4), then M(x_s*) by ``shape_warp``. Copies of a root are made invalid."""
    T = relative_transforms(transforms, space.transforms)
    c = space.skinning.correspondences(posed_points, T)
    valid = distinct_roots(c.canonical, c.valid)
    flat = c.canonical.reshape(-1, 3)
    warped = torch.zeros_like(flat)
    keep = valid.reshape(-1)
    warped[keep] = shape_warp(flat[keep], space.vertices, space.offsets)
    return Correspondence(c.canonical, warped.reshape(c.canonical.shape), valid)


class ScanData(NamedTuple):
    """Occupancy samples of S subjects in P poses each: labels (S, P, N), their canonical
    candidates (Correspondence with (S, P, N, I, ...)), the subjects' betas (S, K) and outfits,
    and the shape index of each subject (S,)."""
    labels: torch.Tensor
    candidates: Correspondence
    betas: torch.Tensor
    outfits: tuple
    shape_index: torch.Tensor


def posed_samples(body, betas, pose, fit, wrinkles, n: int, seed: int):
    """n points around one dressed scan (half within 1 cm, half within 4 cm) and inside labels."""
    v, f = dressed_mesh(body, betas, pose, fit, wrinkles)
    pts = sample_near_surface(v, f, n, (0.01, 0.04), seed)
    return pts, inside_mesh(pts, v, f).float()


def make_scan_data(body: BodyModel, spaces: list, shape_index, outfits: list, poses: torch.Tensor,
                   n_points: int = 1500, seed: int = 0) -> ScanData:
    """Every subject (shape ``spaces[shape_index[s]]``, ``outfits[s]``) in every pose: n_points
    labelled samples per scan (its own random-phase wrinkles), with their canonical candidates."""
    g = torch.Generator().manual_seed(seed)
    shape_index = torch.as_tensor(shape_index)
    labels, cands = [], []
    for s, fit in enumerate(tqdm(outfits, desc="scans", leave=False, mininterval=0.5)):
        space = spaces[int(shape_index[s])]
        betas = space.betas
        pts, lab = zip(*[posed_samples(body, betas, poses[p], fit, random_wrinkles(g), n_points,
                                       seed + 100 * s + p) for p in range(len(poses))])
        out = body(betas[None].expand(len(poses), -1), poses)
        cands.append(canonical_candidates(space, torch.stack(pts), out.transforms))
        labels.append(torch.stack(lab))
    cand = Correspondence(*(torch.stack([getattr(c, k) for c in cands]) for k in Correspondence._fields))
    betas = torch.stack([spaces[int(i)].betas for i in shape_index])
    return ScanData(torch.stack(labels), cand, betas, tuple(outfits), shape_index)


def make_shape_spaces(body: BodyModel, shapes) -> list:
    """ShapeSpace of each betas tuple in ``shapes``."""
    return [shape_space(body, torch.tensor(b, dtype=torch.float32)) for b in shapes]


# ---------------------------------------------------------------- training

def train_gdna(data: ScanData, warp: bool = True, steps: int = 500, scans_per_step: int = 4,
               points_per_scan: int = 256, code_dim: int = 8, hidden: int = 64, lr: float = 1e-2,
               prior: float = 1e-3, seed: int = 0, progress: bool = True, desc: str = "gDNA occupancy") -> Field:
    """Auto-decode O(x, z) and one code z_s per subject from posed occupancy samples:

        L = BCE(o(x'), 1[x' inside]) + lambda |z|^2,   o(x') = softmax-weighted max_i O(M(x_i*), z_s)

    (``skinning.soft_max_occupancy`` over the candidates, as SNARF trains). warp=False drops M:
    O sees the shaped canonical point x_s* (the ablation). Codes start at N(0, 0.01^2).
    """
    g = torch.Generator().manual_seed(seed)
    S, P, N = data.labels.shape
    net = ConditionalOccupancy(code_dim, hidden, seed=seed)
    codes = nn.Parameter(0.01 * torch.randn(S, code_dim, generator=g))
    holder = nn.Module()
    holder.net, holder.codes = net, nn.ParameterList([codes])
    x_all = data.candidates.template if warp else data.candidates.shaped
    I = x_all.shape[-2]

    def loss(step):
        s = torch.randint(0, S, (scans_per_step,), generator=g)
        p = torch.randint(0, P, (scans_per_step,), generator=g)
        i = torch.randint(0, N, (scans_per_step, points_per_scan), generator=g)
        x = x_all[s[:, None], p[:, None], i]                                  # (b, n, I, 3)
        valid = data.candidates.valid[s[:, None], p[:, None], i]
        z = codes[s][:, None, None].expand(-1, points_per_scan, I, -1)
        logits = net.paired(x[valid], z[valid])                              # only the distinct valid roots
        occ = torch.zeros(valid.shape).masked_scatter(valid, torch.sigmoid(logits))
        o = soft_max_occupancy(occ, valid).clamp(1e-5, 1 - 1e-5)
        target = data.labels[s[:, None], p[:, None], i]
        return nn.functional.binary_cross_entropy(o, target) + prior * code_prior(codes)

    fit(holder, loss, steps, lr, seed, desc=desc, progress=progress, lr_decay=0.1)
    return Field(net.eval().requires_grad_(False), codes.detach().clone(), warp)


# ---------------------------------------------------------------- evaluation

def posed_field_occupancy(field: Field, space: ShapeSpace, codes: torch.Tensor, posed_points: torch.Tensor,
                          transforms: torch.Tensor) -> torch.Tensor:
    """o(x') = max over valid roots of O(M(x*), z) (or O(x*, z) without the warp).

    codes (B, D), posed_points (B, N, 3), transforms (B, J, 4, 4) (the shaped body's) -> (B, N)."""
    c = canonical_candidates(space, posed_points, transforms)
    x = c.template if field.warp else c.shaped
    B, N, I = c.valid.shape
    z = codes[:, None, None].expand(-1, N, I, -1)
    with torch.no_grad():
        occ = torch.sigmoid(field.network.paired(x.reshape(-1, 3), z.reshape(-1, z.shape[-1])))
    return posed_occupancy(occ.reshape(B, N, I), c.valid)


def posed_iou(field: Field, body: BodyModel, space: ShapeSpace, betas: torch.Tensor, fit: Outfit,
              code: torch.Tensor, poses: torch.Tensor, n_points: int = 3000, seed: int = 0) -> float:
    """Mean near-surface IoU (points within 1-4 cm of the scan) of a person (code (D,)) in poses
    (P, J, 3) against its wrinkle-free dressed mesh."""
    ious = []
    for p in range(len(poses)):
        pts, lab = posed_samples(body, betas, poses[p], fit, None, n_points, seed + p)
        out = body(betas[None], poses[p:p + 1])
        occ = posed_field_occupancy(field, space, code[None], pts[None], out.transforms)[0]
        ious.append(float(iou(occ, lab)))
    return sum(ious) / len(ious)
