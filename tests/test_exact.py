"""Exact-physics reference: prior, forward map, conjugate posterior, mixture weights, sampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.base import SURROGATES, load_surrogate
from infotaxis_bench.models.exact import ExactPhysicsModel, ExactPosterior
from infotaxis_bench.posteriors import POSTERIORS, PosteriorSamples, get_posterior
from infotaxis_bench.sensing import Observations


@pytest.fixture(scope="module")
def model(tiny_circle):
    return ExactPhysicsModel(tiny_circle, n_angles=12)


@pytest.fixture(scope="module")
def interior(tiny_circle):
    dom = tiny_circle.domain
    return dom.points[~dom.boundary]


def test_registered_and_declares_a_forward_model(tiny_circle):
    assert "exact" in SURROGATES and "exact" in POSTERIORS
    m = load_surrogate("exact", tiny_circle, n_angles=4)
    assert isinstance(m, ExactPhysicsModel)
    assert m.name == "exact" and m.has_forward_model
    assert m.mesh_hash == tiny_circle.domain.hash
    assert len(m.hypotheses) == 4


def test_prior_is_a_mass_orthogonal_kl_basis_with_unit_integral_mean(model, tiny_circle):
    dom = tiny_circle.domain
    Phi = model.modes
    assert Phi.shape == (dom.n, 64)
    gram = Phi.T @ (dom.weights[:, None] * Phi)  # = diag(lambda) for m-orthonormal modes
    np.testing.assert_allclose(gram, np.diag(model.eigenvalues), atol=1e-10 * model.eigenvalues[0])
    assert np.all(np.diff(model.eigenvalues) <= 1e-12)
    assert dom.weights @ model.mu0 == pytest.approx(1.0)
    assert np.all(model.mu0 >= 0)
    assert 0.5 < model.explained_variance <= 1.0
    assert model.length_scale == pytest.approx(np.sqrt(2) * tiny_circle.width)


def test_modes_are_the_leading_kl_eigenfunctions_of_the_se_kernel(model, tiny_circle):
    """The documented prior covariance: k(x, y) = s^2 exp(-|x - y|^2 / (2 l^2)), l = sqrt(2) w.
    Its modes phi_k = Phi_k / sqrt(lambda_k) solve the lumped-quadrature eigenproblem
    sum_j k(x_i, x_j) m_j phi(x_j) = lambda phi(x_i), with the 64 largest eigenvalues of
    D K D (D = diag sqrt(m)); orthogonality alone holds for any kernel."""
    dom = tiny_circle.domain
    x, m = dom.points, dom.weights
    ell = np.sqrt(2.0) * tiny_circle.width
    K = model.prior_std**2 * np.exp(-np.sum((x[:, None] - x[None]) ** 2, -1) / (2 * ell**2))
    lam = model.eigenvalues
    phi = model.modes / np.sqrt(lam)
    np.testing.assert_allclose(K @ (m[:, None] * phi), phi * lam, atol=1e-12 * lam[0])
    top = np.linalg.eigvalsh(np.sqrt(m)[:, None] * K * np.sqrt(m)[None])[::-1][:64]
    np.testing.assert_allclose(lam, top, atol=1e-12 * lam[0])


def test_prior_mean_and_variance_are_the_source_priors(model, tiny_circle):
    """mu0 and s^2 match the scenario's source prior (the module's claim: for a mixture of
    1..5 unit-integral bumps of weights a_j / sum a, a ~ U(0.5, 1.5), centres independent over
    the admissible nodes by mass, E f = mu0 and the mass-averaged Var f = s^2 exactly):
    checked against 4000 such sources drawn here."""
    dom, w = tiny_circle.domain, tiny_circle.width
    x, m = dom.points, dom.weights
    admissible = np.flatnonzero(dom.distance_to_boundary(x) >= w)
    p = m[admissible] / m[admissible].sum()
    gen = np.random.default_rng(0)
    N = 4000
    F = np.empty((N, dom.n))
    for s in range(N):
        k = gen.integers(1, 6)
        c = x[gen.choice(admissible, k, p=p)]
        a = gen.uniform(0.5, 1.5, k)
        g = np.exp(-np.sum((x[:, None] - c[None]) ** 2, -1) / (2 * w**2))
        F[s] = (g / (m @ g)) @ (a / a.sum())
    assert np.all(np.abs(F.mean(0) - model.mu0) <= 5 * F.std(0) / np.sqrt(N))
    assert m @ F.var(0) / m.sum() == pytest.approx(model.prior_std**2, rel=0.03)  # 1.004


def test_field_is_the_exact_forward_solve(model, tiny_circle, rng):
    a = rng.standard_normal((3, 64))
    h = np.array([0, 5, 11])
    u = model.field(a, h)
    for i in range(3):
        ref = tiny_circle.solve(model.source(a[i]), model.hypotheses[h[i]])
        np.testing.assert_allclose(u[i], ref, atol=1e-10 * np.abs(ref).max())


@pytest.mark.parametrize("k", [7, 25])  # fewer / more readings than modes (two code paths)
def test_posterior_matches_textbook_gaussian_conditioning(tiny_circle, rng, k):
    """Node-space formulas: m = mu0 + C Hg^T S^-1 (d - Hg mu0), S = Hg C Hg^T + s^2 I,
    Cf = C - C Hg^T S^-1 Hg C, log evidence = log N(d; Hg mu0, S), Hg = H A^-1 M."""
    dom = tiny_circle.domain
    m = ExactPhysicsModel(tiny_circle, n_modes=20, n_angles=3)
    inner = np.flatnonzero(~dom.boundary)
    x = dom.points[rng.choice(inner, k, replace=False)] + 0.01
    d = 0.2 + 0.3 * rng.standard_normal(k)
    s = 0.05
    post = m.posterior(Observations(x, d, s))
    Hm = dom.interpolation_matrix(x).toarray()
    C = m.modes @ m.modes.T
    pred = post.predictive(min_weight=0.0)
    for h, flow in enumerate(m.hypotheses):
        Gf = tiny_circle.solve(np.eye(dom.n), flow).T  # u = Gf f
        Hg = Hm @ Gf
        S = Hg @ C @ Hg.T + s**2 * np.eye(k)
        mf = m.mu0 + C @ Hg.T @ np.linalg.solve(S, d - Hg @ m.mu0)
        Cf = C - C @ Hg.T @ np.linalg.solve(S, Hg @ C)
        mine = m.mu0 + m.modes @ post.means[h]
        np.testing.assert_allclose(mine, mf, atol=1e-10 * np.abs(mf).max())
        np.testing.assert_allclose(
            m.modes @ post.covariances[h] @ m.modes.T, Cf, atol=1e-10 * np.abs(Cf).max()
        )
        le = multivariate_normal(Hg @ m.mu0, S).logpdf(d)
        assert post.log_evidence[h] == pytest.approx(le, abs=1e-9)
        np.testing.assert_allclose(pred.mean[h], Gf @ mf, atol=1e-10)
        np.testing.assert_allclose(pred.var[h], np.diag(Gf @ Cf @ Gf.T), atol=1e-10)
    lw = post.log_evidence - post.log_evidence.max()
    np.testing.assert_allclose(post.weights, np.exp(lw) / np.exp(lw).sum(), rtol=1e-12)


def test_no_observations_gives_the_prior(model):
    post = model.posterior(Observations.empty())
    np.testing.assert_allclose(post.weights, 1 / 12)
    np.testing.assert_allclose(post.means, 0.0)
    eye = np.broadcast_to(np.eye(64), (12, 64, 64))
    np.testing.assert_allclose(post.covariances, eye, atol=1e-12)
    np.testing.assert_allclose(post.mean_source(), model.mu0)


def test_posterior_concentrates_on_the_truth_with_many_precise_readings(tiny_circle, interior):
    """Known flow, source drawn from the prior, all interior nodes read with sigma = 1e-4:
    the posterior mean source is within 1 % (mass-weighted L2) of the truth and the
    posterior spread is tiny against the prior's unit standard deviation in mode space."""
    dom = tiny_circle.domain
    m = ExactPhysicsModel(tiny_circle, n_angles=1)
    rng = np.random.default_rng(0)
    a = rng.standard_normal(64)
    s = 1e-4
    d = dom.interpolate(m.field(a, 0), interior) + s * rng.standard_normal(len(interior))
    post = m.posterior(Observations(interior, d, s))
    f_true, f_hat = m.source(a), post.mean_source()
    err2 = dom.weights @ (f_hat - f_true) ** 2
    rel = np.sqrt(err2 / (dom.weights @ (f_true - m.mu0) ** 2))
    assert rel < 0.01
    assert np.sqrt(np.diag(post.covariances[0])).max() < 0.02


@pytest.mark.parametrize("seed", range(4))
def test_mixture_weights_pick_the_true_angle(model, interior, tiny_circle, seed):
    """Source from the prior under one of 12 angles, all interior nodes read with sigma = 1e-3:
    the evidence puts > 90 % of the weight on the true angle (20 of 20 seeds checked while
    writing this test; four run here)."""
    dom = tiny_circle.domain
    rng = np.random.default_rng(seed)
    h = int(rng.integers(12))
    a = rng.standard_normal(64)
    d = dom.interpolate(model.field(a, h), interior) + 1e-3 * rng.standard_normal(len(interior))
    post = model.posterior(Observations(interior, d, 1e-3))
    assert post.map_hypothesis() == h
    assert post.weights[h] > 0.9


def test_weights_locate_the_flow_of_a_scenario_source(model, tiny_circle, interior):
    """A real (bump) source is outside the Gaussian prior's support, yet with the scenario's
    noise the most likely angle is within one grid step (30 deg) of the truth."""
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(4):
        h = int(rng.integers(12))
        inst = tiny_circle.sample(rng)
        u = tiny_circle.solve(inst.f, model.hypotheses[h])
        d = tiny_circle.domain.interpolate(u, interior) + 0.02 * rng.standard_normal(len(interior))
        hb = model.posterior(Observations(interior, d, 0.02)).map_hypothesis()
        hits += min((hb - h) % 12, (h - hb) % 12) <= 1
    assert hits >= 3


def test_source_estimate_is_the_clipped_posterior_mean(model, interior, rng):
    d = rng.standard_normal(len(interior))
    post = model.posterior(Observations(interior, d, 0.02))
    est = post.source_estimate()
    assert np.all(est >= 0)
    np.testing.assert_allclose(est, np.clip(post.mean_source(), 0, None))


def test_exact_posterior_samples(model, interior, tiny_circle):
    dom = tiny_circle.domain
    obs = Observations(interior[:10], np.linspace(0.0, 0.5, 10), 0.02)
    sampler = get_posterior("gaussian")
    ps = sampler.sample(model, obs, 32, 4, np.random.default_rng(7))
    assert isinstance(ps, PosteriorSamples)
    assert ps.source.shape == (32, dom.n) and ps.field.shape == (32, 4, dom.n)
    assert ps.sigma == 0.02
    # exact physics: the T field draws of a source draw are identical and equal its forward solve
    np.testing.assert_array_equal(ps.field, np.broadcast_to(ps.field[:, :1], ps.field.shape))
    h = ps.info["hypothesis"]
    for s in (0, 17):
        ref = tiny_circle.solve(ps.source[s], model.hypotheses[h[s]])
        np.testing.assert_allclose(ps.field[s, 0], ref, atol=1e-9)
    pred = ps.predictive
    assert pred.mean.shape == pred.var.shape == (len(pred.weights), dom.n)
    assert pred.weights.sum() == pytest.approx(1.0)
    assert np.all(pred.var >= 0)
    again = sampler.sample(model, obs, 32, 4, np.random.default_rng(7))
    np.testing.assert_array_equal(again.field, ps.field)  # deterministic for a seed


def test_sample_moments_match_the_closed_form(model, interior):
    """Many draws: the empirical mean and variance of the field match the predictive mixture."""
    obs = Observations(interior[::3], np.full(len(interior[::3]), 0.3), 0.02)
    ps = get_posterior("gaussian").sample(model, obs, 4000, 1, np.random.default_rng(1))
    pr = ps.predictive
    mean = pr.weights @ pr.mean
    var = pr.weights @ (pr.var + pr.mean**2) - mean**2
    emp = ps.field[:, 0]
    sd = np.sqrt(var)
    assert np.all(np.abs(emp.mean(0) - mean) <= 5 * sd / np.sqrt(4000) + 1e-12)
    np.testing.assert_allclose(emp.var(0), var, rtol=0.15, atol=1e-9 * var.max())
    assert isinstance(ps.info["posterior"], ExactPosterior)


def test_bad_inputs_are_refused(tiny_circle, model):
    with pytest.raises(UserInputError, match="n_modes"):
        ExactPhysicsModel(tiny_circle, n_modes=10**6)
    with pytest.raises(UserInputError, match="length_scale"):
        ExactPhysicsModel(tiny_circle, length_scale=-1.0)
    with pytest.raises(UserInputError, match="outside the domain"):
        model.posterior(Observations([[5.0, 5.0]], [0.1]))
    with pytest.raises(UserInputError, match="needs the exact-physics reference"):
        get_posterior("gaussian").sample(
            object(), Observations.empty(), 4, 1, np.random.default_rng()
        )
    with pytest.raises(UserInputError, match="n_source"):
        get_posterior("gaussian").sample(model, Observations.empty(), 0, 1, np.random.default_rng())
    with pytest.raises(UserInputError, match="known: .*exact"):
        get_posterior("no_such_posterior")
    with pytest.raises(UserInputError, match="unknown option.*'foo'.*posterior 'gaussian'"):
        get_posterior("gaussian", foo=1)


def test_former_name_exact_runs_the_gaussian_reference_with_a_warning(tiny_circle):
    """Study files and stored studies that name posterior 'exact' (the Gaussian reference's
    name until 2026-12-18) run what they ran, and are told of the rename; a surrogate 'exact'
    that names no posterior gets the exact posterior, 'smc'."""
    from infotaxis_bench.studies import Arm

    model = load_surrogate("exact", tiny_circle, n_angles=4)
    x = tiny_circle.domain.points[~tiny_circle.domain.boundary][:6]
    obs = Observations(x, np.full(len(x), 0.1), tiny_circle.sigma)
    with pytest.warns(FutureWarning, match="renamed 'gaussian'"):
        old = get_posterior("exact")
    a = old.sample(model, obs, 8, 1, np.random.default_rng(4))
    b = get_posterior("gaussian").sample(model, obs, 8, 1, np.random.default_rng(4))
    np.testing.assert_array_equal(a.source, b.source)
    np.testing.assert_array_equal(a.field, b.field)
    assert Arm("a").posterior == Arm("a", surrogate="exact").posterior == "smc"
