"""Implicit geometric regularisation: an SDF from an oriented point cloud, without inside labels.

IGR (Gropp et al. 2020) and SIREN (Sitzmann et al. 2020) fit a network f: R^3 -> R to surface
points x_i with normals n_i and to free-space points y_j (no labels) with

    L = w_s mean_i |f(x_i)|                                   (the surface is the zero set)
      + w_n mean_i (1 - <grad f(x_i), n_i> / |grad f(x_i)|)   (normals align with the gradient)
      + w_e (E(X) + E(Y)) / 2,  E = mean | |grad f| - 1 |    (eikonal: f is a distance)
      + w_o mean_j exp(-alpha |f(y_j)|)                       (no spurious zeros off the surface)

The eikonal term |grad f| = 1 is what turns "some function that vanishes on the points" into a
signed distance; the off-surface term (SIREN's, alpha = 100) pushes the zero set away from free
space. Weights follow SIREN's SDF loss, (3e3, 1e2, 5e1, 1e2) / 100. MetaAvatar trains with the
same four terms.

Shapes: N surface points, M free-space points; f maps (..., 3) -> (...).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import torch

from .checks import check_tensor

__all__ = ["IGR_WEIGHTS", "sdf_gradient", "eikonal_loss", "surface_loss", "normal_loss",
           "off_surface_loss", "IGRTerms", "igr_terms", "igr_loss", "off_surface_points"]

# (surface, normal, eikonal, off-surface): SIREN's (3e3, 1e2, 5e1, 1e2) / 100
IGR_WEIGHTS = (30.0, 1.0, 0.5, 1.0)


def sdf_gradient(field: Callable, points: torch.Tensor):
    """f(x) and grad_x f(x), differentiable (create_graph), for a batched field.

    field: (..., N, 3) -> (..., N) or (..., N, 1); points (..., N, 3).
    Returns values (..., N) and gradients (..., N, 3).
    """
    check_tensor("points", points, (..., 3))
    x = points if points.requires_grad else points.detach().requires_grad_(True)
    f = field(x)
    f = f[..., 0] if f.shape == x.shape[:-1] + (1,) else f
    (g,) = torch.autograd.grad(f.sum(), x, create_graph=True)
    return f, g


def eikonal_loss(gradients: torch.Tensor) -> torch.Tensor:
    """mean_N | |g| - 1 | per shape: gradients (..., N, 3) -> (...) (a scalar for (N, 3)).

    |g| = sqrt(g . g); its derivative is g / |g| (0 at g = 0, as torch.linalg.norm gives).
    """
    check_tensor("gradients", gradients, (..., "N", 3))
    return (torch.linalg.norm(gradients, dim=-1) - 1).abs().mean(-1)


def surface_loss(values: torch.Tensor) -> torch.Tensor:
    """mean_i |f(x_i)| on surface points.  values (..., N) -> scalar."""
    return values.abs().mean()


def normal_loss(gradients: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """mean_i (1 - cos(grad f(x_i), n_i)).  gradients, normals (..., N, 3) -> scalar."""
    check_tensor("normals", normals, gradients.shape)
    return (1 - torch.nn.functional.cosine_similarity(gradients, normals, dim=-1)).mean()


def off_surface_loss(values: torch.Tensor, alpha: float = 100.0) -> torch.Tensor:
    """mean_j exp(-alpha |f(y_j)|) on free-space points.  values (..., M) -> scalar."""
    return torch.exp(-alpha * values.abs()).mean()


class IGRTerms(NamedTuple):
    surface: torch.Tensor
    normal: torch.Tensor
    eikonal: torch.Tensor
    off_surface: torch.Tensor


def igr_terms(field: Callable, surface: torch.Tensor, normals: torch.Tensor, free: torch.Tensor,
              eikonal: Callable = eikonal_loss) -> IGRTerms:
    """The four IGR / SIREN terms of ``field`` on surface points (..., N, 3) with normals
    (..., N, 3) and free-space points (..., M, 3); ``eikonal`` maps gradients to the eikonal term
    (the lecture passes the student's)."""
    check_tensor("surface", surface, (..., "N", 3))
    check_tensor("normals", normals, surface.shape)
    check_tensor("free", free, (..., "M", 3))
    f_s, g_s = sdf_gradient(field, surface)
    f_o, g_o = sdf_gradient(field, free)
    return IGRTerms(surface_loss(f_s), normal_loss(g_s, normals),
                    0.5 * (eikonal(g_s).mean() + eikonal(g_o).mean()), off_surface_loss(f_o))


def igr_loss(field: Callable, surface: torch.Tensor, normals: torch.Tensor, free: torch.Tensor,
             weights=IGR_WEIGHTS, eikonal: Callable = eikonal_loss) -> torch.Tensor:
    """L = w_s L_surface + w_n L_normal + w_e L_eikonal + w_o L_off (see the module docstring)."""
    terms = igr_terms(field, surface, normals, free, eikonal)
    return sum(w * t for w, t in zip(weights, terms))


def off_surface_points(n: int, generator: torch.Generator | None = None,
                       dtype=torch.float32) -> torch.Tensor:
    """Free-space samples for the off-surface and eikonal terms: uniform in [-1, 1]^3 (SIREN's
    choice; IGR adds samples near the surface for the eikonal term only).  -> (n, 3)."""
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    return 2 * torch.rand(n, 3, generator=g, dtype=dtype) - 1
