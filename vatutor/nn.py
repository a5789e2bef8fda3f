"""Small networks and a training loop, sized for a laptop CPU.

- ``MLP``: x -> W_L s(... s(W_1 x + b_1) ...) + b_L, optional skip (input
  concatenated to a hidden layer, as in DeepSDF / SNARF)
- ``positional_encoding``: gamma(x) = (x, sin(2^k pi x), cos(2^k pi x))_{k<L}
- ``Siren``: h_{l+1} = sin(omega_0 (W_l h_l + b_l)), omega_0 = 30, with the
  SIREN initialisation (first layer U(-1/n, 1/n), others U(+-sqrt(6/n)/omega_0))
- ``BoxField``: f(x) = MLP(gamma((x - c) / s)), c the centre of a box and s its half
  largest side (the course's coordinate-network field; -> logits or distances)
- ``fit``: Adam on a loss closure, with a tqdm progress bar
- ``seeded``: run a block with torch's global generator seeded, then restore it
  (network initialisation without reseeding the caller's RNG)
"""
from __future__ import annotations

import contextlib
import math
from typing import Callable

import torch
from torch import nn
from tqdm.auto import tqdm

from .checks import check_tensor

__all__ = ["MLP", "positional_encoding", "PositionalEncoding", "Siren", "BoxField", "fit", "flush_denormals",
           "seeded"]


@contextlib.contextmanager
def seeded(seed: int):
    """Inside, torch's global generator starts from ``seed``; on exit the caller's state is back.

    For code that draws from the global generator (``nn.Linear``'s initialisation,
    a loss closure): the result depends on ``seed`` only, and the caller's random
    stream is left as it was (no global reseeding).
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        yield


@contextlib.contextmanager
def flush_denormals():
    """Flush denormal floats to zero while inside (switched back off on exit).

    Softplus with beta = 100 computes exp(-100 |x|), which underflows into
    denormal numbers that a CPU handles about 5x slower; flushing them changes
    no result above 1e-38. torch has no getter for the flag, so it is reset to
    its default (off) on exit. ``fit`` trains inside it.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class MLP(nn.Module):
    """A fully connected network.

    Args:
        in_dim, out_dim: sizes of x (..., in_dim) and of the output (..., out_dim).
        hidden: width of every hidden layer; layers: number of hidden layers.
        activation: "relu", "softplus" (beta=100, SNARF's smooth ReLU) or "tanh".
        skip: indices of hidden layers whose input is concatenated with x.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 128, layers: int = 4,
                 activation: str = "softplus", skip: tuple = (), out_bias: float = 0.0):
        super().__init__()
        acts = {"relu": nn.ReLU(), "softplus": nn.Softplus(beta=100), "tanh": nn.Tanh()}
        if activation not in acts:
            raise ValueError(f"activation: expected one of {sorted(acts)}, got {activation!r}")
        self.act, self.skip, self.in_dim = acts[activation], tuple(skip), in_dim
        dims = [in_dim] + [hidden] * layers
        self.hidden = nn.ModuleList(
            nn.Linear(dims[i] + (in_dim if i in self.skip else 0), dims[i + 1]) for i in range(layers))
        self.out = nn.Linear(dims[-1], out_dim)
        nn.init.constant_(self.out.bias, out_bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"MLP input: expected last dimension {self.in_dim}, got {tuple(x.shape)}")
        h = x
        for i, layer in enumerate(self.hidden):
            if i in self.skip:
                h = torch.cat([h, x], -1)
            h = self.act(layer(h))
        return self.out(h)


def positional_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """gamma(x) = (x, sin(2^k pi x), cos(2^k pi x)) for k < n_freqs.  (..., D) -> (..., D (2L + 1))."""
    if n_freqs == 0:
        return x
    freqs = (2.0 ** torch.arange(n_freqs, dtype=x.dtype, device=x.device)) * math.pi
    xf = x[..., None, :] * freqs[:, None]                          # (..., L, D)
    return torch.cat([x, xf.sin().flatten(-2), xf.cos().flatten(-2)], -1)


class PositionalEncoding(nn.Module):
    def __init__(self, n_freqs: int):
        super().__init__()
        self.n_freqs = n_freqs

    def out_dim(self, in_dim: int) -> int:
        return in_dim * (2 * self.n_freqs + 1)

    def forward(self, x):
        return positional_encoding(x, self.n_freqs)


class Siren(nn.Module):
    """SIREN: sine activations with omega_0 = 30 (MetaAvatar's field: 5 x 256 in the paper).

    in_dim -> out_dim; hidden width and number of hidden layers are arguments.
    """

    def __init__(self, in_dim: int = 3, out_dim: int = 1, hidden: int = 64, layers: int = 3,
                 omega0: float = 30.0):
        super().__init__()
        self.omega0 = omega0
        dims = [in_dim] + [hidden] * layers
        self.hidden = nn.ModuleList(nn.Linear(dims[i], dims[i + 1]) for i in range(layers))
        self.out = nn.Linear(hidden, out_dim)
        with torch.no_grad():
            for i, layer in enumerate(self.hidden):
                n = layer.in_features
                bound = 1 / n if i == 0 else math.sqrt(6 / n) / omega0
                layer.weight.uniform_(-bound, bound)
            n = self.out.in_features
            self.out.weight.uniform_(-math.sqrt(6 / n) / omega0, math.sqrt(6 / n) / omega0)

    def forward(self, x):
        h = x
        for layer in self.hidden:
            h = torch.sin(self.omega0 * layer(h))
        return self.out(h)


class BoxField(nn.Module):
    """A coordinate network on a box: h(x) = MLP(gamma((x - c) / s)) (softplus, beta 100).

    c = (lo + hi) / 2 is the centre of bounds (2, D) and s = max_a (hi_a - lo_a) / 2, so
    the box maps into [-1, 1]^D; gamma is ``positional_encoding`` with ``freqs``
    frequencies. skip: hidden layers that see the encoded input again (DeepSDF);
    outside: if given, the value of h outside the box (e.g. -20, an empty logit)
    instead of the MLP's extrapolation.

    ``raw``: x (..., D) -> h(x) (...,). Subclasses choose the final non-linearity.
    """

    def __init__(self, bounds: torch.Tensor, hidden: int = 64, layers: int = 3, freqs: int = 4,
                 out_bias: float = 0.0, skip: tuple = (), outside: float | None = None):
        super().__init__()
        check_tensor("bounds", bounds, (2, "D"))
        dim = bounds.shape[1]
        self.freqs, self.outside = freqs, outside
        self.register_buffer("bounds", bounds.float().clone())
        self.register_buffer("centre", bounds.float().mean(0))
        self.register_buffer("scale", (bounds[1] - bounds[0]).float().max() / 2)
        self.mlp = MLP(dim * (2 * freqs + 1), 1, hidden, layers, "softplus", skip=skip, out_bias=out_bias)

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        """The MLP's output before the final non-linearity.  x (..., D) -> (...,)."""
        if x.shape[-1] != self.centre.shape[0]:
            raise ValueError(f"x: expected points (..., {self.centre.shape[0]}), got {tuple(x.shape)}")
        out = self.mlp(positional_encoding((x - self.centre) / self.scale, self.freqs))[..., 0]
        if self.outside is None:
            return out
        inside = ((x >= self.bounds[0]) & (x <= self.bounds[1])).all(-1)
        return torch.where(inside, out, torch.full_like(out, self.outside))


def fit(model: nn.Module, loss_fn: Callable[[int], torch.Tensor], steps: int = 500,
        lr: float = 1e-3, seed: int = 0, desc: str = "training", progress: bool = True,
        params=None, lr_decay: float = 1.0) -> list:
    """Minimise loss_fn(step) with Adam for ``steps`` steps; returns the loss per step.

    loss_fn draws its own batch (from its own Generator, or from torch's global
    generator, which is seeded with ``seed`` inside ``seeded`` here, so the caller's
    random stream is left untouched) and returns a scalar tensor. A progress bar
    (tqdm.auto) shows the running loss; it stays quiet when not interactive.
    lr_decay: the learning rate is multiplied by this factor over the run
    (exponentially).
    """
    opt = torch.optim.Adam(model.parameters() if params is None else params, lr=lr)
    gamma = lr_decay ** (1 / max(steps, 1))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    history = []
    bar = tqdm(range(steps), desc=desc, disable=not progress, leave=False, mininterval=0.5)
    with seeded(seed), flush_denormals():
        _train(bar, opt, sched, loss_fn, history, desc)
    bar.close()
    return history


def _train(bar, opt, sched, loss_fn, history, desc):
    for step in bar:
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(step)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"{desc}: the loss became {loss.item()} at step {step}")
        loss.backward()
        opt.step()
        sched.step()
        history.append(float(loss.detach()))
        if step % 20 == 0:
            bar.set_postfix(loss=f"{history[-1]:.4g}")
