"""The CNWF's coarse space at any size, and the training knobs of the Table I comparison: the
complete-graph operators against their dense incidence forms, a coarse space of any n_c solving
the diffusion problem as its Galerkin projection, the projection floor, a source-only baseline
(field_weight = 0) and the plain regression loss, and recipes that carry n_c."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.checkpoint import build_model
from infotaxis_bench.models.learned import SurrogateConfig
from infotaxis_bench.models.newton import (
    edge_div,
    edges,
    graph_laplacian,
    incidence,
    jacobian,
    residual,
)
from infotaxis_bench.sensing import Observations

TINY = {"d_model": 16, "heads": 2, "enc_depth": 1}


def _random_problem(P, B=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    E = P * (P + 1) // 2
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    L = r(B, P, P) + P * torch.eye(P, dtype=torch.float64)
    return (
        r(B, P),
        L,
        torch.tanh(r(B, E)),
        -torch.rand(B, E, generator=g).double(),
        r(B, E),
        r(B).abs(),
        r(B, P),
    )


@pytest.mark.parametrize("P", [1, 5, 40])
def test_the_graph_operators_equal_their_dense_incidence_forms(P):
    """The O(E) gathers and scatters give what delta0 and Avg as dense (E, P+1) matrices give:
    the residual, the analytic Jacobian (also against autograd), the graph Laplacian and
    delta0^T."""
    u, L, alpha, beta, c, gamma, b = _random_problem(P)
    d0, avg = (t.double() for t in incidence(P + 1))
    uf = torch.cat([u, torch.zeros_like(u[:, :1])], 1)
    z = alpha * (uf @ avg.T) + beta * (uf @ d0.T) + c
    dense_r = torch.einsum("bpq,bq->bp", L, u) - gamma[:, None] * (torch.tanh(z) @ d0)[:, :P] - b
    torch.testing.assert_close(
        residual(u, L, alpha, beta, c, gamma, b), dense_r, rtol=1e-12, atol=1e-12
    )
    sech2 = 1 - torch.tanh(z) ** 2
    dz = (alpha * sech2)[..., None] * avg + (beta * sech2)[..., None] * d0
    dense_j = L - gamma[:, None, None] * torch.einsum("ep,beq->bpq", d0, dz)[:, :P, :P]
    J = jacobian(u, L, alpha, beta, c, gamma)
    torch.testing.assert_close(J, dense_j, rtol=1e-12, atol=1e-12)
    auto = torch.autograd.functional.jacobian(
        lambda v: residual(v, L, alpha, beta, c, gamma, b).sum(0), u
    ).permute(1, 0, 2)
    torch.testing.assert_close(J, auto, rtol=1e-10, atol=1e-10)
    i, j = edges(P + 1)
    a = torch.rand_like(alpha)
    torch.testing.assert_close(
        graph_laplacian(a, i, j, P + 1),
        torch.einsum("ep,be,eq->bpq", d0, a, d0),
        rtol=1e-12,
        atol=1e-12,
    )
    torch.testing.assert_close(edge_div(c, i, j, P + 1), c @ d0, rtol=1e-12, atol=1e-12)


def _linear_cnwf(scenario, P):
    """A CNWF of P coarse functions whose learned terms are switched off: no advection
    (stream 0), no learned diffusion, no nonlinear flux. Its coarse solve is then the Galerkin
    problem eta W K W^T u = W M f."""
    torch.manual_seed(0)
    cfg = SurrogateConfig(**TINY, extra={"n_coarse": P, "nonlinear": False, "eta": 0.1})
    model = build_model("cnwf", scenario, cfg).double().eval()
    model.mesh = model.mesh.__class__(scenario.domain, torch.float64)
    with torch.no_grad():
        for p in model.stream_head[-1].parameters():
            p.zero_()
        model.edge_head[-1].bias[0] = -200.0  # softplus(-202) = 0 in double precision
        model.edge_head[-1].weight[0] = 0.0
    return model


@pytest.mark.parametrize("P", [4, 16, 48])
def test_a_coarse_space_of_any_size_solves_diffusion_as_its_galerkin_projection(tiny_circle, P):
    """For any n_c the coarse field is the energy-norm projection of the fine solution onto
    the coarse space (Galerkin orthogonality), so its error is the space's own projection
    error: equal to a least-squares projection computed independently, and no larger than
    that of any other combination of the functions."""
    dom = tiny_circle.domain
    model = _linear_cnwf(tiny_circle, P)
    rng = np.random.default_rng(P)
    obs = [Observations(dom.project_inside(rng.uniform(-0.8, 0.8, (9, 2))), rng.uniform(0, 1, 9))]
    f = np.exp(-((dom.points - [0.2, -0.1]) ** 2).sum(1) / 0.1)  # a smooth source
    with torch.no_grad():
        ctx = model.context(*model.tensors(obs))
        op = model.operator(ctx)
        u_c, conv = model.field_with_operator(op, torch.as_tensor(f)[None])
    assert bool(conv.all())
    K, M = dom.space.K.tocsr(), dom.space.M.tocsr()
    inner = ~np.asarray(dom.boundary)
    u = np.zeros(dom.n)
    from scipy.sparse.linalg import spsolve

    u[inner] = spsolve((0.1 * K)[inner][:, inner].tocsc(), (M @ f)[inner])
    W = op.W[0, :P].numpy()  # (P, n), zero on the boundary
    # the projection in the energy norm: argmin_c ||W^T c - u||_K by a dense least squares
    Kd = K.toarray()
    R = np.linalg.cholesky(Kd[np.ix_(inner, inner)] + 1e-14 * np.eye(inner.sum())).T
    c, *_ = np.linalg.lstsq(R @ W[:, inner].T, R @ u[inner], rcond=None)
    proj = W.T @ c
    got = u_c[0].numpy()
    err = lambda v: float((v - u) @ Kd @ (v - u))  # noqa: E731
    assert err(got) == pytest.approx(err(proj), rel=1e-6)
    np.testing.assert_allclose(got, proj, atol=1e-8 * np.abs(u).max())
    for _ in range(5):  # no other combination does better
        assert err(W.T @ (c + 0.01 * rng.standard_normal(P))) > err(got)


def test_more_coarse_functions_lower_the_projection_floor(tiny_circle):
    """The floor of `benchmarks/coarse_floor.py`: the best non-negative combination of the
    initial basis' functions comes closer to a source as n_c grows, and reproduces a source
    that is itself one of the functions."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "coarse_floor.py"
    spec = importlib.util.spec_from_file_location("coarse_floor", path)
    floor = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(floor)
    dom = tiny_circle.domain
    w = np.asarray(dom.weights)
    f = np.exp(-((dom.points - [0.3, 0.2]) ** 2).sum(1) / 0.02)
    errs = []
    for P in (4, 16, 48):
        W = floor.init_basis(dom, P)
        assert W.shape == (P, dom.n) and np.all(W >= 0)
        np.testing.assert_allclose(W.sum(0)[~np.asarray(dom.boundary)], 1.0, rtol=1e-12)
        fp = floor.projection(W, f, w)
        errs.append(float(((fp - f) ** 2 * w).sum()))
        np.testing.assert_allclose(floor.projection(W, 2.0 * W[3], w), 2.0 * W[3], atol=1e-8)
    assert errs[0] > errs[1] > errs[2]


def _cfg(out, **kw):
    from infotaxis_bench.training import TrainConfig

    base = dict(
        model="transformer", out=str(out), h=0.2, n_train=24, n_val=4, batch=4, lr=3e-3,
        eval_every=2, checkpoint_every=2, workers=1, warmup_steps=1, m_range=(3, 30),
        val_m=(5,), model_config=dict(TINY),
    )  # fmt: skip
    return TrainConfig(**{**base, **kw})


def _grads(tr, parts_fn=None):
    from infotaxis_bench.training.losses import loss_terms

    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(tr.u), size=4)
    x, d, mask = tr.sampler.sample(rng, tr.u[idx])
    t = tr._tensors(x, d, mask, idx, tr.f, tr.u)
    tr.model.eval()  # no dropout: the parts can be recomputed
    tr.model.zero_grad(set_to_none=True)
    kw = {"source_loss": tr.cfg.source_loss}
    parts = loss_terms(tr.model, tr.ot, *t, tr.cfg.teacher, field=tr.cfg.field_weight > 0, **kw)
    tr.objective(parts).mean().backward()
    if tr.cfg.field_weight == 0:  # the step skipped the field: the same source part, field 0
        with torch.no_grad():
            full = loss_terms(tr.model, tr.ot, *t, tr.cfg.teacher, **kw)
        assert float(parts[0].abs().max()) == 0.0 and float(full[0].min()) > 0.0
        torch.testing.assert_close(parts[2], full[2])
    return parts, t


def test_a_source_only_baseline_learns_nothing_from_the_field(tmp_path):
    """field_weight = 0: the field head gets no gradient and the objective is the source term
    alone; with the default 1 it does learn from the field. source_loss = "l2" makes the
    source term the relative M-norm error of the source field."""
    from infotaxis_bench.training import Trainer
    from infotaxis_bench.training.losses import rel_m_error

    for fw, loss in ((0.0, "ot"), (1.0, "ot"), (0.0, "l2")):
        tr = Trainer(
            _cfg(tmp_path / f"{fw}{loss}", field_weight=fw, source_loss=loss), progress=False
        )
        parts, t = _grads(tr)
        head = [p.grad for m in tr.model.field_modules() for p in m.parameters()]
        touched = any(g is not None and bool(g.abs().max() > 0) for g in head)
        assert touched == (fw > 0)
        if loss == "l2":
            assert len(parts) == 6
            with torch.no_grad():
                f_hat = tr.model.source(tr.model.context(*t[:3]))
            torch.testing.assert_close(parts[5], rel_m_error(tr.model.mesh, f_hat, t[3]))
            torch.testing.assert_close(tr.objective(parts), tr.cfg.lambda_ot * parts[5])
    tr.model.train()
    tr.run()  # the l2 run validates on its own source term and selects by it
    assert "val_source" in tr.history[-1] and (tmp_path / "0.0l2" / "best.pt").exists()


def test_source_only_settings_are_checked_and_part_of_a_run(tmp_path):
    from infotaxis_bench.training import Trainer

    for bad in ({"field_weight": -1.0}, {"field_weight": True}, {"source_loss": "l1"}):
        with pytest.raises(UserInputError, match=next(iter(bad))):
            _cfg(tmp_path / "x", **bad).validate()
    a = Trainer(_cfg(tmp_path / "a", max_steps=2, field_weight=0.0), progress=False)
    a.run()
    with pytest.raises(UserInputError, match="field_weight"):  # resuming would mix two runs
        Trainer(_cfg(tmp_path / "a", max_steps=4), progress=False)


def test_a_recipe_carries_n_coarse_into_the_model(tmp_path, monkeypatch):
    from infotaxis_bench.cli import main
    from infotaxis_bench.models.checkpoint import load_checkpoint
    from infotaxis_bench.scenarios import get_scenario

    monkeypatch.chdir(tmp_path)
    (tmp_path / "recipe.toml").write_text(
        '[train]\nmodel = "cnwf"\nh = 0.2\nn_train = 16\nn_val = 4\nbatch = 4\nmax_steps = 2\n'
        'eval_every = 2\nworkers = 1\nval_m = [5]\nm_range = [3, 20]\nout = "run"\n'
        "field_weight = 0.5\n"
        "[train.model_config]\nd_model = 16\nheads = 2\nenc_depth = 1\n"
        "[train.model_config.extra]\nn_coarse = 9\n"
    )
    assert main(["train", "--recipe", "recipe.toml", "--quiet"]) == 0
    model, blob = load_checkpoint(tmp_path / "run" / "best.pt", get_scenario("circle", h=0.2))
    assert model.P == 9 and model.basis_head.centre.shape == (9, 2)
    assert blob["train_config"]["field_weight"] == 0.5


def test_the_scaled_flux_bound_is_scale_free_and_keeps_the_residual_monotone(tiny_circle):
    """flux_bound = "scaled": the per-edge strengths' eigenvalue part does not move when the
    coarse functions are rescaled (the sharp bound's lambda_min does, by orders of magnitude),
    and with the edge head pushed to saturation the Jacobian's symmetric part stays positive
    definite, by the Jacobi-scaled margin, and Newton converges."""
    from infotaxis_bench.models.cnwf import scaled_flux_strength

    torch.manual_seed(0)
    cfg = SurrogateConfig(**TINY, extra={"n_coarse": 6, "flux_bound": "scaled"})
    model = build_model("cnwf", tiny_circle, cfg).double().eval()
    model.mesh = model.mesh.__class__(tiny_circle.domain, torch.float64)
    for p in model.edge_head[-1].parameters():
        p.data.mul_(50.0)
    rng = np.random.default_rng(0)
    dom = tiny_circle.domain
    obs = [
        Observations(dom.project_inside(rng.uniform(-0.8, 0.8, (9, 2))), rng.uniform(0, 1, 9))
        for _ in range(4)
    ]
    with torch.no_grad():
        ctx = model.context(*model.tensors(obs))
        op = model.operator(ctx)
    P = model.P
    i, j = edges(P + 1)
    assert op.gamma.shape == (4, P * (P + 1) // 2) and bool((op.gamma > 0).all())
    sym = (model.eta * op.K_hat + graph_laplacian(op.a_diff, i, j, P + 1))[:, :P, :P]
    s = torch.as_tensor(10.0 ** rng.uniform(-1.5, 1.5, (4, P)))
    rescaled = s[:, :, None] * sym * s[:, None, :]

    def lam_part(m):
        d = torch.diagonal(m, dim1=1, dim2=2)
        dd = torch.cat([d, torch.full_like(d[:, :1], float("inf"))], 1)
        return scaled_flux_strength(m, i, j) / torch.minimum(dd[:, i], dd[:, j])

    torch.testing.assert_close(lam_part(rescaled), lam_part(sym), rtol=1e-9, atol=0)
    lam = lambda m: torch.linalg.eigvalsh(m)[:, 0]  # noqa: E731  (the sharp bound's)
    assert float((lam(rescaled) / lam(sym)).max() / (lam(rescaled) / lam(sym)).min()) > 10.0
    r = torch.diagonal(sym, dim1=1, dim2=2).rsqrt()
    scale = lambda m: m * r[:, :, None] * r[:, None, :]  # noqa: E731
    margin = (1 - model.gamma_frac) * lam(scale(sym))
    g = torch.Generator().manual_seed(0)
    worst = np.inf
    for amp in (0.01, 1.0, 100.0):
        for _ in range(20):
            u = amp * torch.randn(4, P, generator=g, dtype=torch.float64)
            J = scale(jacobian(u, op.L, op.alpha, op.beta, op.c, op.gamma))
            ev = lam(0.5 * (J + J.transpose(1, 2)))
            worst = min(worst, float(((ev - margin) / margin).min()))
    assert worst > -1e-9
    f = torch.as_tensor(np.exp(-((dom.points - [0.2, 0.1]) ** 2).sum(1) / 0.05)).expand(4, -1)
    with torch.no_grad():
        _, conv = model.solve_coarse(op, f)
    assert bool(conv.all())
