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


def _own_fields(model, obs, sources: np.ndarray) -> np.ndarray:
    """The CNWF's own fields `G(f)` `(S, n)` of `sources (S, n)` for the readings `obs`: its
    Newton solve through `field_from_context`, dropout off (the reference the learned
    posterior's linear algebra must reproduce, computed without it)."""
    with torch.no_grad():
        model.eval()
        ctx = model.context(*model.tensors([obs]))
        f_t = torch.as_tensor(sources, dtype=model.mesh.points.dtype)
        u, conv = model.field_from_context(ctx.repeat(len(sources)), f_t)
        model.train()
    assert bool(conv.all())
    return u.double().numpy()


def test_cnwf_at_smc_draws_from_the_scenarios_prior_through_the_learned_map(
    linear_cnwf, readings, tiny_circle
):
    """The draws are sources of the scenario's prior (unit mass), their fields are the learned
    map's (checked against the model's own solve, not against the posterior's `forward`:
    fails with the mass matrix dropped from the map), the noise is sqrt(sigma^2 + tau^2) with
    the tau given, and it is deterministic for a seed."""
    model = linear_cnwf
    _, obs = readings
    post = get_posterior("smc", n_particles=64, n_moves=1, tau=0.03)
    ps = post.sample(model, obs, 6, 1, np.random.default_rng(0))
    w = tiny_circle.domain.weights
    np.testing.assert_allclose(ps.source @ w, 1.0, rtol=1e-6)
    want = _own_fields(model, obs, ps.source)
    scale = np.abs(want).max()
    assert scale > 0
    np.testing.assert_allclose(ps.field[:, 0], want, rtol=1e-4, atol=1e-5 * scale)
    state = ps.info["posterior"]
    np.testing.assert_allclose(state.forward(ps.source), want, rtol=1e-4, atol=1e-5 * scale)
    assert ps.sigma == pytest.approx(np.hypot(obs.sigma, 0.03))
    assert ps.info["tau"] == pytest.approx(0.03)
    again = get_posterior("smc", n_particles=64, n_moves=1, tau=0.03).sample(
        model, obs, 6, 1, np.random.default_rng(0)
    )
    np.testing.assert_array_equal(ps.source, again.source)


def test_tau_fit_is_the_rms_discrepancy_and_bad_tau_is_refused(linear_cnwf, tiny_circle):
    """`tau="fit"` is the root mean square of the learned readings' errors (learned minus
    exact, noise-free) on the validation instances, recomputed here with the model's own
    solve (fails with any other statistic of the errors, e.g. a multiple of the mean |e|),
    cached per m; a negative or non-numeric tau is refused with what is expected."""
    from infotaxis_bench.posteriors.smc_learned import TAU_INSTANCES
    from infotaxis_bench.training.sampler import ObservationSampler
    from infotaxis_bench.validation import sensor_set

    model, m = linear_cnwf, 8
    tau = fit_tau(model, tiny_circle, m)
    sampler = ObservationSampler(tiny_circle.domain, sigma=tiny_circle.sigma)
    rng = np.random.default_rng([1, m, 7])  # the validation instances the fit reads
    errors = []
    for i in range(TAU_INSTANCES):
        inst = tiny_circle.sample(rng)
        obs = sensor_set(sampler, inst.u, m, (1, i, m, 7))
        H = tiny_circle.domain.interpolation_matrix(obs.x)
        learned = H @ _own_fields(model, obs, inst.f[None])[0]
        errors.append(learned - tiny_circle.domain.interpolate(inst.u, obs.x))
    e = np.concatenate(errors)
    assert tau == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-4)
    assert abs(tau - np.mean(np.abs(e))) > 1e-3 * tau  # the RMS, not the mean error
    assert fit_tau(model, tiny_circle, m) == tau
    for bad in (-0.1, "auto", None, True):
        with pytest.raises(UserInputError, match="tau must be"):
            get_posterior("smc", tau=bad)


def test_evaluate_scores_cnwf_at_smc_by_its_posterior_mean(linear_cnwf, tiny_circle, tmp_path):
    """`evaluate` accepts `cnwf@smc` without draws (like `exact@smc`) and scores the posterior
    mean, not the CNWF's own estimate: each instance's W2^2 is recomputed here from the
    posterior drawn with the same seed, and its forward error from the model's own solve of
    the true source (fails with the learned map's fields zeroed or the mean replaced)."""
    from infotaxis_bench.data import generate
    from infotaxis_bench.evaluation import TEST_SEED, W2_SUPPORT_TOL, evaluate
    from infotaxis_bench.metrics import cost_matrix, w2_squared
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.models.checkpoint import save_checkpoint
    from infotaxis_bench.studies.trial import posterior_mean
    from infotaxis_bench.training.sampler import ObservationSampler
    from infotaxis_bench.validation import sensor_set

    path = tmp_path / "tiny.pt"
    save_checkpoint(path, linear_cnwf, tiny_circle)
    opts = {"n_particles": 32, "n_moves": 1, "tau": 0.02}
    h, m = tiny_circle.domain.mesh.params["h"], 8
    ds = evaluate(
        "circle",
        ("own=cnwf", "mc=cnwf@smc"),
        n_test=2,
        m_values=(m,),
        checkpoints={"own": str(path), "mc": str(path)},
        posterior_configs={"mc": opts},
        h=h,
    )
    w = ds["w2_sq"].sel(m=m)
    assert np.all(np.isfinite(w.values))
    assert not np.allclose(w.sel(model="own").values, w.sel(model="mc").values)
    # the same instances, sensors and posterior seeds as evaluate's, scored by hand
    dom = tiny_circle.domain
    model = load_surrogate("cnwf", tiny_circle, checkpoint=str(path))
    test = generate("circle", 2, TEST_SEED, 1, False, h=h)
    F, U = test["f"].values, test["u"].values
    sampler = ObservationSampler(dom, sigma=tiny_circle.sigma)
    M, C = dom.space.M, cost_matrix(dom.points)
    for i in range(2):
        obs = sensor_set(sampler, U[i], m, (TEST_SEED, i, m))
        rng = np.random.default_rng([TEST_SEED, i, m, 2])
        ps = get_posterior("smc", **opts).sample(model, obs, 16, 1, rng)
        f = np.clip(posterior_mean(ps), 0.0, None)
        want = w2_squared(f, F[i], dom.points, dom.weights, C, W2_SUPPORT_TOL)
        assert float(w.sel(model="mc").values[i]) == pytest.approx(want, rel=1e-6)
        e = _own_fields(model, obs, F[i][None])[0] - U[i]
        fwd = np.sqrt(e @ (M @ e) / (U[i] @ (M @ U[i])))
        got = float(ds["forward_error"].sel(model="mc", m=m).values[i])
        assert got == pytest.approx(fwd, rel=1e-3)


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


def test_temper_scales_the_noise_covariance_of_both_discrepancy_models(
    linear_cnwf, readings, tiny_circle
):
    """`temper=4` is the likelihood with the noise covariance four times larger: the same
    draws and evidence as the untempered posterior of readings whose sensor noise and
    discrepancy are both doubled (powers of two: exactly the same arithmetic), with an
    independent and with a correlated discrepancy. Fails if kappa is not applied in either."""
    from infotaxis_bench.posteriors.smc_config import SMCConfig
    from infotaxis_bench.posteriors.smc_learned import update

    _, obs = readings
    wide = Observations(obs.x, obs.d, 2 * obs.sigma)
    opts = {"n_particles": 48, "n_moves": 1, "tau": 0.03}
    hot = get_posterior("smc", temper=4, **opts).sample(
        linear_cnwf, obs, 8, 1, np.random.default_rng(5)
    )
    ref = get_posterior("smc", **{**opts, "tau": 0.06}).sample(
        linear_cnwf, wide, 8, 1, np.random.default_rng(5)
    )
    np.testing.assert_array_equal(hot.source, ref.source)
    np.testing.assert_allclose(hot.info["log_evidence"], ref.info["log_evidence"], rtol=1e-12)
    assert hot.info["temper"] == 4.0 and ref.info["temper"] == 1.0
    cold = get_posterior("smc", **opts).sample(linear_cnwf, obs, 8, 1, np.random.default_rng(5))
    assert not np.allclose(cold.info["log_evidence"], hot.info["log_evidence"])
    # the correlated discrepancy (engine level: its tau and shape given)
    eng = LearnedSMCEngine(tiny_circle, SMCConfig(n_particles=48, n_moves=1))
    shape = (0.3, 0.9)
    a = update(eng, linear_cnwf, obs, 0.03, np.random.default_rng(2), shape, kappa=4.0)
    b = update(eng, linear_cnwf, wide, 0.06, np.random.default_rng(2), shape)
    np.testing.assert_allclose(a.log_evidence, b.log_evidence, rtol=1e-10)
    np.testing.assert_array_equal(a.pops[0].centres, b.pops[0].centres)


def test_temper_is_checked_and_refused_for_the_exact_posterior(tiny_circle):
    """A temper below 1, non-numeric or boolean is refused with what is expected; so is a
    temper other than 1 on the exact-physics posterior, which needs none."""
    from infotaxis_bench.models import load_surrogate

    for bad in (0.5, -1, "auto", True, None, float("nan")):
        with pytest.raises(UserInputError, match="temper must be"):
            get_posterior("smc", temper=bad)
    ex = load_surrogate("exact", tiny_circle)
    post = get_posterior("smc", temper=2.0, n_particles=16)
    with pytest.raises(UserInputError, match="leave temper at 1"):
        post.check(ex)


def test_temper_fit_interpolates_log_kappa_in_log_m(monkeypatch):
    """Between two anchors log kappa is linear in log m; outside them the end anchors hold;
    no readings, no tempering."""
    import infotaxis_bench.posteriors.smc_learned as sl

    monkeypatch.setattr(sl, "TEMPER_ANCHORS", (5, 20, 100))
    fits = {5: 2.0, 20: 8.0, 100: 8.0}
    monkeypatch.setattr(sl, "temper_at", lambda p, mo, sc, m: {"kappa": fits[m]})
    assert sl.fit_temper(None, None, None, 5) == 2.0
    assert sl.fit_temper(None, None, None, 3) == 2.0
    assert sl.fit_temper(None, None, None, 10) == pytest.approx(4.0)
    assert sl.fit_temper(None, None, None, 20) == 8.0
    assert sl.fit_temper(None, None, None, 50) == pytest.approx(8.0)
    assert sl.fit_temper(None, None, None, 400) == 8.0
    post = get_posterior("smc", temper="fit")
    assert sl.temper(post, None, None, 0) == 1.0


def test_temper_bisection_finds_the_smallest_kappa_that_covers():
    """On a known coverage curve (0.5 + 0.1 log2 kappa) the level 0.9 is first reached at
    kappa = 16: the fit returns a kappa within one bisection step above it, covering, with every
    smaller kappa tried short of the level; a curve that already covers gives 1, one that never
    does the bracket's top, flagged."""
    from infotaxis_bench.posteriors.smc_learned import bisect_temper

    curve = lambda t: min(1.0, 0.5 + 0.1 * t)  # noqa: E731
    fit = bisect_temper(curve, 0.9, 8.0, 6)
    assert 16.0 <= fit["kappa"] <= 16.0 * 2 ** (8 / 2**6) and not fit["capped"]
    tried = dict((k, c) for k, c in fit["coverage"])
    assert tried[fit["kappa"]] >= 0.9
    assert all(c < 0.9 for k, c in tried.items() if k < fit["kappa"])
    assert len(tried) == 2 + 6
    assert bisect_temper(lambda t: 0.95, 0.9, 8.0, 6) == {
        "kappa": 1.0, "coverage": [[1.0, 0.95]], "capped": False}  # fmt: skip
    never = bisect_temper(lambda t: 0.5, 0.9, 8.0, 6)
    assert never["kappa"] == 256.0 and never["capped"]


def test_temper_fit_covers_on_its_validation_instances_and_is_cached_on_disk(
    linear_cnwf, readings, tiny_circle, tmp_path, monkeypatch
):
    """The fitted kappa is the smallest tried whose validation coverage reaches the level, in
    settings where the untempered posterior does not cover (tau = 0: the untrained map's
    error is not in the noise) and the bracket's top does, so the bisection runs and its
    check is not skipped (fails with the coverage forced to 0, or kappa left at 1); the fit
    is kept in memory and in a file keyed by the weights, which a fresh process reads instead
    of fitting again, and a damaged file is fitted again rather than trusted. `sample`
    reports the kappa it used."""
    import infotaxis_bench.posteriors.smc_learned as sl
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.models.checkpoint import save_checkpoint

    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    for name, v in {"TEMPER_INSTANCES": 4, "TEMPER_DRAWS": 40, "TEMPER_STEPS": 2,
                    "TEMPER_LOG2_MAX": 10.0, "TEMPER_ANCHORS": (6,), "TAU_INSTANCES": 4}.items():  # fmt: skip
        monkeypatch.setattr(sl, name, v)
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, linear_cnwf, tiny_circle)
    model = load_surrogate("cnwf", tiny_circle, checkpoint=str(path))
    post = get_posterior("smc", temper="fit", n_particles=32, n_moves=1, tau=0.0)
    fit = sl.temper_at(post, model, tiny_circle, 6)
    tried = dict((k, c) for k, c in fit["coverage"])
    assert not fit["capped"] and 1.0 < fit["kappa"] <= 2.0**10 and fit["kappa"] in tried
    assert tried[1.0] < sl.TEMPER_LEVEL and len(tried) >= 3  # kappa 1 fails: it bisected
    assert tried[fit["kappa"]] >= sl.TEMPER_LEVEL
    assert all(c < sl.TEMPER_LEVEL for k, c in tried.items() if k < fit["kappa"])
    files = list((tmp_path / "cache" / "temper").glob("*.json"))
    assert len(files) == 1
    # a fresh process: nothing in memory, the file answers
    sl._TEMPER.clear()
    monkeypatch.setattr(sl, "_fit_temper_at", lambda *a: pytest.fail("fitted again"))
    assert sl.temper_at(post, model, tiny_circle, 6) == fit
    s = post.sample(model, readings[1], 4, 1, np.random.default_rng(0))  # past the anchor
    assert s.info["temper"] == fit["kappa"]
    # an edited file (a kappa changed, its checksum kept) and a damaged one are fitted again
    import json

    blob = json.loads(files[0].read_text())
    blob["fits"]["6"]["kappa"] = 1.0
    files[0].write_text(json.dumps(blob))
    monkeypatch.setattr(sl, "_fit_temper_at", lambda *a: {"kappa": 3.0, "coverage": [],
                                                          "capped": False})  # fmt: skip
    for damage, why in ((None, "does not match its checksum"), ("{not json", "corrupt")):
        sl._TEMPER.clear()
        if damage is not None:
            files[0].write_text(damage)
        with pytest.warns(UserWarning, match=f"temper cache .*{why}"):
            assert sl.temper_at(post, model, tiny_circle, 6)["kappa"] == 3.0
