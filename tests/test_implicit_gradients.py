"""Gradients through the root (lecture 06): the rootfind pieces on analytic problems, the
implicit gradient against finite differences on skinning fields, and its constant memory."""
import re

import numpy as np
import pytest
import torch

from vatutor import skinning as sk
from vatutor.experiments import lecture06 as E6
from vatutor.rootfind import (ImplicitRoot, broyden, broyden_unrolled, implicit_correction, implicit_gradient,
                              implicit_root, row_jacobian, saved_bytes)

f64 = torch.float64


# ---------------------------------------------------------------- small analytic problems

def _cubic(M=6, seed=0):
    """x^3 + a x - b = 0 with a > 0: one real root per problem (numpy's), a, b (M,), x (M,)."""
    g = torch.Generator().manual_seed(seed)
    a = 0.5 + torch.rand(M, generator=g, dtype=f64)
    b = torch.randn(M, generator=g, dtype=f64)
    x = [min(np.roots([1.0, 0.0, float(ai), -float(bi)]), key=lambda r: abs(r.imag)).real
         for ai, bi in zip(a, b)]
    return a, b, torch.tensor(x, dtype=f64)


def _smooth(x, c, A):
    """A smooth row-wise non-linear system g(x; c, A) = x + 0.3 tanh(A x) + 0.1 x^3 - c, x (M, 3)."""
    return x + 0.3 * torch.tanh(x @ A.T) + 0.1 * x ** 3 - c


def _smooth_params(M=5, seed=1):
    g = torch.Generator().manual_seed(seed)
    c = torch.randn(M, 3, generator=g, dtype=f64)
    A = 0.5 * torch.randn(3, 3, generator=g, dtype=f64)
    return c, A


def _solve_smooth(c, A):
    """The roots of ``_smooth`` (no graph), to 1e-13."""
    c, A = c.detach(), A.detach()
    r = broyden(lambda x, i: _smooth(x, c[i], A), torch.zeros_like(c),
                torch.eye(3, dtype=f64).expand(len(c), 3, 3).clone(), converged_below=1e-13,
                diverged_above=1e3)
    assert r.converged.all()
    return r.x


def test_cubic_roots_are_roots():
    a, b, x = _cubic()
    torch.testing.assert_close(x ** 3 + a * x - b, torch.zeros_like(x), atol=1e-12, rtol=0)


def test_implicit_gradient_of_a_cubic_root_is_the_closed_form():
    a, b, x = _cubic()
    dg_dx = (3 * x ** 2 + a)[:, None, None]                              # (M, 1, 1)
    dg_dsigma = torch.stack([x, -torch.ones_like(x)], -1)[:, None, :]    # (M, 1, 2): dg/da, dg/db
    got = implicit_gradient(dg_dx, dg_dsigma)
    assert got.shape == (len(x), 1, 2)
    torch.testing.assert_close(got[:, 0, 0], -x / (3 * x ** 2 + a))
    torch.testing.assert_close(got[:, 0, 1], 1 / (3 * x ** 2 + a))


def test_implicit_gradient_agrees_with_torch_linalg():
    g = torch.Generator().manual_seed(2)
    A = torch.eye(3, dtype=f64) + 0.3 * torch.randn(10, 3, 3, generator=g, dtype=f64)
    B = torch.randn(10, 3, 4, generator=g, dtype=f64)
    torch.testing.assert_close(implicit_gradient(A, B), -torch.linalg.inv(A) @ B)
    # linear system g = A x - b: x* = A^-1 b, so dx*/db = A^-1 (dg/db = -I)
    minus_eye = -torch.eye(3, dtype=f64).expand(10, 3, 3)
    torch.testing.assert_close(implicit_gradient(A, minus_eye), torch.linalg.inv(A))
    b = torch.randn(10, 3, generator=g, dtype=f64, requires_grad=True)
    x = torch.linalg.solve(A, b)
    torch.testing.assert_close(torch.autograd.grad(x[:, 1].sum(), b)[0], torch.linalg.inv(A)[:, 1])


def test_implicit_correction_is_the_root_with_the_implicit_gradient():
    g = torch.Generator().manual_seed(3)
    M = 7
    x_star = torch.randn(M, 3, generator=g, dtype=f64, requires_grad=True)
    res = torch.randn(M, 3, generator=g, dtype=f64, requires_grad=True)
    J_inv = torch.randn(M, 3, 3, generator=g, dtype=f64, requires_grad=True)
    v = torch.randn(M, 3, generator=g, dtype=f64)
    out = implicit_correction(x_star, res, J_inv)
    assert torch.equal(out, x_star.detach())                            # the bracket is exactly zero
    grads = torch.autograd.grad((out * v).sum(), (x_star, res, J_inv), allow_unused=True)
    assert grads[0] is None and grads[2] is None                        # sg[x*] and sg[J^-1]
    torch.testing.assert_close(grads[1], -(J_inv.transpose(1, 2) @ v[..., None])[..., 0])   # -J^-T v


def test_implicit_root_and_implicit_root_function_on_the_cubic():
    a, b, x = _cubic()
    a, b = a.clone().requires_grad_(True), b.clone().requires_grad_(True)

    def g(x, a, b):
        return x ** 3 + a[:, None] * x - b[:, None]

    expected = (-x / (3 * x ** 2 + a.detach()), 1 / (3 * x ** 2 + a.detach()))
    xr = implicit_root(lambda x: g(x, a, b), x[:, None])
    torch.testing.assert_close(xr[:, 0], x)
    for got, want in zip(torch.autograd.grad(xr.sum(), (a, b)), expected):
        torch.testing.assert_close(got, want)
    xc = ImplicitRoot.apply(g, x[:, None], a, b)
    torch.testing.assert_close(xc[:, 0], x)
    for got, want in zip(torch.autograd.grad(xc.sum(), (a, b)), expected):
        torch.testing.assert_close(got, want)


def test_implicit_root_passes_gradcheck_on_a_nonlinear_system():
    c, A = _smooth_params()
    c.requires_grad_(True), A.requires_grad_(True)

    def root(c, A):
        return implicit_root(lambda x: _smooth(x, c, A), _solve_smooth(c, A))

    torch.testing.assert_close(_smooth(root(c, A), c, A), torch.zeros_like(c), atol=1e-12, rtol=0)
    assert torch.autograd.gradcheck(root, (c, A), eps=1e-6, atol=1e-7, rtol=1e-5)
    # an explicit inverse Jacobian gives the same gradient as the default exact one
    x_star = _solve_smooth(c, A)
    J_inv = torch.linalg.inv(row_jacobian(lambda x: _smooth(x, c, A), x_star))
    v = torch.randn(c.shape, dtype=f64)
    g1 = torch.autograd.grad((root(c, A) * v).sum(), (c, A))
    g2 = torch.autograd.grad((implicit_root(lambda x: _smooth(x, c, A), x_star, J_inv) * v).sum(), (c, A))
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b)


def test_implicit_root_function_passes_gradcheck_and_matches_the_detach_trick():
    c, A = _smooth_params(seed=4)
    c.requires_grad_(True), A.requires_grad_(True)

    def root(c, A):
        return ImplicitRoot.apply(_smooth, _solve_smooth(c, A), c, A)

    assert torch.autograd.gradcheck(root, (c, A), eps=1e-6, atol=1e-7, rtol=1e-5)
    v = torch.randn(c.shape, dtype=f64)
    g1 = torch.autograd.grad((root(c, A) * v).sum(), (c, A))
    g2 = torch.autograd.grad((implicit_root(lambda x: _smooth(x, c, A), _solve_smooth(c, A)) * v).sum(), (c, A))
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b)


def test_unrolled_broyden_reaches_the_root_and_the_implicit_gradient():
    c, A = _smooth_params(seed=5)
    c.requires_grad_(True), A.requires_grad_(True)
    x0, J0 = torch.zeros_like(c), torch.eye(3, dtype=f64).expand(len(c), 3, 3).clone()
    assert torch.equal(broyden_unrolled(lambda x: _smooth(x, c, A), x0, J0, 0), x0)
    xu = broyden_unrolled(lambda x: _smooth(x, c, A), x0, J0, 30)
    x_star = _solve_smooth(c, A)
    torch.testing.assert_close(xu, x_star, atol=1e-10, rtol=0)
    v = torch.randn(c.shape, dtype=f64)
    gu = torch.autograd.grad((xu * v).sum(), (c, A))
    gi = torch.autograd.grad((implicit_root(lambda x: _smooth(x, c, A), x_star) * v).sum(), (c, A))
    for a, b in zip(gu, gi):
        torch.testing.assert_close(a, b, atol=1e-8, rtol=1e-6)


def test_row_jacobian_matches_torch_autograd_functional_jacobian():
    g = torch.Generator().manual_seed(6)
    W = torch.randn(3, 4, generator=g, dtype=f64)

    def fn(x):                                          # row-wise (M, 3) -> (M, 4)
        return torch.tanh(x @ W) * x.sum(-1, keepdim=True) + x[:, :1] ** 2

    x = torch.randn(5, 3, generator=g, dtype=f64)
    full = torch.autograd.functional.jacobian(fn, x)                     # (M, E, M, D)
    with torch.no_grad():                                               # works without a graph too
        got = row_jacobian(fn, x)
    assert got.shape == (5, 4, 3) and not got.requires_grad
    m = torch.arange(5)
    torch.testing.assert_close(got, full[m, :, m])
    assert not x.requires_grad


def test_row_jacobian_keeps_a_graph_to_parameters_when_asked():
    w = torch.tensor([1.0, 2.0, 3.0], dtype=f64, requires_grad=True)
    x = torch.randn(4, 3, dtype=f64)
    fn = lambda x: (w * x ** 2).sum(-1, keepdim=True)           # noqa: E731  J_m = 2 w x_m
    assert not row_jacobian(fn, x).requires_grad
    J = row_jacobian(fn, x, create_graph=True)
    torch.testing.assert_close(J[:, 0], 2 * w.detach() * x)
    torch.testing.assert_close(torch.autograd.grad(J.sum(), w)[0], 2 * x.sum(0))


def test_saved_bytes_counts_what_the_graph_keeps():
    x = torch.randn(100, dtype=f64, requires_grad=True)
    y = torch.randn(100, dtype=f64, requires_grad=True)
    out, n = saved_bytes(lambda: x * y)                 # mul saves both inputs: 2 x 100 x 8 bytes
    torch.testing.assert_close(out, x * y)
    assert out.grad_fn is not None and n == 1600
    assert saved_bytes(lambda: x * x)[1] == 800         # one storage, counted once
    assert saved_bytes(lambda: x.float() * y.float())[1] == 800
    with torch.no_grad():
        assert saved_bytes(lambda: x * y)[1] == 0


def test_saved_bytes_ignores_graphs_dropped_inside_fn():
    x = torch.randn(100, dtype=f64, requires_grad=True)

    def kept():                                         # exp(2x) and sin(exp(2x)) stay in the graph
        a = (2 * x).exp()
        return (a * a.sin()).sum()

    def dropped():                                      # the same graph, used and freed inside fn
        (grad,) = torch.autograd.grad(kept(), x)
        return grad

    out, n = saved_bytes(kept)
    assert n == 1600 + 8                                # a and sin(a), and the 0-d scalar 2 of 2 * x
    out, n = saved_bytes(dropped)
    assert n == 0 and out.grad_fn is None


def _E(name):
    return re.escape(name) + ":"


@pytest.mark.parametrize("call, name", [
    (lambda: implicit_gradient(torch.eye(3, 2, dtype=f64)[None], torch.zeros(1, 3, 2, dtype=f64)), "dg_dx"),
    (lambda: implicit_gradient(torch.eye(3, dtype=f64)[None], torch.zeros(2, 3, 2, dtype=f64)), "dg_dsigma"),
    (lambda: implicit_gradient(torch.eye(3, dtype=f64)[None], torch.zeros(1, 3, 2)), "dg_dsigma"),
    (lambda: implicit_gradient(torch.full((1, 3, 3), float("nan")), torch.zeros(1, 3, 2)), "dg_dx"),
    (lambda: implicit_correction(torch.zeros(3), torch.zeros(3), torch.eye(3)), "x_star"),
    (lambda: implicit_correction(torch.zeros(4, 3), torch.zeros(4, 2), torch.eye(3).expand(4, 3, 3)), "g"),
    (lambda: implicit_correction(torch.zeros(4, 3), torch.zeros(4, 3), torch.eye(3).expand(3, 3, 3)), "J_inv"),
    (lambda: implicit_root(lambda x: x, torch.zeros(3)), "x_star"),
    (lambda: row_jacobian(lambda x: x, torch.zeros(3)), "x"),
    (lambda: row_jacobian(lambda x: x[:2], torch.zeros(4, 3)), "fn(x)"),
    (lambda: broyden_unrolled(lambda x: x, torch.zeros(4, 3), torch.eye(2).expand(4, 2, 2), 2), "J_inv0"),
    (lambda: broyden_unrolled(lambda x: x, torch.zeros(4, 3, 1), torch.eye(3).expand(4, 3, 3), 2), "x0"),
])
def test_bad_input_is_rejected_with_the_argument_named(call, name):
    with pytest.raises(ValueError, match="^" + _E(name)):
        call()


# ---------------------------------------------------------------- skinning fields (the checks)

@pytest.mark.parametrize("field, fast", [("body", True), ("random", False)])
def test_implicit_gradients_match_finite_differences(field, fast):
    r = E6.implicit_gradient_check(field, fast_gradcheck=fast)
    print(field, r)
    assert {"posed", "transforms"} <= set(r["finite_differences"])
    assert any(k.startswith("w.") for k in r["finite_differences"])      # the field's own tensors too
    for group, rel in r["finite_differences"].items():
        assert rel < 1e-4, (group, rel)
    assert r["unrolled"] < 1e-4
    assert r["custom_function"] < 1e-4
    assert r["gradcheck"] is True
    assert r["max_rel_error"] < 1e-4


@pytest.fixture(scope="module")
def unrolling():
    return E6.unrolling_study(steps=(5, 50))


def test_implicit_backward_memory_does_not_grow_with_solver_steps(unrolling):
    five, fifty = unrolling[5], unrolling[50]
    print({k: {m: v for m, v in r.items()} for k, r in unrolling.items()})
    assert five["implicit_bytes"] > 0
    assert abs(fifty["implicit_bytes"] - five["implicit_bytes"]) <= 0.01 * five["implicit_bytes"]
    assert fifty["unrolled_bytes"] > 5 * five["unrolled_bytes"]
    assert five["implicit_bytes"] < five["unrolled_bytes"]


def test_unrolled_gradient_converges_to_the_implicit_one(unrolling):
    # Broyden's J^-1 estimate need not converge to the true inverse, so the unrolled
    # gradient approaches the implicit one more slowly than the residual approaches 0
    assert unrolling[50]["residual"] < 1e-10
    assert unrolling[50]["unrolled_error"] < 1e-3 < unrolling[5]["unrolled_error"]
