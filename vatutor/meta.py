"""Meta-learned neural SDFs (MetaAvatar in miniature): SIREN as a function of a flat parameter
vector, Reptile, and a pose hypernetwork.

Notation: phi are meta-learned weights (a flat vector (P,)), theta the weights adapted to one
subject; a SIREN with layers l = 0..L-1 of width H maps x (..., N, 3) to f (..., N):

    h_0 = x,   h_{l+1} = sin(omega_0 (W_l h_l + b_l)),   f = W_L h_L + b_L,   omega_0 = 30,

initialised as SIREN (Sitzmann et al. 2020): W_0 ~ U(-1/n, 1/n) and W_l ~ U(-sqrt(6/n)/omega_0,
sqrt(6/n)/omega_0) for l > 0 (n the fan-in), which keeps the pre-activations of every layer
distributed alike however deep the network is (``vatutor.nn.Siren`` builds it; this module
reads its parameters as one vector).

**Reptile** (Nichol et al. 2018), the outer loop MetaAvatar uses: for a batch of subjects s,
start from phi, take k inner Adam steps on the subject's IGR loss to get theta_s, then move
phi a step epsilon towards the adapted weights,

    phi <- phi + epsilon (mean_s theta_s - phi).

**Pose hypernetwork** (MetaAvatar): a small MLP g maps the pose code p to residuals of the
meta-learned SIREN weights, W_l(p) = W_l + A_l diag(c_l(p)) B_l (rank r factors A_l (H_out, r),
B_l (r, H_in)), b_l(p) = b_l + d_l(p); the last layer of g is zero-initialised, so at the start
W(p) = W. At test time only the hypernetwork is fine-tuned on the few views.
"""
from __future__ import annotations

import math
from typing import Callable

import torch
from torch import nn

from .checks import check_tensor
from .igr import igr_loss, off_surface_points
from .nn import MLP, Siren

__all__ = ["siren_bound", "sine_layer", "siren_layer", "siren_shapes", "siren_init", "unflatten",
           "siren_forward", "siren_sdf", "reptile_update", "adapt", "reptile_step", "meta_learn",
           "train_reptile", "train_pretrained", "fine_tune", "PoseHyperNet", "hyper_sdf"]


# ---------------------------------------------------------------- SIREN, functionally

def siren_bound(fan_in: int, first: bool, omega0: float = 30.0) -> float:
    """SIREN's uniform bound: 1 / n for the first layer, sqrt(6 / n) / omega_0 for the others."""
    return 1.0 / fan_in if first else math.sqrt(6.0 / fan_in) / omega0


def sine_layer(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, omega0: float = 30.0):
    """sin(omega_0 (W h + b)).  x (..., N, n); weight (out, n) or (..., out, n) (one per batch
    element, as the hypernetwork makes); bias (out,) or (..., out)  ->  (..., N, out)."""
    if weight.ndim == 2:
        return torch.sin(omega0 * (x @ weight.T + bias))
    return torch.sin(omega0 * (x @ weight.transpose(-1, -2) + bias.unsqueeze(-2)))


def siren_layer(x: torch.Tensor, u: torch.Tensor, bias: torch.Tensor, first: bool,
                omega0: float = 30.0) -> torch.Tensor:
    """A freshly initialised SIREN layer applied to x: W = c (2u - 1) from uniform draws
    u ~ U(0, 1), c = siren_bound(n, first, omega_0), then sin(omega_0 (W x + b)).

    x (..., N, n); u (out, n) in [0, 1); bias (out,)  ->  (..., N, out).
    """
    check_tensor("u", u, ("out", x.shape[-1]))
    check_tensor("bias", bias, (u.shape[0],))
    weight = siren_bound(u.shape[1], first, omega0) * (2 * u - 1)
    return sine_layer(x, weight, bias, omega0)


def siren_shapes(in_dim: int = 3, hidden: int = 64, layers: int = 3) -> list:
    """Shapes of the parameters in ``nn.Siren``'s order: [W_0, b_0, ..., W_L, b_L]."""
    dims = [in_dim] + [hidden] * layers + [1]
    return [s for i in range(layers + 1) for s in ((dims[i + 1], dims[i]), (dims[i + 1],))]


def siren_init(in_dim: int = 3, hidden: int = 64, layers: int = 3, seed: int = 0) -> torch.Tensor:
    """SIREN-initialised weights of ``vatutor.nn.Siren`` as a flat vector (P,) (seeded; the
    global generator is left as it was)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = Siren(in_dim, 1, hidden, layers)
    return nn.utils.parameters_to_vector(model.parameters()).detach()


def unflatten(params: torch.Tensor, shapes: list) -> list:
    """Split a flat vector (..., P) into tensors of ``shapes`` (with the leading batch dims)."""
    sizes = [math.prod(s) for s in shapes]
    if params.shape[-1] != sum(sizes):
        raise ValueError(f"params: expected {sum(sizes)} values for shapes {shapes}, "
                         f"got {params.shape[-1]}")
    lead = params.shape[:-1]
    return [p.reshape(*lead, *s) for p, s in zip(params.split(sizes, -1), shapes)]


def siren_forward(weights: list, x: torch.Tensor, omega0: float = 30.0,
                  layer: Callable = sine_layer) -> torch.Tensor:
    """f(x) of a SIREN given [W_0, b_0, ..., W_L, b_L] (each optionally batched).  x (..., N, n)
    -> (..., N). ``layer`` is the sine layer (the lecture can pass the student's)."""
    h = x
    for i in range(0, len(weights) - 2, 2):
        h = layer(h, weights[i], weights[i + 1], omega0)
    W, b = weights[-2], weights[-1]
    out = h @ W.T + b if W.ndim == 2 else h @ W.transpose(-1, -2) + b.unsqueeze(-2)
    return out[..., 0]


def siren_sdf(params: torch.Tensor, x: torch.Tensor, hidden: int = 64, layers: int = 3,
              omega0: float = 30.0) -> torch.Tensor:
    """f(x; theta) of a SIREN with flat weights theta (P,).  x (..., N, in_dim) -> (..., N)."""
    return siren_forward(unflatten(params, siren_shapes(x.shape[-1], hidden, layers)), x, omega0)


# ---------------------------------------------------------------- Reptile

def reptile_update(meta: torch.Tensor, adapted: torch.Tensor, epsilon: float) -> torch.Tensor:
    """phi + epsilon (mean_s theta_s - phi).  meta (P,), adapted (S, P) -> (P,)."""
    check_tensor("meta", meta, ("P",))
    check_tensor("adapted", adapted, ("S", meta.shape[0]))
    return meta + epsilon * (adapted.mean(0) - meta)


def adapt(params: torch.Tensor, loss_fn: Callable, steps: int, lr: float,
          snapshots: tuple = ()) -> tuple:
    """theta = k Adam steps on loss_fn(theta, step) from a copy of params (P,).

    Returns theta (P,) and {step: theta after that many steps} for the requested snapshots.
    """
    theta = params.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([theta], lr=lr)
    saved = {0: theta.detach().clone()} if 0 in snapshots else {}
    for k in range(steps):
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(theta, k)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"adapt: the loss became {loss.item()} at step {k}")
        loss.backward()
        opt.step()
        if k + 1 in snapshots:
            saved[k + 1] = theta.detach().clone()
    return theta.detach(), saved


def reptile_step(meta: torch.Tensor, surface: torch.Tensor, normals: torch.Tensor,
                 free: torch.Tensor, inner_steps: int = 3, inner_lr: float = 1e-3,
                 epsilon: float = 0.5, hidden: int = 64, layers: int = 3) -> torch.Tensor:
    """One Reptile iteration of a SIREN SDF over a batch of S subjects.

    For each subject s: theta_s = ``inner_steps`` Adam steps (lr ``inner_lr``, fresh state) from
    phi on the IGR loss ``igr_loss`` of f(.; theta) on surface[s] (N, 3) with normals[s] and
    free[s] (M, 3); then phi + epsilon (mean_s theta_s - phi).

    meta (P,); surface, normals (S, N, 3); free (S, M, 3)  ->  new meta (P,) (no gradient).
    """
    check_tensor("surface", surface, ("S", "N", 3))
    check_tensor("normals", normals, surface.shape)
    check_tensor("free", free, (surface.shape[0], "M", 3))
    adapted = []
    for s in range(surface.shape[0]):
        def loss(theta, _k, s=s):
            return igr_loss(lambda x: siren_sdf(theta, x, hidden, layers), surface[s], normals[s], free[s])
        adapted.append(adapt(meta, loss, inner_steps, inner_lr)[0])
    return reptile_update(meta.detach(), torch.stack(adapted), epsilon).detach()


def _progress(n, desc, progress):
    from tqdm.auto import tqdm
    return tqdm(range(n), desc=desc, disable=not progress, leave=False, mininterval=0.5)


def meta_learn(meta: torch.Tensor, loss_fn: Callable, n_subjects: int, outer_steps: int = 100,
               batch: int = 2, inner_steps: int = 5, inner_lr: float = 1e-3, epsilon: float = 0.5,
               seed: int = 0, update: Callable = reptile_update, progress: bool = True,
               desc: str = "Reptile") -> torch.Tensor:
    """Reptile with any per-subject loss: loss_fn(theta (P,), s, generator) -> scalar.

    Each outer step draws ``batch`` subjects, adapts phi to each with ``inner_steps`` Adam
    steps, and applies ``update`` (phi, stack of theta_s, epsilon). Returns phi (P,).
    """
    g = torch.Generator().manual_seed(seed)
    phi = meta.detach().clone()
    for _ in _progress(outer_steps, desc, progress):
        chosen = torch.randperm(n_subjects, generator=g)[:batch].tolist()
        adapted = [adapt(phi, lambda th, k, s=s: loss_fn(th, s, g), inner_steps, inner_lr)[0]
                   for s in chosen]
        phi = update(phi, torch.stack(adapted), epsilon).detach()
    return phi


def _batch(surface, normals, n_points, n_free, g):
    """A random subset of each subject's points and fresh free-space points."""
    idx = torch.randint(0, surface.shape[-2], (n_points,), generator=g)
    free = off_surface_points(n_free * surface.shape[0], g).reshape(surface.shape[0], n_free, 3)
    return surface[:, idx], normals[:, idx], free


def train_reptile(surface: torch.Tensor, normals: torch.Tensor, outer_steps: int = 100,
                  batch: int = 2, inner_steps: int = 5, inner_lr: float = 1e-3, epsilon: float = 0.5,
                  hidden: int = 64, layers: int = 3, n_points: int = 1000, seed: int = 0,
                  step: Callable = reptile_step, progress: bool = True) -> torch.Tensor:
    """Meta-learn a SIREN SDF initialisation over subjects with Reptile.

    surface, normals (S, N, 3): each training subject's canonical scan. Every outer step draws
    ``batch`` subjects and n_points of their points and calls ``step`` (``reptile_step``, or the
    student's). Returns phi (P,).
    """
    g = torch.Generator().manual_seed(seed)
    phi = siren_init(3, hidden, layers, seed)
    for _ in _progress(outer_steps, "Reptile", progress):
        chosen = torch.randperm(surface.shape[0], generator=g)[:batch]
        s, n, free = _batch(surface[chosen], normals[chosen], n_points, n_points, g)
        phi = step(phi, s, n, free, inner_steps, inner_lr, epsilon, hidden, layers)
    return phi


def train_pretrained(surface: torch.Tensor, normals: torch.Tensor, steps: int = 500, batch: int = 2,
                     lr: float = 1e-3, hidden: int = 64, layers: int = 3, n_points: int = 1000,
                     seed: int = 0, progress: bool = True) -> torch.Tensor:
    """Plain multi-subject pretraining: one SIREN minimising the mean IGR loss over batches of
    subjects (the baseline Reptile is compared with).  surface, normals (S, N, 3) -> theta (P,)."""
    g = torch.Generator().manual_seed(seed)

    def loss(theta, _k):
        chosen = torch.randperm(surface.shape[0], generator=g)[:batch]
        s, n, free = _batch(surface[chosen], normals[chosen], n_points, n_points, g)
        return igr_loss(lambda x: siren_sdf(theta, x, hidden, layers), s, n, free)
    return adapt(siren_init(3, hidden, layers, seed), loss, steps, lr)[0]


def fine_tune(init: torch.Tensor, points: torch.Tensor, normals: torch.Tensor, steps: int = 100,
              lr: float = 1e-3, snapshots: tuple = (0, 20, 100), hidden: int = 64, layers: int = 3,
              n_points: int = 1000, seed: int = 0, eikonal: Callable | None = None) -> dict:
    """Fit a SIREN SDF from ``init`` (P,) to the observed points (N, 3) with normals (N, 3) by
    Adam on the IGR loss; returns {k: theta_k} at the snapshot steps."""
    g = torch.Generator().manual_seed(seed)
    kw = {} if eikonal is None else {"eikonal": eikonal}

    def loss(theta, _k):
        s, n, free = _batch(points[None], normals[None], n_points, n_points, g)
        return igr_loss(lambda x: siren_sdf(theta, x, hidden, layers), s[0], n[0], free[0], **kw)
    return adapt(init, loss, max(snapshots), lr, tuple(snapshots))[1]


# ---------------------------------------------------------------- pose hypernetwork

class PoseHyperNet(nn.Module):
    """Pose code p (B, D) -> SIREN weights W_l(p) = W_l + D_l + A_l diag(c_l(p)) B_l,
    b_l(p) = b_l + e_l + d_l(p) around frozen meta-learned weights ``base`` (P,) (MetaAvatar's
    hypernetwork; the pose-dependent part has low rank r).

    ``static`` holds the full residuals (D_l, e_l) (zero-initialised); the MLP g: p -> (c_0 ..
    c_{L-1}, d, w_out) is zero-initialised in its last layer, so every pose starts at the base SIREN. forward(p) returns the weight list for ``siren_forward`` with
    a leading batch dimension B.
    """

    def __init__(self, base: torch.Tensor, pose_dim: int = 4, hidden: int = 64, layers: int = 3,
                 rank: int = 4, width: int = 32, seed: int = 0):
        super().__init__()
        self.shapes = siren_shapes(3, hidden, layers)
        self.register_buffer("base", base.detach().clone())
        self.static = nn.Parameter(torch.zeros_like(self.base))
        g = torch.Generator().manual_seed(seed)
        dims = [3] + [hidden] * layers
        self.A = nn.ParameterList(
            nn.Parameter(siren_bound(dims[i], i == 0) * (2 * torch.rand(hidden, rank, generator=g) - 1))
            for i in range(layers))
        self.B = nn.ParameterList(nn.Parameter(2 * torch.rand(rank, dims[i], generator=g) - 1)
                                  for i in range(layers))
        self.rank, self.layers, self.hidden = rank, layers, hidden
        n_out = layers * rank + layers * hidden + hidden + 1
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.g = MLP(pose_dim, n_out, hidden=width, layers=2, activation="tanh")
        nn.init.zeros_(self.g.out.weight)
        nn.init.zeros_(self.g.out.bias)

    def forward(self, pose: torch.Tensor) -> list:
        check_tensor("pose", pose, ("B", self.g.in_dim))
        B, L, r, H = pose.shape[0], self.layers, self.rank, self.hidden
        out = self.g(pose)
        c, d, w_out = out.split([L * r, L * H, H + 1], -1)
        c, d = c.reshape(B, L, r), d.reshape(B, L, H)
        base = unflatten(self.base + self.static, self.shapes)
        weights = []
        for i in range(L):
            dW = torch.einsum("or,br,ri->boi", self.A[i], c[:, i], self.B[i])
            weights += [base[2 * i] + dW, base[2 * i + 1] + d[:, i]]
        weights += [base[-2] + w_out[:, None, :H], base[-1] + w_out[:, H:]]
        return weights


def hyper_sdf(model: PoseHyperNet, pose: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """f(x; W(p)): one pose-dependent SIREN per pose.  pose (B, D), x (B, N, 3) -> (B, N)."""
    return siren_forward(model(pose), x)
