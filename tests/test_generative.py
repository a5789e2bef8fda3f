"""gDNA in miniature (vatutor.generative, vatutor.detail): the functional core, against slow references."""
import pytest
import torch

from vatutor import detail, generative as gen


def test_fit_gaussian_is_the_sample_mean_and_covariance():
    codes = torch.randn(50, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    mu, sigma = gen.fit_gaussian(codes, ridge=0.0)
    assert torch.allclose(mu, codes.mean(0))
    assert torch.allclose(sigma, torch.cov(codes.T))


def test_gaussian_codes_reproduce_the_fitted_distribution():
    g = torch.Generator().manual_seed(1)
    codes = torch.randn(30, 4, generator=g) @ torch.randn(4, 4, generator=g) + 2.0
    eps = torch.randn(200_000, 4, generator=g)
    z = gen.gaussian_codes(codes, eps)
    mu, sigma = gen.fit_gaussian(codes)
    assert torch.allclose(z.mean(0), mu, atol=0.05)
    assert torch.allclose(torch.cov(z.T), sigma, atol=0.05 * sigma.abs().max())
    assert torch.allclose(gen.gaussian_codes(codes, torch.zeros(1, 4))[0], mu)


def test_shape_warp_moves_a_vertex_by_its_offset_and_is_identity_without_offsets():
    g = torch.Generator().manual_seed(2)
    v, off = torch.rand(40, 3, generator=g), 0.1 * torch.randn(40, 3, generator=g)
    assert torch.allclose(gen.shape_warp(v[:5].clone(), v, off), v[:5] - off[:5], atol=1e-5)
    p = torch.rand(20, 3, generator=g)
    assert torch.allclose(gen.shape_warp(p, v, torch.zeros_like(v)), p)


def test_shape_warp_matches_a_brute_force_loop():
    g = torch.Generator().manual_seed(3)
    v, off, p = torch.rand(30, 3, generator=g), torch.randn(30, 3, generator=g), torch.rand(7, 3, generator=g)
    out = gen.shape_warp(p, v, off, k=3)
    for i in range(7):
        d = (v - p[i]).norm(dim=-1)
        idx = d.argsort()[:3]
        a = 1 / d[idx]
        assert torch.allclose(out[i], p[i] - (a[:, None] * off[idx]).sum(0) / a.sum(), atol=1e-5)


def test_shape_warp_rejects_bad_input():
    with pytest.raises(ValueError, match="points"):
        gen.shape_warp(torch.zeros(4, 2), torch.zeros(5, 3), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="offsets"):
        gen.shape_warp(torch.zeros(4, 3), torch.zeros(5, 3), torch.zeros(6, 3))
    with pytest.raises(ValueError, match="k"):
        gen.shape_warp(torch.zeros(4, 3), torch.zeros(5, 3), torch.zeros(5, 3), k=6)


def test_gan_losses_values_and_non_saturating_gradient():
    real, fake = torch.tensor([0.0]), torch.tensor([0.0], requires_grad=True)
    d, g = gen.gan_losses(real, fake)
    log2 = torch.log(torch.tensor(2.0))
    assert torch.isclose(d, 2 * log2) and torch.isclose(g, log2)
    fake = torch.tensor([-10.0], requires_grad=True)          # D rejects the fake confidently
    gen.gan_losses(real, fake)[1].backward()
    assert fake.grad.abs().item() > 0.99                      # log(1 - sigmoid) would give ~4.5e-5
    d, g = gen.gan_losses(torch.tensor([1e4]), torch.tensor([-1e4]))
    assert torch.isfinite(d) and torch.isfinite(g)


def test_network_paths_agree_and_capstone_is_an_occupancy():
    net = gen.ConditionalOccupancy(code_dim=3, hidden=16, features=2, seed=0)
    g = torch.Generator().manual_seed(4)
    x, z = torch.rand(10, 3, generator=g), torch.randn(2, 3, generator=g)
    logits, feats = net(x, z)
    assert logits.shape == (2, 10) and feats.shape == (2, 10, 2)
    paired = net.paired(x.repeat(2, 1), z.repeat_interleave(10, 0)).reshape(2, 10)
    assert torch.allclose(paired, logits, atol=1e-6)
    codes = torch.randn(6, 3, generator=g)
    v = torch.rand(20, 3, generator=g)
    occ = gen.generate_occupancy(codes, torch.zeros(1, 3), x, v, torch.zeros_like(v), *net.weights())
    assert torch.allclose(occ[0], torch.sigmoid(net(x, codes.mean(0)[None])[0][0]), atol=1e-5)


def test_wrinkles_are_bounded_and_random_per_seed():
    p = torch.rand(500, 3, generator=torch.Generator().manual_seed(5))
    a = gen.wrinkle_heights(p, *gen.random_wrinkles(torch.Generator().manual_seed(0)))
    b = gen.wrinkle_heights(p, *gen.random_wrinkles(torch.Generator().manual_seed(1)))
    assert a.abs().max() <= 0.004 * 3 ** 0.5 + 1e-6 and not torch.allclose(a, b)


def test_detail_patches_normals_and_energy():
    maps = torch.arange(2 * 6 * 6, dtype=torch.float32).reshape(2, 6, 6)
    patch = detail.crop_patches(maps, torch.tensor([[1, 2], [0, 0]]), 3)
    assert torch.equal(patch[0, 0], maps[0, 1:4, 2:5]) and torch.equal(patch[1, 0], maps[1, :3, :3])
    flat = torch.zeros(1, 1, 5, 5)
    n = detail.height_normals(flat, 0.01)
    assert torch.allclose(n[:, 2], torch.ones(1, 3, 3)) and float(detail.high_frequency_energy(flat)) == 0.0
    ramp = torch.linspace(0, 1, 5).expand(5, 5)[None, None] * 1e-3    # a plane has no Laplacian
    assert float(detail.high_frequency_energy(ramp)) < 1e-8
