"""CNWF structure: partition of unity, conservation identity, Newton, IFT gradients, encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from infotaxis_bench.models.checkpoint import build_model
from infotaxis_bench.models.learned import SurrogateConfig
from infotaxis_bench.models.newton import NewtonOptions, incidence, residual, solve
from infotaxis_bench.sensing import Observations


@pytest.fixture(scope="module")
def cnwf64(tiny_circle):
    torch.manual_seed(0)
    cfg = SurrogateConfig(d_model=16, heads=2, enc_depth=1, extra={"n_coarse": 6, "eta": 0.1})
    model = build_model("cnwf", tiny_circle, cfg).double().eval()
    model.mesh = model.mesh.__class__(tiny_circle.domain, torch.float64)
    model.newton_options = NewtonOptions(rtol=1e-12, atol=1e-14)
    return model


def _batch(model, domain, rng, B=3, K=7):
    x = np.stack([domain.project_inside(rng.uniform(-0.8, 0.8, (K, 2))) for _ in range(B)])
    d = rng.uniform(0, 1, (B, K))
    obs = [Observations(x[b], d[b]) for b in range(B)]
    return model.tensors(obs)


def test_partition_of_unity_and_dirichlet(cnwf64, tiny_circle, rng):
    ctx = cnwf64.context(*_batch(cnwf64, tiny_circle.domain, rng))
    W = cnwf64.basis(ctx)
    assert torch.all(W >= 0)
    torch.testing.assert_close(W.sum(1), torch.ones_like(W[:, 0]), atol=1e-12, rtol=0)
    bnd = torch.as_tensor(tiny_circle.domain.boundary)
    assert torch.all(W[:, :-1, bnd] == 0)  # interior functions vanish on Dirichlet nodes
    assert torch.all(W[:, -1, bnd] == 1) and torch.all(W[:, -1, ~bnd] == 0)


def test_conservation_identity_to_round_off(cnwf64, tiny_circle, rng):
    """Flux terms sum to zero over all coarse rows; at the solution the boundary row carries
    exactly the net outflow sum_I (W M f)_I, for random weights and inputs."""
    ctx = cnwf64.context(*_batch(cnwf64, tiny_circle.domain, rng))
    f = cnwf64.source(ctx)
    op = cnwf64.operator(ctx)
    u, conv = cnwf64.solve_coarse(op, f)
    assert conv.all()
    flux = op.flux(u)  # (B, E)
    P = cnwf64.P
    d0, _ = incidence(P + 1)
    div = flux @ d0.to(flux)  # delta0^T F on all P+1 rows
    assert torch.allclose(div.sum(1), torch.zeros(len(u), dtype=u.dtype), atol=1e-13)
    uf = torch.cat([u, torch.zeros_like(u[:, :1])], 1)
    diffusion = torch.einsum("bpq,bq->bp", cnwf64.eta * op.K_hat, uf)
    row = diffusion - div  # eta K u - delta0^T F on every coarse row
    load = torch.einsum("bpn,bn->bp", op.W, cnwf64.mesh.mass_apply(f))
    torch.testing.assert_close(
        row[:, :P], load[:, :P], atol=1e-10, rtol=1e-10
    )  # interior rows solved
    outflow = -row[:, P]
    torch.testing.assert_close(outflow, load[:, :P].sum(1), atol=1e-10, rtol=1e-10)
    # the learned advection is exactly skew on the interior block (divergence-free velocity)
    A = op.A_adv[:, :P, :P]
    torch.testing.assert_close(A, -A.transpose(1, 2), atol=1e-13, rtol=0)


def test_newton_converges_on_random_inputs(cnwf64, tiny_circle):
    for seed in range(3):
        r = np.random.default_rng(seed)
        ctx = cnwf64.context(*_batch(cnwf64, tiny_circle.domain, r, B=4))
        op = cnwf64.operator(ctx)
        assert torch.all(op.gamma > 0)  # the nonlinear flux is active
        f = cnwf64.source(ctx)
        u, conv = cnwf64.solve_coarse(op, f)
        assert conv.all()
        res = residual(u, op.L, op.alpha, op.beta, op.c, op.gamma, cnwf64.load(op, f))
        assert float(res.detach().abs().max()) < 1e-11


def test_ift_backward_gradcheck():
    torch.manual_seed(3)
    B, P = 2, 4
    E = (P + 1) * P // 2
    A = torch.randn(B, P, P, dtype=torch.float64)
    L = A @ A.transpose(1, 2) + P * torch.eye(P, dtype=torch.float64)
    ins = [
        L,
        torch.tanh(torch.randn(B, E, dtype=torch.float64)),
        torch.tanh(torch.randn(B, E, dtype=torch.float64)),
        torch.randn(B, E, dtype=torch.float64),
        torch.full((B,), 0.7, dtype=torch.float64),
        torch.randn(B, P, dtype=torch.float64),
    ]
    ins = [t.requires_grad_() for t in ins]
    opts = NewtonOptions(rtol=1e-13, atol=1e-14)
    assert torch.autograd.gradcheck(lambda *a: solve(*a, opts)[0], ins)


def test_newton_reports_non_convergence():
    """An iteration cap of 0 with a strong nonlinearity must be reported, not hidden."""
    B, P = 1, 3
    E = (P + 1) * P // 2
    L = torch.eye(P, dtype=torch.float64)[None]
    one = torch.ones(B, E, dtype=torch.float64)
    u, conv = solve(
        L,
        one,
        one,
        one * 3,
        torch.full((B,), 5.0, dtype=torch.float64),
        torch.ones(B, P, dtype=torch.float64),
        NewtonOptions(max_iter=0),
    )
    assert not conv.any()


def test_encoder_permutation_and_padding_invariance(cnwf64, tiny_circle, rng):
    x, d, m = _batch(cnwf64, tiny_circle.domain, rng, B=1, K=9)
    perm = torch.randperm(9)
    f1 = cnwf64.source(cnwf64.context(x, d, m))
    f2 = cnwf64.source(cnwf64.context(x[:, perm], d[:, perm], m[:, perm]))
    torch.testing.assert_close(f1, f2, atol=1e-12, rtol=1e-10)
    # padding: extra masked tokens with arbitrary values change nothing
    xp = torch.cat([x, torch.randn(1, 4, 2, dtype=x.dtype)], 1)
    dp = torch.cat([d, torch.randn(1, 4, dtype=d.dtype)], 1)
    mp = torch.cat([m, torch.zeros(1, 4, dtype=torch.bool)], 1)
    f3 = cnwf64.source(cnwf64.context(xp, dp, mp))
    torch.testing.assert_close(f1, f3, atol=1e-12, rtol=1e-10)


def test_source_is_a_density(cnwf64, tiny_circle, rng):
    f = cnwf64.source(cnwf64.context(*_batch(cnwf64, tiny_circle.domain, rng)))
    assert torch.all(f > 0)
    w = torch.as_tensor(tiny_circle.domain.weights)
    torch.testing.assert_close((f * w).sum(1), torch.ones(len(f), dtype=f.dtype))


def test_forward_operator_is_galerkin_with_true_velocity(tiny_circle):
    """With the advection given by the exact stream function of the true flow and no learned
    extras, the CNWF coarse operator is the Galerkin projection of the fine P1 operator."""
    from infotaxis_bench.models.fine import FineMesh

    dom = tiny_circle.domain
    mesh = FineMesh(dom, torch.float64)
    theta = 0.7
    v = np.array([np.cos(theta), np.sin(theta)])
    psi = torch.as_tensor(dom.points @ np.array([-v[1], v[0]]))[None]  # rot grad psi = v
    W = torch.rand(1, 5, dom.n, dtype=torch.float64)
    fine = (dom.space.K / tiny_circle.pe + dom.space.constant_advection(tuple(v))).toarray()
    expect = W[0].numpy() @ fine @ W[0].numpy().T
    got = 0.1 * mesh.stiffness_coarse(W) + mesh.advection_coarse(W, psi)
    np.testing.assert_allclose(got[0].numpy(), expect, atol=1e-12)


def test_batched_advection_matches_per_draw_assembly_and_its_gradient(tiny_circle):
    """The block-diagonal sparse form of W C(v) W^T equals, draw by draw, the assembled fine
    matrix C(v)_ab = sum_c |c|/3 v_c . grad(phi_b) for a varying velocity, and its gradient in
    the stream function and the basis passes gradcheck (training relies on both)."""
    import scipy.sparse

    from infotaxis_bench.models.fine import FineMesh

    dom = tiny_circle.domain
    mesh = FineMesh(dom, torch.float64)
    gen = torch.Generator().manual_seed(5)
    psi = torch.randn(3, dom.n, dtype=torch.float64, generator=gen)
    W = torch.rand(3, 4, dom.n, dtype=torch.float64, generator=gen)
    got = mesh.advection_coarse(W, psi)
    tri = dom.triangles
    area = dom.space.geometry.detJ / 2
    grad = dom.space.grad[:, 0]  # (c, 3, 2)
    for b in range(3):
        v = mesh.cell_velocity(psi[b : b + 1])[0].numpy()  # (c, 2)
        vals = (area[:, None] / 3) * np.einsum("cjk,ck->cj", grad, v)  # (c, 3) per column b
        rows = np.repeat(tri, 3, axis=1).ravel()  # a = tri[c, i] for i, j in 3 x 3
        cols = np.tile(tri, (1, 3)).ravel()
        data = np.tile(vals, (1, 3)).ravel()
        C = scipy.sparse.coo_matrix((data, (rows, cols)), shape=(dom.n, dom.n)).toarray()
        expect = W[b].numpy() @ C @ W[b].numpy().T
        np.testing.assert_allclose(got[b].numpy(), expect, atol=1e-12)
    small_psi = psi[:2].clone().requires_grad_(True)
    small_w = W[:2, :2].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda w, p: mesh.advection_coarse(w, p), (small_w, small_psi), eps=1e-6, atol=1e-6
    )
