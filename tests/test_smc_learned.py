"""`cnwf@smc`: the SMC sampler through the CNWF's learned forward map
(`posteriors/smc_learned.py`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.checkpoint import build_model
from infotaxis_bench.posteriors import get_posterior
from infotaxis_bench.posteriors.smc_learned import LearnedSMCEngine, adjoints, fit_tau
from infotaxis_bench.sensing import Observations

TINY_NET = {"d_model": 16, "heads": 2, "enc_depth": 1}


@pytest.fixture(scope="module")
def linear_cnwf(tiny_circle):
    """A tiny untrained CNWF without the nonlinear flux: its forward map is exactly linear."""
    torch.manual_seed(0)
    return build_model(
        "cnwf", tiny_circle, {**TINY_NET, "extra": {"n_coarse": 6, "nonlinear": False}}
    )


@pytest.fixture(scope="module")
def readings(tiny_circle):
    rng = np.random.default_rng(3)
    inst = tiny_circle.sample(rng)
    dom = tiny_circle.domain
    x = rng.uniform(dom.points.min(0), dom.points.max(0), (200, 2))
    x = x[dom.contains(x)][:12]
    return inst, Observations(x, inst.sense(x, rng), tiny_circle.sigma)


def test_adjoints_reproduce_the_cnwf_forward_map_at_the_sensors(linear_cnwf, readings):
    """`f . Y[:, i]` is the CNWF's own field `G(f)` (its Newton solve, dropout off) read at
    sensor i, for any source: the adjoint identity H W^T L^-1 W M f = f . (M W^T L^-T W H^T).
    Fails with the transposed solve (L instead of L^T) or without the mass matrix."""
    model = linear_cnwf
    _, obs = readings
    Y, W, L = adjoints(model, obs)
    assert np.abs(L - L.T).max() > 1e-3 * np.abs(L).max()  # the advection makes L non-symmetric
    rng = np.random.default_rng(0)
    f = rng.random((3, model.domain.n))
    with torch.no_grad():
        model.eval()
        ctx = model.context(*model.tensors([obs]))
        f_t = torch.as_tensor(f, dtype=model.mesh.points.dtype)
        u, conv = model.field_from_context(ctx.repeat(3), f_t)
        model.train()
    assert bool(conv.all())
    H = model.domain.interpolation_matrix(obs.x)
    want = (H @ u.double().numpy().T).T  # (3, k)
    got = f @ Y
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6 * np.abs(want).max())


def test_the_table_reads_unit_bumps_through_the_learned_map(linear_cnwf, readings, tiny_circle):
    """The engine's table (lattice product + cubic interpolation) against the learned map of a
    unit bump at off-lattice centres: within the interpolation's error."""
    model = linear_cnwf
    _, obs = readings
    eng = LearnedSMCEngine(tiny_circle, get_posterior("smc").config)
    Y, _, _ = adjoints(model, obs)
    T = eng.responses.fill(Y)
    assert T.shape == (1, len(eng.responses.lattice), len(obs))
    c = eng.model.region.sample((5,), np.random.default_rng(1))
    r = eng.responses.responses(T, np.zeros(5), c)
    g = eng.responses.sources(c[:, None, :], np.ones((5, 1)))  # unit-integral bumps
    want = g @ Y
    scale = np.abs(want).max()
    assert np.abs(r - want).max() < 2e-2 * scale, (np.abs(r - want).max(), scale)


def test_cnwf_at_smc_draws_from_the_scenarios_prior_through_the_learned_map(
    linear_cnwf, readings, tiny_circle
):
    """The draws are sources of the scenario's prior (unit mass), their fields are the learned
    map's, the noise is sqrt(sigma^2 + tau^2) with the tau given, the posterior's `forward`
    is the learned field, and it is deterministic for a seed."""
    model = linear_cnwf
    _, obs = readings
    post = get_posterior("smc", n_particles=64, n_moves=1, tau=0.03)
    ps = post.sample(model, obs, 6, 1, np.random.default_rng(0))
    w = tiny_circle.domain.weights
    np.testing.assert_allclose(ps.source @ w, 1.0, rtol=1e-6)
    state = ps.info["posterior"]
    np.testing.assert_allclose(ps.field[:, 0], state.forward(ps.source), rtol=1e-10)
    assert ps.sigma == pytest.approx(np.hypot(obs.sigma, 0.03))
    assert ps.info["tau"] == pytest.approx(0.03)
    again = get_posterior("smc", n_particles=64, n_moves=1, tau=0.03).sample(
        model, obs, 6, 1, np.random.default_rng(0)
    )
    np.testing.assert_array_equal(ps.source, again.source)


def test_tau_fit_is_the_rms_discrepancy_and_bad_tau_is_refused(linear_cnwf, tiny_circle):
    """`tau="fit"` is positive for an untrained model (its map is wrong) and cached per m; a
    negative or non-numeric tau is refused with what is expected."""
    model = linear_cnwf
    tau = fit_tau(model, tiny_circle, 8)
    assert tau > 0 and fit_tau(model, tiny_circle, 8) == tau
    for bad in (-0.1, "auto", None, True):
        with pytest.raises(UserInputError, match="tau must be"):
            get_posterior("smc", tau=bad)


def test_evaluate_scores_cnwf_at_smc_by_its_posterior_mean(linear_cnwf, tiny_circle, tmp_path):
    """`evaluate` accepts `cnwf@smc` without draws (like `exact@smc`) and scores the posterior
    mean, not the CNWF's own estimate (the two rows differ), with the forward error of the
    learned map (finite, where the plain exact-physics entries use the FEM)."""
    from infotaxis_bench.evaluation import evaluate
    from infotaxis_bench.models.checkpoint import save_checkpoint

    path = tmp_path / "tiny.pt"
    save_checkpoint(path, linear_cnwf, tiny_circle)
    opts = {"n_particles": 32, "n_moves": 1, "tau": 0.02}
    ds = evaluate(
        "circle",
        ("own=cnwf", "mc=cnwf@smc"),
        n_test=2,
        m_values=(8,),
        checkpoints={"own": str(path), "mc": str(path)},
        posterior_configs={"mc": opts},
        h=tiny_circle.domain.mesh.params["h"],
    )
    w = ds["w2_sq"].sel(m=8)
    assert np.all(np.isfinite(w.values))
    assert not np.allclose(w.sel(model="own").values, w.sel(model="mc").values)
    assert np.all(np.isfinite(ds["forward_error"].sel(model="mc").values))


def test_whitened_likelihood_is_the_full_gaussian_with_correlated_discrepancy(
    linear_cnwf, readings
):
    """`discrepancy="correlated"`: the engine scores whitened readings and table columns with
    unit noise; with `whiten`'s constant that is the multivariate normal log-density of the
    readings under `sigma^2 I + tau^2 correlation(x)`, for any source of bumps. Fails with the
    constant left out or the table not whitened."""
    from scipy.stats import multivariate_normal

    from infotaxis_bench.posteriors.smc_config import SMCConfig
    from infotaxis_bench.posteriors.smc_learned import correlation, whiten

    _, obs = readings
    eng = LearnedSMCEngine(linear_cnwf.scenario, SMCConfig(n_particles=16))
    Y, _, _ = adjoints(linear_cnwf, obs)
    table = eng.responses.fill(Y)
    tau, shape = 0.03, (0.3, 0.9)
    tw, dw, shift = whiten(table, obs.d, obs.x, obs.sigma, tau, shape)
    pop = eng.prior_population(2, np.random.default_rng(1))
    R_raw = eng._resp(table, pop.flow, pop.centres)
    R_w = eng._resp(tw, pop.flow, pop.centres)
    beta = pop.beta()
    got = eng._loglik(beta, R_w, dw, 1.0) + shift
    cov = obs.sigma**2 * np.eye(len(obs)) + tau**2 * correlation(obs.x, *shape)
    pred = np.einsum("pk,pki->pi", beta, R_raw)
    want = np.array([multivariate_normal(p, cov).logpdf(obs.d) for p in pred])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_correlated_fit_recovers_a_known_discrepancy():
    """`fit_correlated` on error vectors drawn from a known Gaussian discrepancy (sd 0.05,
    length 0.2 of an extent 1, share 0.95) at random sensors recovers its length on the grid
    and its sd within 15 %; on independent errors it picks no correlation."""
    from infotaxis_bench.posteriors.smc_learned import correlation, fit_correlated

    rng = np.random.default_rng(0)
    xs, es, ws = [], [], []
    for _ in range(40):
        x = rng.uniform(0, 1, (30, 2))
        C = np.linalg.cholesky(0.05**2 * correlation(x, 0.2, 0.95) + 1e-12 * np.eye(30))
        xs.append(x)
        es.append(C @ rng.standard_normal(30))
        ws.append(0.05 * rng.standard_normal(30))
    tau, length, share = fit_correlated(xs, es, 1.0)
    assert length == pytest.approx(0.2) and share >= 0.9
    assert tau == pytest.approx(0.05, rel=0.15)
    tau_w, _, share_w = fit_correlated(xs, ws, 1.0)
    assert share_w <= 0.5 and tau_w == pytest.approx(0.05, rel=0.1)


def test_correlated_discrepancy_option_is_checked_and_is_the_fitted_default():
    """A bad `discrepancy`, or a fixed `tau` with the correlated model (which fits its own),
    is refused with what is expected; by default a fitted tau is correlated, a given one
    independent per reading."""
    with pytest.raises(UserInputError, match="discrepancy must be one of white, correlated"):
        get_posterior("smc", discrepancy="gp")
    with pytest.raises(UserInputError, match='give tau="fit"'):
        get_posterior("smc", discrepancy="correlated", tau=0.1)
    # the default: correlated when tau is fitted, independent when it is given
    from infotaxis_bench.posteriors.smc_config import SMCConfig

    assert SMCConfig().discrepancy_model == "correlated"
    assert SMCConfig(tau=0.1).discrepancy_model == "white"
    assert SMCConfig(discrepancy="white").discrepancy_model == "white"
