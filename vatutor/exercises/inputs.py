"""Seeded input generators shared by the exercise specs (and by instructors' own specs).

Every generator takes an integer ``seed`` (a fresh ``torch.Generator`` is
made from it, the global RNG is never touched), so a spec's cases are the
same on every machine and in every process (the grader's parent and the
notebook's ``check()`` make identical inputs).

    random_transforms(B, J, seed)  (B, J, 4, 4) rigid bone transforms [R t; 0 1]
    random_weights(*shape, seed)   softmax(s * randn(shape)) over the last axis: skinning weights
    random_tree(J, seed)           (J,) parents with parents[0] = -1 and parents[k] < k
    random_joints(J, seed)         ((J, 3) joint positions, (J,) parents) of a random tree
    candidates(B, N, I, seed)      ((B, N, I) occupancies in [0, 1), (B, N, I) validity mask)
"""
from __future__ import annotations

import torch

from ..body import rodrigues

__all__ = ["seeded", "random_transforms", "random_weights", "random_tree", "random_joints",
           "candidates"]


def seeded(seed: int) -> torch.Generator:
    """A CPU generator seeded with ``seed``."""
    return torch.Generator().manual_seed(int(seed))


def random_transforms(B: int, J: int, seed: int, dtype=torch.float32, angle: float = 1.0,
                      translation: float = 0.3) -> torch.Tensor:
    """(B, J, 4, 4) rigid transforms: R = exp(angle * r), r ~ N(0, I); t ~ N(0, translation^2 I)."""
    g = seeded(seed)
    T = torch.zeros(B, J, 4, 4, dtype=dtype)
    T[..., :3, :3] = rodrigues(angle * torch.randn(B, J, 3, generator=g, dtype=dtype))
    T[..., :3, 3] = translation * torch.randn(B, J, 3, generator=g, dtype=dtype)
    T[..., 3, 3] = 1
    return T


def random_weights(*shape: int, seed: int, sharpness: float = 3.0,
                   dtype=torch.float32) -> torch.Tensor:
    """Skinning weights of ``shape`` (..., N, J): softmax(sharpness * z) over J, z ~ N(0, I).

    Non-negative, rows sum to 1; larger ``sharpness`` gives nearly one-hot rows.
    """
    return torch.softmax(sharpness * torch.randn(*shape, generator=seeded(seed), dtype=dtype), -1)


def _parents(J: int, g: torch.Generator) -> torch.Tensor:
    return torch.tensor([-1] + [int(torch.randint(0, k, (), generator=g)) for k in range(1, J)])


def random_tree(J: int, seed: int) -> torch.Tensor:
    """(J,) int64 parents of a random kinematic tree: parents[0] = -1, parents[k] < k."""
    return _parents(J, seeded(seed))


def random_joints(J: int, seed: int, dtype=torch.float32):
    """((J, 3) joint positions ~ N(0, I), (J,) parents of a random tree), one generator."""
    g = seeded(seed)
    parents = _parents(J, g)
    return torch.randn(J, 3, generator=g, dtype=dtype), parents


def candidates(B: int, N: int, I: int, seed: int, p_valid: float = 0.6):
    """Occupancies of I root candidates per point and which candidates are valid.

    Returns ((B, N, I) float32 occupancies, uniform in [0, 1); (B, N, I) bool,
    each candidate valid with probability ``p_valid``).
    """
    g = seeded(seed)
    occ = torch.rand(B, N, I, generator=g)
    valid = torch.rand(B, N, I, generator=g) < p_valid
    return occ, valid
