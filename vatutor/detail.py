"""gDNA's detail network in miniature: L1 regression vs an adversarial patch loss (lecture 07).

gDNA adds fine detail (wrinkles) with a normal network N(x, z_d, f) on top of the coarse shape,
trained with an adversarial loss on rendered normal patches. The miniature works on *height
maps* over the body's UV layout (lecture 08's rasteriser, ``pop.uv_rasterize``): texel i of an
R x R map has its body point x_i (``pop.posmap`` of the template in the star pose), and each scan
has its own random-phase wrinkles h_i (``generative.wrinkle_heights``), so detail is a random
variable, not a function of x.

    h_i = G(gamma(x_i), f_i, z_d) = a tanh(MLP([gamma(x_i), f_i, z_d]))      (DetailGenerator)

- **L1**: min_G E |G(x, f, z_d) - h|: with phases unpredictable from (x, f, z_d), the minimiser is
  the conditional median, about 0: a smooth, nearly constant map.
- **GAN** (non-saturating, ``generative.gan_losses``): a patch discriminator D (a small conv net
  on P x P crops) tells real height patches from generated ones; G learns to produce wrinkles of
  the right frequency, different for each z_d, but not the phase of any particular scan.

Normals of a height map: n = normalize(-dh/du, -dh/dv, 1) with finite differences divided by the
texel spacing s. Shapes: B maps, R resolution, N valid texels, P patch size, F features.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from tqdm.auto import tqdm

from .body import BodyModel, load
from .checks import check_tensor
from .generative import gan_losses, random_wrinkles, wrinkle_heights
from .nn import MLP, positional_encoding
from .pop import posmap, uv_rasterize
from .poses import named_pose

__all__ = ["DetailMaps", "detail_maps", "patch_corners", "crop_patches", "height_normals",
           "high_frequency_energy", "DetailGenerator", "PatchDiscriminator", "train_detail",
           "generate_maps", "patch_texels", "detail_scores"]


class DetailMaps(NamedTuple):
    """Height maps of random-phase wrinkles on the body's UV layout.

    heights (B, R, R) (0 at invalid texels); mask (R, R) bool; points (N, 3) the valid texels'
    body points (template, star pose); spacing: texel size in metres (mean); corners (C, 2) the
    top-left texels of the P x P patches that are fully valid; patch size P."""
    heights: torch.Tensor
    mask: torch.Tensor
    points: torch.Tensor
    spacing: float
    corners: torch.Tensor
    patch: int


def patch_corners(mask: torch.Tensor, patch: int) -> torch.Tensor:
    """Top-left corners (C, 2) (row, column) of every P x P window of mask (R, R) that is all True."""
    full = nn.functional.avg_pool2d(mask.float()[None, None], patch, stride=1)[0, 0] > 0.999
    return full.nonzero()


def crop_patches(maps: torch.Tensor, corners: torch.Tensor, patch: int) -> torch.Tensor:
    """Crops maps (B, R, R) at corners (B, 2) -> patches (B, 1, P, P)."""
    check_tensor("maps", maps, ("B", "R", "R"), floating=False)
    r = corners[:, 0, None] + torch.arange(patch)
    c = corners[:, 1, None] + torch.arange(patch)
    b = torch.arange(len(maps))[:, None, None]
    return maps[b, r[:, :, None], c[:, None, :]][:, None]


def detail_maps(n_maps: int, resolution: int = 96, patch: int = 12, seed: int = 0,
                body: BodyModel | None = None, amplitude: float = 0.004, wavelength: float = 0.08) -> DetailMaps:
    """n_maps wrinkle height maps, each with its own random directions and phases."""
    a = load()
    raster = uv_rasterize(torch.as_tensor(a.uv), torch.as_tensor(a.uv_faces), resolution)
    body = body if body is not None else BodyModel()
    verts = body(None, named_pose("star")).vertices
    pm = posmap(verts, body.faces, raster)[0]                          # (R, R, 3)
    points = pm[raster.mask]
    g = torch.Generator().manual_seed(seed)
    maps = torch.zeros(n_maps, resolution, resolution)
    for b in range(n_maps):
        maps[b][raster.mask] = wrinkle_heights(points, *random_wrinkles(g), amplitude, wavelength)
    # texel spacing: distance between horizontally adjacent valid texels (median)
    both = raster.mask[:, 1:] & raster.mask[:, :-1]
    spacing = float((pm[:, 1:] - pm[:, :-1]).norm(dim=-1)[both].median())
    return DetailMaps(maps, raster.mask, points, spacing, patch_corners(raster.mask, patch), patch)


def height_normals(patches: torch.Tensor, spacing: float) -> torch.Tensor:
    """Normals of height patches (B, 1, P, P): n = normalize(-dh/du, -dh/dv, 1) by central
    differences / (2 spacing) on the interior -> (B, 3, P-2, P-2)."""
    check_tensor("patches", patches, ("B", 1, "P", "P"))
    h = patches[:, 0]
    du = (h[:, 1:-1, 2:] - h[:, 1:-1, :-2]) / (2 * spacing)
    dv = (h[:, 2:, 1:-1] - h[:, :-2, 1:-1]) / (2 * spacing)
    return nn.functional.normalize(torch.stack([-du, -dv, torch.ones_like(du)], 1), dim=1)


def high_frequency_energy(patches: torch.Tensor) -> torch.Tensor:
    """Mean squared discrete Laplacian of height patches (B, 1, P, P), in mm^2 per texel^2:
    E = mean (4 h_ij - h_i+1,j - h_i-1,j - h_i,j+1 - h_i,j-1)^2  (heights in mm)."""
    check_tensor("patches", patches, ("B", 1, "P", "P"))
    h = patches[:, 0] * 1000
    lap = 4 * h[:, 1:-1, 1:-1] - h[:, 2:, 1:-1] - h[:, :-2, 1:-1] - h[:, 1:-1, 2:] - h[:, 1:-1, :-2]
    return (lap ** 2).mean()


# ---------------------------------------------------------------- networks

class DetailGenerator(nn.Module):
    """h = a tanh(MLP([gamma(x), f, z_d])): x (N, 3) texel points, f (N, F) coarse features (or
    none), z_d (B, Z) one detail code per map -> heights (B, N). gamma with 6 frequencies of x / 0.5 m."""

    def __init__(self, code_dim: int = 8, features: int = 0, hidden: int = 64, amplitude: float = 0.004,
                 n_freqs: int = 6, seed: int = 0):
        super().__init__()
        self.n_freqs, self.code_dim, self.amplitude = n_freqs, code_dim, amplitude
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self.net = MLP(3 * (2 * n_freqs + 1) + features + code_dim, 1, hidden, 3, "softplus")

    def forward(self, points: torch.Tensor, codes: torch.Tensor, features: torch.Tensor | None = None):
        """points (N, 3) or (B, N, 3); codes (B, Z); features (N, F) or (B, N, F) -> (B, N)."""
        g = positional_encoding(points / 0.5, self.n_freqs)
        if features is not None:
            g = torch.cat([g, features], -1)
        B, N = codes.shape[0], points.shape[-2]
        g = g.expand(B, -1, -1) if g.ndim == 3 else g[None].expand(B, -1, -1)
        h = torch.cat([g, codes[:, None].expand(-1, N, -1)], -1)
        return 2 * self.amplitude * torch.tanh(self.net(h)[..., 0])


class PatchDiscriminator(nn.Module):
    """D: height patches (B, 1, P, P) in metres -> logits (B,); two 3x3 convolutions (16, 32
    channels, leaky ReLU), global average, linear. Heights are scaled to mm first."""

    def __init__(self, seed: int = 0):
        super().__init__()
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self.net = nn.Sequential(nn.Conv2d(1, 16, 3), nn.LeakyReLU(0.2), nn.Conv2d(16, 32, 3),
                                     nn.LeakyReLU(0.2), nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(32, 1))

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.net(patches * 1000)[:, 0]


def patch_texels(data: DetailMaps, corners: torch.Tensor) -> torch.Tensor:
    """Indices (B, P*P) into data.points of the texels of the patches at corners (B, 2)."""
    R = data.mask.shape[0]
    number = torch.full((R, R), -1, dtype=torch.long)
    number[data.mask] = torch.arange(int(data.mask.sum()))
    return crop_patches(number[None].expand(len(corners), -1, -1), corners, data.patch).reshape(len(corners), -1)


def generate_maps(gen: DetailGenerator, data: DetailMaps, codes: torch.Tensor,
                  features: torch.Tensor | None = None) -> torch.Tensor:
    """Height maps (B, R, R) of detail codes (B, Z) (0 at invalid texels)."""
    R = data.mask.shape[0]
    out = torch.zeros(codes.shape[0], R, R)
    out[:, data.mask] = gen(data.points, codes, features)
    return out


def train_detail(data: DetailMaps, mode: str = "gan", steps: int = 300, batch: int = 8, lr: float = 2e-3,
                 texels_per_map: int = 256, features: torch.Tensor | None = None, seed: int = 0, progress: bool = True,
                 losses=gan_losses) -> DetailGenerator:
    """Train G on the maps with mode "l1" (E |G - h| over valid texels, a random z_d per map) or
    "gan" (alternating D and G steps with the non-saturating losses on P x P patches: G decodes
    only the texels of the patches it is judged on). ``losses(real_logits, fake_logits) -> (L_D, L_G)``
    is ``generative.gan_losses`` unless given (the lecture passes the student's)."""
    if mode not in ("l1", "gan"):
        raise ValueError(f"mode: expected 'l1' or 'gan', got {mode!r}")
    g = torch.Generator().manual_seed(seed)
    F = 0 if features is None else features.shape[-1]
    gen = DetailGenerator(features=F, seed=seed)
    disc = PatchDiscriminator(seed=seed + 1)
    opt_g = torch.optim.Adam(gen.parameters(), lr=lr, betas=(0.5, 0.99))
    opt_d = torch.optim.Adam(disc.parameters(), lr=lr, betas=(0.5, 0.99))
    B, C = len(data.heights), len(data.corners)
    for _ in tqdm(range(steps), desc=f"detail ({mode})", disable=not progress, leave=False, mininterval=0.5):
        idx = torch.randint(0, B, (batch,), generator=g)
        z = torch.randn(batch, gen.code_dim, generator=g)
        if mode == "l1":                                          # a random subset of texels per step
            texels = torch.randint(0, len(data.points), (texels_per_map,), generator=g)
            f = None if features is None else features[texels]
            fake = gen(data.points[texels], z, f)
            loss = (fake - data.heights[idx][:, data.mask][:, texels]).abs().mean()
            opt_g.zero_grad()
            loss.backward()
            opt_g.step()
            continue
        corners = data.corners[torch.randint(0, C, (batch,), generator=g)]
        real_p = crop_patches(data.heights[idx], corners, data.patch)
        texels = patch_texels(data, data.corners[torch.randint(0, C, (batch,), generator=g)])  # (b, P*P)
        f = None if features is None else features[texels]
        fake_p = gen(data.points[texels], z, f).reshape(batch, 1, data.patch, data.patch)
        d_loss, _ = losses(disc(real_p), disc(fake_p.detach()))
        opt_d.zero_grad()
        d_loss.backward()
        opt_d.step()
        _, g_loss = losses(disc(real_p), disc(fake_p))
        opt_g.zero_grad()
        g_loss.backward()
        opt_g.step()
    return gen.eval().requires_grad_(False)


def detail_scores(gen: DetailGenerator, test: DetailMaps, n_codes: int = 4, seed: int = 0,
                  features: torch.Tensor | None = None) -> dict:
    """What the detail buys, on held-out maps (test.heights, their own phases):

    hf: high_frequency_energy of generated patches (the truth's is ``hf_truth``);
    variation: std over n_codes detail codes of the heights, mean over texels (mm) (the truth's,
    over its maps, is ``variation_truth_mm``);
    normal_error: mean angle (degrees) between generated and true normals, on the same patches.
    """
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n_codes, gen.code_dim, generator=g)
    with torch.no_grad():
        maps = generate_maps(gen, test, z, features)
    B = len(test.heights)
    corners = test.corners[torch.randint(0, len(test.corners), (B,), generator=g)]
    truth = crop_patches(test.heights, corners, test.patch)
    pred = crop_patches(maps[torch.arange(B) % n_codes], corners, test.patch)
    cos = (height_normals(truth, test.spacing) * height_normals(pred, test.spacing)).sum(1).clamp(-1, 1)
    return {"hf": float(high_frequency_energy(pred)), "hf_truth": float(high_frequency_energy(truth)),
            "variation_mm": float(maps[:, test.mask].std(0).mean() * 1000),
            "variation_truth_mm": float(test.heights[:, test.mask].std(0).mean() * 1000),
            "normal_error_deg": float(torch.rad2deg(torch.acos(cos)).mean())}
