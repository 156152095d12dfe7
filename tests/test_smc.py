"""`exact@smc`: the generative model, the tabulated forward map and the tempered SMC sampler.

Tiny meshes; a smooth variant of the tiny circle (bump width 0.3 on the h = 0.2 mesh, so the
bumps are resolved as at the default mesh) for the numerical identities.
"""

from __future__ import annotations

import copy
import re

import numpy as np
import pyro
import pytest
from _jumps import prior_mc_share, stationary_share
from scipy import stats

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models import load_surrogate
from infotaxis_bench.models.generative import (
    AMPLITUDE_SITE,
    CENTRE_SITE,
    COUNT_SITE,
    FIELD_SITE,
    FLOW_SITE,
    OBS_SITE,
    SOURCE_SITE,
    GenerativeModel,
)
from infotaxis_bench.models.responses import ResponseMap
from infotaxis_bench.posteriors import POSTERIORS, get_posterior
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations


@pytest.fixture(scope="module")
def smooth():
    return get_scenario("circle", h=0.2, width=0.3)


@pytest.fixture(scope="module")
def exact(smooth):
    return load_surrogate("exact", smooth, n_angles=4)


def readings(scenario, m, rng, instance=None):
    inst = scenario.sample(rng) if instance is None else instance
    dom = scenario.domain
    x = rng.uniform(dom.points.min(0), dom.points.max(0), (6 * m + 20, 2))
    x = x[dom.contains(x)][:m]
    return inst, Observations(x, inst.sense(x, rng), scenario.sigma)


# ---- the generative model ---------------------------------------------------------------------
def test_prior_of_the_pyro_model_matches_the_scenario_sampler(tiny_circle):
    sc, gm = tiny_circle, GenerativeModel(tiny_circle)
    rng = np.random.default_rng(0)
    ours = {"n": [], "r": [], "theta": [], "peak": [], "x": []}
    theirs = {k: [] for k in ours}
    pyro.set_rng_seed(1)
    for _ in range(300):
        tr = pyro.poutine.trace(gm.model).get_trace()
        c = tr.nodes[CENTRE_SITE]["value"].numpy()
        ours["n"].append(int(tr.nodes[COUNT_SITE]["value"]) + 1)
        ours["r"] += list(np.hypot(*c.T))
        ours["x"] += list(c[:, 0])
        ours["theta"].append(float(tr.nodes[FLOW_SITE]["value"]))
        ours["peak"].append(float(tr.nodes[FIELD_SITE]["value"].max()))
        inst = sc.sample(rng)
        theirs["n"].append(len(inst.amplitudes))
        theirs["r"] += list(np.hypot(*inst.source_xy.T))
        theirs["x"] += list(inst.source_xy[:, 0])
        theirs["theta"].append(inst.flow.params["theta"])
        theirs["peak"].append(float(inst.u.max()))
    counts = np.array([np.bincount(v["n"], minlength=6)[1:] for v in (ours, theirs)])
    assert stats.chi2_contingency(counts).pvalue > 1e-3
    for key in ("r", "x", "theta", "peak"):
        assert stats.ks_2samp(ours[key], theirs[key]).pvalue > 1e-3, key
    # the vectorised particle program draws the same law
    flow, c, a = gm.sample_prior(2, 500, np.random.default_rng(2))
    assert stats.ks_2samp(np.hypot(*c.reshape(-1, 2).T), theirs["r"]).pvalue > 1e-3
    assert stats.kstest(flow / (2 * np.pi), "uniform").pvalue > 1e-3
    lo, hi = sc.amplitude_range
    assert a.min() >= lo and a.max() <= hi


def test_observed_model_scores_readings_with_the_fem_field(tiny_circle):
    """The readings' log-probability in the trace is the Normal of the FEM field of the
    trace's own centres, amplitudes and flow at the sensors, with the scenario's noise,
    computed here by hand."""
    sc, gm = tiny_circle, GenerativeModel(tiny_circle)
    dom = sc.domain
    x = np.array([[0.1, 0.2], [-0.3, 0.0], [0.4, -0.35]])
    d = np.array([0.5, 0.1, -0.2])
    for seed in (0, 1, 2):
        pyro.set_rng_seed(seed)
        tr = pyro.poutine.trace(gm.model).get_trace(x, d)
        tr.compute_log_prob()
        c = tr.nodes[CENTRE_SITE]["value"].numpy()
        a = tr.nodes[AMPLITUDE_SITE]["value"].numpy()
        theta = float(tr.nodes[FLOW_SITE]["value"])
        bumps = np.exp(-np.sum((dom.points[:, None] - c) ** 2, -1) / (2 * sc.width**2)) @ a
        f = bumps / (dom.weights @ bumps)
        np.testing.assert_allclose(tr.nodes[SOURCE_SITE]["value"].numpy(), f, rtol=1e-12)
        u = sc.solve(f, sc.flow(theta))
        np.testing.assert_allclose(tr.nodes[FIELD_SITE]["value"].numpy(), u, atol=1e-12)
        mu = dom.interpolate(u, x)
        hand = np.sum(-0.5 * ((d - mu) / sc.sigma) ** 2 - np.log(sc.sigma * np.sqrt(2 * np.pi)))
        site = tr.nodes[OBS_SITE]
        assert site["is_observed"] and np.array_equal(site["value"].numpy(), d)
        assert float(site["log_prob_sum"]) == pytest.approx(hand, rel=1e-10)
        assert np.ptp(mu) > sc.sigma  # the sensors see different field values


def test_admissible_region_agrees_with_the_scenario_rule(tiny_circle):
    gm = GenerativeModel(tiny_circle)
    pts = np.random.default_rng(3).uniform(-1, 1, (20_000, 2))
    fast, exact = gm.region.contains(pts), gm.region.exact(pts)
    # they may differ only on a sliver along the level set dist = w
    assert np.mean(fast != exact) < 2e-3
    bad = pts[fast != exact]
    if len(bad):
        d = tiny_circle.domain.distance_to_boundary(bad)
        assert np.all(np.abs(d - tiny_circle.width) < tiny_circle.width / 20)


# ---- the forward map --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["circle", "hallway"])
def test_tabulated_readings_match_the_fem_solve_within_the_noise(name):
    sc = get_scenario(name, h={"circle": 0.2, "hallway": 0.35}[name], width=0.3)
    rm = ResponseMap(sc, n_angles=144)
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(6):
        inst, obs = readings(sc, 7, rng)
        T = rm.table(obs.x)
        Z = rm.mass(inst.source_xy)
        beta = inst.amplitudes * Z / np.sum(inst.amplitudes * Z)
        if rm.continuous:
            flow = np.full(len(beta), inst.flow.params["theta"])
        else:
            hyps = sc.flow_hypotheses()
            j = [
                k
                for k, h in enumerate(hyps)
                if np.array_equal(h.params["open_outlets"], inst.flow.params["open_outlets"])
            ][0]
            flow = np.full(len(beta), float(j))
        pred = beta @ rm.responses(T, flow, inst.source_xy)
        worst = max(worst, np.abs(pred - sc.domain.interpolate(inst.u, obs.x)).max())
        # nodal sources and fields of draws are the scenario's
        f = rm.sources(inst.source_xy[None], beta[None])[0]
        np.testing.assert_allclose(f, inst.f, atol=1e-3 * inst.f.max())
    assert worst < 0.1 * sc.sigma


def test_tables_grow_by_columns(smooth):
    rm = ResponseMap(smooth, n_angles=16)
    x = np.array([[0.1, 0.2], [-0.3, 0.0], [0.0, -0.5]])
    np.testing.assert_allclose(
        rm.table(x), np.concatenate([rm.table(x[:1]), rm.table(x[1:])], axis=2), atol=1e-6
    )
    with pytest.raises(UserInputError, match="outside the domain"):
        rm.table(np.array([[3.0, 0.0]]))


# ---- the sampler ------------------------------------------------------------------------------
def test_registered_for_the_exact_surrogate_and_a_learned_forward_map_only(tiny_circle):
    """A surrogate that is neither `exact` nor a CNWF (no coarse operator) is refused, named."""
    assert "smc" in POSTERIORS
    cnwf_like = type("Learned", (), {"name": "cnwf", "has_forward_model": False})()
    with pytest.raises(UserInputError, match="needs the exact-physics surrogate.*got 'cnwf'"):
        get_posterior("smc").sample(cnwf_like, Observations.empty(), 4, 1, np.random.default_rng())
    with pytest.raises(UserInputError, match="n_particles"):
        get_posterior("smc", n_particles=0)
    with pytest.raises(UserInputError, match="unknown option.*'particles'.*known: n_particles"):
        get_posterior("smc", particles=10)


@pytest.mark.parametrize(
    "option, value, bigger",
    [("n_particles", 10**7, 1), ("n_angles", 10**7, 1), ("cache", 10**7, 1), ("spacing", 1e-6, -1)],
)
def test_sizes_beyond_the_memory_limit_are_refused_with_a_limit_that_fits(
    smooth, exact, option, value, bigger, monkeypatch
):
    """Issue 24 item 10: the estimate refuses before anything is allocated (the response map
    is never built), names the option and a bound that is tight: the bound itself passes, one
    step beyond it is refused."""
    import re

    from infotaxis_bench.models import responses
    from infotaxis_bench.posteriors import smc

    smc.check_memory(smooth, smc.SMCConfig())  # the defaults fit
    est = sum(smc.memory_estimate(smooth, smc.SMCConfig()).values())
    assert 2**20 < est < smc.MEMORY_LIMIT
    # the estimate grows with the option as the arrays do: linear in particles and angles
    big = smc.memory_estimate(smooth, smc.SMCConfig(n_particles=1024))["particles"]
    assert big == pytest.approx(2 * smc.memory_estimate(smooth, smc.SMCConfig())["particles"])

    def no_tables(*a, **k):
        raise AssertionError("allocated before refusing")

    monkeypatch.setattr(responses.ResponseMap, "__init__", no_tables)
    post = get_posterior("smc", **{option: value})
    _, obs = readings(smooth, 3, np.random.default_rng(0))
    for call in (
        lambda: post.check(exact),
        lambda: post.sample(exact, obs, 2, 1, np.random.default_rng(0)),
    ):
        with pytest.raises(UserInputError, match=rf"smc: {option} = .* needs about .* GiB") as err:
            call()
    assert "\n" not in str(err.value)
    got = re.search(rf"{option} must be at (most|least) ([0-9.e+-]+)", str(err.value))
    assert got, str(err.value)
    limit = float(got.group(2))
    limit = int(limit) if bigger > 0 else limit
    smc.check_memory(smooth, smc.SMCConfig(**{option: limit}))  # the stated bound fits
    beyond = limit + 1 if bigger > 0 else limit * 0.98
    with pytest.raises(UserInputError, match=option):
        smc.check_memory(smooth, smc.SMCConfig(**{option: beyond}))


def test_one_source_known_flow_matches_brute_force(smooth, exact):
    """n = 1, known flow: the posterior over the centre on a dense lattice is exact."""
    theta = 0.7
    rng = np.random.default_rng(11)
    inst = smooth.sample(rng, n_sources=1)
    inst = smooth.sample(np.random.default_rng(12), n_sources=1)
    flow = smooth.flow(theta)
    u = smooth.solve(inst.f, flow)
    dom = smooth.domain
    x = np.array([[0.2, 0.1], [-0.1, 0.3], [0.3, -0.3], [0.0, 0.0], [-0.4, -0.1], [0.1, 0.5]])
    d = dom.interpolate(u, x) + smooth.sigma * rng.standard_normal(len(x)) * 5
    obs = Observations(x, d, smooth.sigma * 5)
    post = get_posterior("smc", n_particles=2000, counts=(1,), flow=theta)
    s = post.sample(exact, obs, 8, 1, np.random.default_rng(0))
    pop = s.info["posterior"].pops[0]
    eng = post.engine(smooth)
    # brute force on a lattice of step 0.005 over A
    g = np.arange(-1, 1, 0.005)
    C = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    C = C[eng.model.region.contains(C)]
    T = eng.responses.table(x)
    r = eng.responses.responses(T, np.full(len(C), theta), C)
    ll = -0.5 * np.sum(((d - r) / obs.sigma) ** 2, 1) - 0.5 * len(d) * np.log(
        2 * np.pi * obs.sigma**2
    )
    w = np.exp(ll - ll.max())
    w /= w.sum()
    mean = w @ C
    cov = (C - mean).T @ ((C - mean) * w[:, None])
    log_z = (
        np.log(np.sum(np.exp(ll - ll.max()))) + ll.max() + np.log(0.005**2 / eng.model.region.area)
    )
    c = pop.centres[:, 0]
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(c.mean(0) - mean) < 0.15 * sd)
    np.testing.assert_allclose(np.cov(c.T), cov, rtol=0.25, atol=0.05 * sd.max() ** 2)
    assert abs(pop.log_z - log_z) < 0.2
    assert pop.schedule[-1] == 1.0 and s.info["p_n"][0] == 1.0


def test_schedule_ends_at_one_and_weights_stay_finite_with_200_readings(smooth, exact):
    rng = np.random.default_rng(4)
    _, obs = readings(smooth, 200, rng)
    s = get_posterior("smc", n_particles=64, n_moves=1, counts=(1, 2)).sample(exact, obs, 4, 1, rng)
    for pop in s.info["posterior"].pops:
        assert pop.schedule[0] == 0.0 and pop.schedule[-1] == 1.0
        assert np.all(np.diff(pop.schedule) > 0)
        # tempered, not one jump from the prior to 200 readings: several stages (measured 9
        # and 12), each step the largest that keeps the ESS at the target (0.5 N), so the
        # last stage's ESS is at least the target
        assert len(pop.schedule) >= 5, pop.schedule
        assert pop.ess >= 0.5 - 1e-9, pop.ess
        assert np.all(np.isfinite(pop.ll)) and np.isfinite(pop.log_z)
    assert np.all(np.isfinite(s.info["ess"])) and np.isclose(s.info["p_n"].sum(), 1.0)
    assert np.all(np.isfinite(s.source)) and np.all(np.isfinite(s.field))


def test_no_readings_give_prior_draws(smooth, exact):
    """With no readings the tempering is one stage of flat weights, then the MH moves run on
    the prior alone: they must leave it invariant. Centres, amplitudes and flows of the
    particles after the moves, and the drawn counts and flows, against the scenario's own
    sampler (`sample_source_params`, independent of the SMC's prior program)."""
    from infotaxis_bench.scenarios.sources import sample_source_params

    s = get_posterior("smc", n_particles=256).sample(
        exact, Observations.empty(smooth.sigma), 200, 3, np.random.default_rng(0)
    )
    np.testing.assert_allclose(s.info["p_n"], 0.2)
    assert s.source.shape == (200, smooth.domain.n) and s.field.shape == (200, 1, smooth.domain.n)
    np.testing.assert_allclose(s.source @ smooth.domain.weights, 1.0, rtol=1e-9)
    counts = np.bincount(s.info["n"], minlength=6)[1:]
    assert stats.chisquare(counts).pvalue > 1e-3
    pops = s.info["posterior"].pops
    assert all(p.stages == 1 and p.accept[0] > 0 for p in pops)  # the moves did run
    c = np.concatenate([p.centres.reshape(-1, 2) for p in pops])
    a = np.concatenate([p.amp.ravel() for p in pops])
    rng = np.random.default_rng(1)
    args = (smooth.domain, rng, 5, smooth.width, smooth.amplitude_range)
    ref = np.concatenate([sample_source_params(*args, n_sources=5)[0] for _ in range(800)])
    # in A: the scenario's rule (one width from the wall), within the raster's error
    assert smooth.domain.distance_to_boundary(c).min() > smooth.width * (1 - 1e-2)
    for stat in (lambda v: np.hypot(*v.T), lambda v: v[:, 0], lambda v: v[:, 1]):
        assert stats.ks_2samp(stat(c), stat(ref)).pvalue > 1e-3
    lo, hi = smooth.amplitude_range
    assert stats.kstest(a, "uniform", args=(lo, hi - lo)).pvalue > 1e-3
    flows = np.concatenate([p.flow for p in pops])
    assert np.all((flows >= 0) & (flows < 2 * np.pi))
    assert stats.kstest(flows / (2 * np.pi), "uniform").pvalue > 1e-3
    assert stats.kstest(s.info["flow"] / (2 * np.pi), "uniform").pvalue > 1e-3


def test_bad_input_is_refused_and_keeps_no_state(smooth, exact):
    """What reaches `sample` (an `Observations` refuses NaN, a bad sigma or mismatched lengths
    itself: tests/test_sensing.py) is refused there before any work: readings outside the
    domain, something else than an `Observations` (here a look-alike carrying a NaN), bad draw
    counts, a surrogate it does not serve. No history is kept for a refused call, whether its
    readings are known or new."""
    from types import SimpleNamespace

    post = get_posterior("smc", n_particles=32, n_moves=1)
    rng = np.random.default_rng(1)
    _, obs = readings(smooth, 3, rng)
    _, new = readings(smooth, 3, rng)
    post.sample(exact, obs, 2, 1, rng)
    kept = list(post._kept)
    outside = Observations(np.vstack([obs.x, [[5.0, 0.0]]]), np.append(obs.d, 0.1), obs.sigma)
    lookalike = SimpleNamespace(x=new.x, d=np.array([0.1, np.nan, 0.2]), sigma=new.sigma)
    not_exact = type("Learned", (), {"name": "cnwf", "domain": smooth.domain})()
    cases = [
        (exact, outside, 2, 1, "outside the domain"),
        (exact, lookalike, 2, 1, "expected an Observations instance, got SimpleNamespace"),
        (exact, (new.x, new.d), 2, 1, "expected an Observations instance, got tuple"),
        (not_exact, new, 2, 1, "needs the exact-physics surrogate"),
    ]
    for o in (obs, new):
        cases += [
            (exact, o, 0, 1, "n_source must be a positive integer"),
            (exact, o, 2.5, 1, "n_source must be a positive integer"),
            (exact, o, True, 1, "n_source must be a positive integer"),
            (exact, o, 2, 0, "n_field must be a positive integer"),
        ]
    for surrogate, o, S, T, msg in cases:
        with pytest.raises(UserInputError, match=msg):
            post.sample(surrogate, o, S, T, rng)
        assert list(post._kept) == kept, msg


def test_deterministic_for_a_seed_and_a_fresh_posterior_object(smooth, exact):
    _, obs = readings(smooth, 6, np.random.default_rng(2))
    a = get_posterior("smc", n_particles=64, n_moves=2).sample(
        exact, obs, 8, 1, np.random.default_rng(9)
    )
    b = get_posterior("smc", n_particles=64, n_moves=2).sample(
        exact, obs, 8, 1, np.random.default_rng(9)
    )
    np.testing.assert_array_equal(a.source, b.source)
    np.testing.assert_array_equal(a.info["log_evidence"], b.info["log_evidence"])
    # and the seed is what fixes them: another seed gives other draws and another estimate
    c = get_posterior("smc", n_particles=64, n_moves=2).sample(
        exact, obs, 8, 1, np.random.default_rng(10)
    )
    assert not np.allclose(c.source, a.source)
    assert not np.allclose(c.info["log_evidence"], a.info["log_evidence"])


def _summary(s, dom):
    post = s.info["posterior"]
    mean = post.mean_source()
    return mean, post.p_n, (dom.points * (mean * dom.weights)[:, None]).sum(0)


def test_sequential_updates_and_reading_order_give_the_same_posterior(smooth, exact):
    """Within Monte Carlo error: all at once, in two batches (continuing, no restart), from a
    kept history whose readings are interleaved with the new ones (a gossip robot that hears
    older readings), and in reverse order."""
    dom = smooth.domain
    rng = np.random.default_rng(21)
    inst, obs = readings(smooth, 12, rng, smooth.sample(np.random.default_rng(8), n_sources=1))
    kw = dict(n_particles=400, n_moves=3, counts=(1, 2))
    once = _summary(
        get_posterior("smc", **kw).sample(exact, obs, 4, 1, np.random.default_rng(0)), dom
    )
    seq = get_posterior("smc", **kw)
    first = Observations(obs.x[:6], obs.d[:6], obs.sigma)
    seq.sample(exact, first, 4, 1, np.random.default_rng(1))
    s2 = seq.sample(exact, obs, 4, 1, np.random.default_rng(2))
    assert s2.info["restarts"] == 0 and len(seq._kept) == 2
    inter = get_posterior("smc", **kw)
    odd = Observations(obs.x[1::2], obs.d[1::2], obs.sigma)
    inter.sample(exact, odd, 4, 1, np.random.default_rng(4))
    kept, order = inter._base(obs)
    assert len(kept.obs) == 6 and sorted(order) == list(range(12))
    np.testing.assert_array_equal(order[:6], np.arange(1, 12, 2))
    s3 = inter.sample(exact, obs, 4, 1, np.random.default_rng(5))
    assert s3.info["restarts"] == 0 and s3.info["posterior"].m == 12
    rev = Observations(obs.x[::-1], obs.d[::-1], obs.sigma)
    back = _summary(
        get_posterior("smc", **kw).sample(exact, rev, 4, 1, np.random.default_rng(3)), dom
    )
    for other in (_summary(s2, dom), _summary(s3, dom), back):
        assert np.abs(other[1] - once[1]).max() < 0.2  # p(n | D): its MC sd is ~0.07 here
        assert np.linalg.norm(other[2] - once[2]) < 0.03  # centre of mass of the mean source
        assert np.abs(other[0] - once[0]).max() < 0.1 * once[0].max()


def test_kept_histories_share_their_table_and_a_branch_never_overwrites_one(smooth, exact):
    """A chain of updates (a closed loop) appends its sensors' columns to one shared buffer in
    place; an update from an older history, or a second branch from the same one, writes a
    buffer of its own. Every kept history's table stays the fresh table of its own readings."""
    post = get_posterior("smc", n_particles=16, n_moves=1, n_angles=16, cache=8)
    rng = np.random.default_rng(4)
    _, obs = readings(smooth, 9, rng)
    _, other = readings(smooth, 3, rng)

    def take(x, d):
        o = Observations(x, d, obs.sigma)
        post.sample(exact, o, 1, 1, np.random.default_rng(len(x)))
        return post._kept[list(post._kept)[-1]]

    a = take(obs.x[:3], obs.d[:3])
    b = take(obs.x[:6], obs.d[:6])  # continues a: the same buffer, grown in place
    c = take(obs.x, obs.d)  # continues b
    assert b.columns is a.columns and c.columns is a.columns
    # a second branch from b (its buffer is filled past b): a buffer of its own
    br = take(np.vstack([obs.x[:6], other.x]), np.concatenate([obs.d[:6], other.d]))
    assert br.columns is not a.columns
    # and a branch from a, the oldest
    old = take(np.vstack([obs.x[:3], other.x]), np.concatenate([obs.d[:3], other.d]))
    assert old.columns is not a.columns and old.columns is not br.columns
    rm = post.engine(smooth).responses
    for kept in post._kept.values():  # the columns computed so far (they come on demand)
        full, done = rm.table(kept.obs.x), np.minimum(kept.columns.done, len(kept.obs))
        assert done.max() == len(kept.obs)
        for j, a in enumerate(done):
            # the same values (from the buffer or the prefix); float32 products of other
            # shapes round differently (1e-7)
            got = kept.columns.columns(j, a)
            np.testing.assert_allclose(got, full[j, :, :a], rtol=1e-5, atol=1e-7)


def test_columns_on_demand_give_the_complete_tables_draws_draw_for_draw(smooth, exact):
    """`on_demand`: an update computes its new columns only for the flows its sweeps read, and
    refuses a flow proposal by a likelihood bound before its columns exist; the posterior is
    the complete table's, particle for particle, with fewer columns computed."""
    rng = np.random.default_rng(12)
    _, obs = readings(smooth, 30, rng, smooth.sample(np.random.default_rng(5), n_sources=2))
    kw = dict(n_particles=64, n_moves=2, n_angles=36, counts=(1, 2, 3))
    got = {}
    for lazy in (True, False):
        post = get_posterior("smc", on_demand=lazy, **kw)
        for m in (12, 18, 24, 30):  # a closed loop's updates from 12 readings
            o = Observations(obs.x[:m], obs.d[:m], obs.sigma)
            s = post.sample(exact, o, 8, 1, np.random.default_rng(m))
        cols = post._kept[list(post._kept)[-1]].columns
        got[lazy] = (s, cols.computed, cols.done.copy(), cols)
    (a, n_lazy, done, lazy_cols), (b, n_full, _, full_cols) = got[True], got[False]
    np.testing.assert_array_equal(a.source, b.source)
    # the tables' float32 columns round differently when computed for other flow sets, more
    # so with multi-threaded BLAS (measured 3.4e-5 nats with two threads, below 1e-6 with one)
    np.testing.assert_allclose(a.info["log_evidence"], b.info["log_evidence"], atol=1e-3)
    for pa, pb in zip(a.info["posterior"].pops, b.info["posterior"].pops, strict=True):
        np.testing.assert_array_equal(pa.centres, pb.centres)
        np.testing.assert_array_equal(pa.flow, pb.flow)
    assert n_lazy < 0.8 * n_full, (n_lazy, n_full)  # measured 29 % here
    assert done.min() < 30  # some flow was never read after the first call
    # the grown buffer (at 24 readings) carried only the flows its base's update read; the
    # others kept their first 12 columns in the prefix, which the likelihood bound read
    assert 0 < lazy_cols.in_buf.sum() < len(lazy_cols.in_buf) and lazy_cols.p == 12
    assert full_cols.in_buf.all() and lazy_cols.nbytes() < 0.8 * full_cols.nbytes()  # 0.68


def test_flow_bound_reads_the_prefix_for_flows_left_out_of_a_grown_buffer(smooth, exact):
    """The likelihood bound of a flow proposal (`kernels.flow_bound`) on a compact buffer: a
    flow left out when the buffer grew is scored on its first `p` readings from the prefix
    and every later reading at its largest value; a flow in the buffer on its `done`
    readings. Checked against that rule computed from the complete table, at every angle,
    and the bound is never below the full likelihood."""
    rng = np.random.default_rng(12)
    _, obs = readings(smooth, 30, rng, smooth.sample(np.random.default_rng(5), n_sources=2))
    post = get_posterior("smc", n_particles=64, n_moves=2, n_angles=36, counts=(1, 2))
    for m in (12, 18, 24, 30):
        s = post.sample(exact, Observations(obs.x[:m], obs.d[:m], obs.sigma), 1, 1,
                        np.random.default_rng(m))  # fmt: skip
    eng = post.engine(smooth)
    cols = post._kept[list(post._kept)[-1]].columns
    assert not cols.in_buf.all() and cols.p == 12
    pop = s.info["posterior"].pops[1]
    N, m, m0 = len(pop.flow), len(obs), 24
    new = np.random.default_rng(0).uniform(0, 2 * np.pi, N)
    flat, L = eng._flat(cols.view(m))
    prefix = cols.prefix.reshape(cols.prefix.shape[0] * L, cols.prefix.shape[2])
    lo, ln = eng._k.flow_bound(
        flat, L, new, np.ones(N, bool), pop.centres, pop.amp, pop.Z, obs.d, m0, obs.sigma,
        cols.done, cols.in_buf, prefix, *eng._geo,
    )  # fmt: skip
    full = eng.responses.table(obs.x)
    R = eng._resp(full, new, pop.centres)  # (N, n, m)
    pred = np.einsum("pk,pki->pi", pop.beta(), R)
    const = np.log(np.sqrt(2 * np.pi) * obs.sigma)
    each = -0.5 * ((obs.d - pred) / obs.sigma) ** 2 - const
    j, w = eng.responses.flow_stencil(new)
    used = w > 0
    a = np.where(used, cols.done[j], m).min(1)
    a = np.where((used & ~cols.in_buf[j]).any(1), np.minimum(a, cols.p), a)
    assert (a == cols.p).any() and (a == m).any()  # both kinds of flow proposed
    bound = np.where(np.arange(m) < a[:, None], each, -const)
    np.testing.assert_allclose(lo, bound[:, :m0].sum(1), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(ln, bound[:, m0:].sum(1), rtol=1e-4, atol=1e-3)
    assert np.all(lo + ln >= each.sum(1) - 1e-3)


def _centroids(c, b):
    """Centres of mass `(S, 2)` of draws `c (S, K, 2)`, `b (S, K)` (`SMCState.draw`)."""
    return np.einsum("sk,skd->sd", b, c)


def test_jumps_between_counts_keep_the_exact_posterior_of_the_count(smooth, exact):
    """Birth/death jumps (`jumps=True`): p(n | D) against a brute-force reference. Counts 1
    and 2, known flow, 6 readings at 3 sigma: the evidences Z_n = E_prior[L] by plain prior
    Monte Carlo (400,000 draws per count, on the same tables), against the shares of the
    jump sampler's particles (the drawn counts), averaged over 3 seeds, and the stationary
    share of the jump kernel alone. It fails with each count's share left out of `log_z`.
    Not detected here: a birth/death ratio without its proposal term p(c)/q(c), because with
    these weak readings the particles' kernel density is close to the uniform prior
    (`test_smc_jumps.py` checks that term)."""
    theta, counts = 0.7, (1, 2)
    rng = np.random.default_rng(5)
    inst = smooth.sample(rng, n_sources=2)
    u = smooth.solve(inst.f, smooth.flow(theta))
    x = np.array([[0.2, 0.1], [-0.1, 0.3], [0.3, -0.3], [0.0, 0.0], [-0.4, -0.1], [0.1, 0.5]])
    sigma = 3 * smooth.sigma
    d = smooth.domain.interpolate(u, x) + sigma * rng.standard_normal(len(x))
    obs = Observations(x, d, sigma)
    eng = get_posterior("smc", n_particles=64, counts=counts, flow=theta).engine(smooth)
    T = eng.responses.table(x)
    ref = prior_mc_share(eng, T, d, sigma, theta, counts, 400_000, np.random.default_rng(0))
    # p(n = 1 | D); measured 0.027
    assert 0.01 < ref < 0.1  # a case where both counts matter to the second digit
    got, draws = [], []
    for seed in range(3):
        post = get_posterior("smc", n_particles=300, counts=counts, flow=theta, jumps=True)
        s = post.sample(exact, obs, 400, 1, np.random.default_rng(seed))
        pops = s.info["posterior"].pops
        assert sum(len(p.flow) for p in pops) == 600  # particles move, none are lost
        assert all(np.isfinite(p.jumped) for p in pops)
        got.append(s.info["p_n"][0])
        draws.append(np.mean(s.info["n"] == 1))
    # one run's share has a standard deviation of about 0.005 (measured over 6 seeds)
    assert abs(np.mean(got) - ref) < 0.4 * ref, (got, ref)
    assert abs(np.mean(draws) - ref) < 0.5 * ref + 0.01, (draws, ref)
    # the jump kernel alone at phi = 1 (the SMC's weights carry most of the count's mass, so
    # the run above barely depends on the jumps): every particle starts at n = 2, and the
    # birth/death and fixed-count sweeps must carry the reference share to n = 1
    shares, _ = stationary_share(post.engine(smooth), s.info["posterior"].pops, T, d, sigma)
    assert abs(np.mean(shares) - ref) < 0.35 * ref, (np.mean(shares), ref)


@pytest.mark.slow
@pytest.mark.parametrize("jumps", [False, True], ids=["fixed-counts", "jumps"])
def test_simulation_based_calibration(smooth, exact, jumps):
    """Talts et al. 2018: ranks of the true n, flow angle and a centre coordinate among
    posterior draws are uniform over prior replications with a few readings. Uniform ranks
    are also what a sampler that ignores the readings gives, so the posterior must contract
    too: the spread of the sources' centre of mass well below the prior's over the same
    replications, and on informative readings (40, one source) p(true n) far above chance
    (0.2) and the centre found."""
    post = get_posterior("smc", n_particles=128, n_moves=2, cache=1, jumps=jumps)
    L, reps = 9, 80
    ranks = {"n": [], "theta": [], "x": []}
    spread = []
    rng = np.random.default_rng(77)
    ref = np.array([0.3, 0.2])
    for _ in range(reps):
        inst, obs = readings(smooth, 3, rng)
        s = post.sample(exact, obs, L, 1, rng)
        pops = s.info["posterior"]
        n_draws, flow, c, b = pops.draw(L, rng)
        spread.append(_centroids(c, b).var(0, ddof=1).sum())

        # ties (n is discrete) broken at random, as SBC prescribes
        def rank(true, draws):
            less, eq = np.sum(draws < true), np.sum(draws == true)
            return less + rng.integers(0, eq + 1)

        ranks["n"].append(rank(len(inst.amplitudes), n_draws))
        d_theta = np.mod(flow - inst.flow.params["theta"] + np.pi, 2 * np.pi)  # true at pi
        ranks["theta"].append(rank(np.pi, d_theta))
        near = lambda cs: cs[np.argmin(np.sum((cs - ref) ** 2, 1))][0]  # noqa: E731
        xs = np.array([near(c[k][b[k] > 0]) for k in range(L)])
        ranks["x"].append(rank(near(inst.source_xy), xs))
    for key, r in ranks.items():
        counts = np.bincount(np.asarray(r) // 2, minlength=5)[:5]  # ranks 0..9 in 5 bins
        assert stats.chisquare(counts).pvalue > 1e-3, (key, counts)
    gen = np.random.default_rng(78)
    prior = post.sample(exact, Observations.empty(smooth.sigma), 1, 1, gen).info["posterior"]
    prior_spread = _centroids(*prior.draw(4000, gen)[2:]).var(0, ddof=1).sum()
    # measured 0.56 (standard error 0.03) with 3 readings; 1 for the prior itself
    assert np.mean(spread) < 0.75 * prior_spread
    informed = get_posterior("smc", n_particles=256, n_moves=2, cache=1, jumps=jumps)
    p_true = []
    for _ in range(4):
        inst, obs = readings(smooth, 40, gen, smooth.sample(gen, n_sources=1))
        s = informed.sample(exact, obs, L, 1, gen)
        p_true.append(s.info["p_n"][0])
        _, _, c, b = s.info["posterior"].draw(400, gen)
        com = _centroids(c, b)
        assert com.var(0, ddof=1).sum() < 0.05 * prior_spread
        assert np.linalg.norm(com.mean(0) - inst.source_xy[0]) < 0.1
    assert np.mean(p_true) > 0.4, p_true  # twice chance; measured 0.66


# ---- in studies -------------------------------------------------------------------------------
def _smc_study(**changes):
    from infotaxis_bench.studies import Arm, Study

    # a coarse angle grid: each process and worker builds the tables of every angle, and the
    # test is about the executors, not the accuracy
    cfg = {"n_particles": 32, "n_moves": 1, "n_angles": 16}
    arms = [
        Arm("bald", surrogate="exact", posterior="smc", posterior_config=cfg),
        Arm(
            "variance",
            surrogate="exact",
            posterior="smc",
            acquisition="variance",
            posterior_config=cfg,
        ),
        Arm(
            "gossip", surrogate="exact", posterior="smc", controller="gossip", posterior_config=cfg
        ),
        Arm(
            "fantasize",
            surrogate="exact",
            posterior="smc",
            posterior_config=cfg,
            controller_config={"batch": "fantasize"},
        ),
    ]
    base = dict(
        name="smc-tiny",
        arms=arms,
        scenario="circle",
        scenario_kwargs={"h": 0.2},
        n_robots=2,
        n_iterations=2,
        n_trials=2,
        n_source=4,
        n_field=1,
        seed=5,
    )
    base.update(changes)
    return Study(**base)


def test_a_study_on_smc_gives_one_dataset_on_every_executor_and_after_a_kill(tmp_path):
    import xarray as xr

    class Killed(Exception):
        pass

    def kill(trial, result):
        raise Killed

    strip = lambda ds: ds.drop_vars("wall_time")  # noqa: E731
    serial = _smc_study().run(progress=False)
    assert np.all(np.isfinite(serial["w2"].values))
    for executor in ("processes", "dask"):
        other = _smc_study().run(executor=executor, workers=2, progress=False)
        xr.testing.assert_identical(strip(other), strip(serial))
    out = tmp_path / "smc.nc"
    with pytest.raises(Killed):
        _smc_study().run(out=out, progress=False, on_trial=kill)
    _smc_study().run(out=out, progress=False)
    with xr.open_dataset(out) as ds:
        xr.testing.assert_identical(strip(ds.load()), strip(serial))


def test_evaluate_scores_the_smc_posterior_mean_single_draws_and_barycenter():
    """The point estimate is the posterior's exact mean (its weighted particles): the mean of
    100 of its draws scores within 10 % of it (measured 0.3 and 1.5 %), and, W2^2 being convex
    under mixtures, at most the draws' mean W2^2."""
    from infotaxis_bench.evaluation import evaluate

    kw = dict(n_test=2, m_values=(6,), h=0.2, progress=False)
    cfg = {"smc": {"n_particles": 32, "n_moves": 1}}
    models = ("gaussian=exact@gaussian", "smc=exact@smc")
    ds = evaluate("circle", models=models, draws=(100, 1), posterior_configs=cfg, **kw)
    smc = ds.sel(model="smc")
    assert np.all(np.isfinite(smc.w2_sq)) and np.all(np.isfinite(smc.bary_w2_sq))
    np.testing.assert_allclose(smc.post_mean_w2_sq, smc.w2_sq, rtol=0.1)
    assert np.all(smc.post_mean_w2_sq <= smc.post_w2_sq * (1 + 1e-9))
    assert np.all(np.isfinite(ds.sel(model="gaussian").bary_w2_sq))  # every exact@POSTERIOR
    # the point estimate is the posterior's mean, the same without draws
    alone = evaluate("circle", models=("smc=exact@smc",), posterior_configs=cfg, **kw)
    np.testing.assert_allclose(alone.w2_sq.values[0], smc.w2_sq.values)


def test_evaluate_refuses_a_model_posterior_pair_before_any_work(monkeypatch):
    """Every NAME@POSTERIOR entry is checked (`Posterior.check`) before the test set is
    drawn or any model scored, whatever its place in the list, as `run` checks its arms."""
    from infotaxis_bench import evaluation

    def no_work(*args, **kwargs):
        raise AssertionError("the test set was drawn before the pairs were checked")

    monkeypatch.setattr(evaluation, "generate", no_work)
    kw = dict(n_test=1, m_values=(4,), h=0.2, progress=False)
    for models, draws, msg in [
        (("exact", "e=exact@mc_dropout"), (2, 1), "e: posterior needs a learned surrogate"),
        (("exact", "r=exact@refined"), None, "r: posterior needs a learned surrogate"),
        (("exact", "v=exact@variational"), (2, 1), "v: posterior needs a learned surrogate"),
    ]:
        with pytest.raises(UserInputError, match=msg):
            evaluation.evaluate("circle", models, draws=draws, **kw)
    with pytest.raises(AssertionError, match="test set was drawn"):  # a served pair goes on
        evaluation.evaluate("circle", ("exact", "s=exact@smc"), draws=(2, 1), **kw)


def test_evaluate_from_a_first_instance_extends_an_earlier_run_exactly():
    """`first = K` scores instances K.. of the full test set, draw for draw, so 100-instance
    tables can be completed from a 50-instance run."""
    import xarray as xr

    from infotaxis_bench.errors import UserInputError
    from infotaxis_bench.evaluation import evaluate

    kw = dict(m_values=(4,), h=0.2, progress=False, draws=(4, 1), n_heldout=5)
    kw["posterior_configs"] = {"smc": {"n_particles": 16, "n_moves": 1}}
    models = ("gaussian=exact@gaussian", "smc=exact@smc")
    full = evaluate("circle", models, n_test=27, **kw)
    head = evaluate("circle", models, n_test=25, **kw)
    tail = evaluate("circle", models, n_test=27, first=25, **kw)
    assert list(tail["test"].values) == [25, 26]
    both = xr.concat([head, tail], dim="test")
    for v in ("w2_sq", "field_error", "post_w2_sq", "bary_w2_sq", "n_sources"):
        np.testing.assert_array_equal(both[v].values, full[v].values)
    with pytest.raises(UserInputError, match="multiple of 25"):
        evaluate("circle", models, n_test=27, first=3, **kw)


def test_a_scenario_can_narrow_the_count_prior_and_the_admissible_region():
    """`min_sources` and `admissible_region` on a scenario are the SMC's prior too."""
    from infotaxis_bench.models.generative import AdmissibleRegion, GenerativeModel
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.scenarios import get_scenario

    class Half(AdmissibleRegion):  # only the right half of the disk
        def contains(self, c):
            c = np.asarray(c, dtype=float).reshape(-1, 2)
            return super().contains(c) & (c[:, 0] > 0.2)

    sc = get_scenario("circle", h=0.2, max_sources=3)
    sc.min_sources = 2
    sc.admissible_region = Half(sc.domain, sc.width)
    gm = GenerativeModel(sc)
    _, c, _ = gm.sample_prior(2, 200, np.random.default_rng(0))
    assert np.all(c[..., 0] > 0.2)
    post = get_posterior("smc", n_particles=16, n_moves=1)
    assert post.engine(sc).counts == (2, 3)
    _, obs = readings(sc, 4, np.random.default_rng(1), sc.sample(np.random.default_rng(2), 2))
    s = post.sample(load_surrogate("exact", sc, n_angles=4), obs, 8, 1, np.random.default_rng(1))
    assert s.info["p_n"][0] == 0 and np.isclose(s.info["p_n"][1:].sum(), 1)
    # the model's own count prior skips n = 1
    pyro.set_rng_seed(3)
    counts = {
        int(pyro.poutine.trace(gm.model).get_trace().nodes[COUNT_SITE]["value"]) + 1
        for _ in range(40)
    }
    assert counts == {2, 3}


def test_negligible_counts_are_frozen_in_updates_and_the_posterior_is_unchanged(smooth, exact):
    """`freeze`: after informative readings of one source, the counts of negligible mass are
    reweighted without sweeps in the next update (flagged `frozen`); their evidence still takes
    the new readings' increment, and the posterior (p(n | D), the mean source) agrees with every
    count swept, within Monte Carlo error."""
    from infotaxis_bench.posteriors.smc import _rebuild_thawed

    rng = np.random.default_rng(31)
    one = smooth.sample(np.random.default_rng(3), n_sources=1)
    inst, obs = readings(smooth, 24, rng, one)
    head = Observations(obs.x[:20], obs.d[:20], obs.sigma)
    kw = dict(n_particles=200, n_moves=2, counts=(1, 2, 3), n_angles=16)
    out = {}
    # a threshold above the default, so that this small case has a count below it
    for name, cut in (("on", 1e-3), ("off", 0.0)):
        post = get_posterior("smc", freeze=cut, **kw)
        s0 = post.sample(exact, head, 4, 1, np.random.default_rng(0))
        s1 = post.sample(exact, obs, 4, 1, np.random.default_rng(1))
        out[name] = (s0, s1)
    s0, s1 = out["on"]
    negligible = s0.info["p_n"][:3] < 1e-3
    assert negligible.any(), s0.info["p_n"]  # the case this test is about
    np.testing.assert_array_equal(s1.info["frozen"], negligible)
    assert not out["off"][1].info["frozen"].any()
    # the frozen counts' evidence moved by the new readings, to about the swept value
    lz0, lz1, lz_off = (s.info["log_evidence"][:3] for s in (s0, s1, out["off"][1]))
    assert np.all(lz1[negligible] != lz0[negligible])
    assert np.all(np.abs(lz1 - lz_off)[negligible] < 3.0), (lz1, lz_off)
    a, b = (_summary(out[k][1], smooth.domain) for k in ("on", "off"))
    assert np.abs(a[1] - b[1]).max() < 0.05
    assert np.linalg.norm(a[2] - b[2]) < 0.03
    # a frozen count that has mass again is rebuilt from the prior, with moves
    state = s1.info["posterior"]
    pops = [copy.deepcopy(p) for p in state.pops]
    q = int(np.flatnonzero(negligible)[0])
    pops[q].log_z = max(p.log_z for p in pops)  # as if the readings now favoured it
    eng = state.engine
    T = eng.responses.table(obs.x)
    assert _rebuild_thawed(eng, pops, T, obs, np.random.default_rng(2)) == 1
    assert not pops[q].frozen and pops[q].stages > 1
    assert abs(pops[q].log_z - lz_off[q]) < 3.0  # its own evidence, not the one set by hand


def _brute_force_one_source(smooth, eng, x, d, sigma, theta):
    """The exact posterior of one source's centre under a known flow on a lattice of step
    0.005 over A: its mean, covariance and log evidence."""
    g = np.arange(-1, 1, 0.005)
    C = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    C = C[eng.model.region.contains(C)]
    r = eng.responses.responses(eng.responses.table(x), np.full(len(C), theta), C)
    ll = -0.5 * np.sum(((d - r) / sigma) ** 2, 1) - 0.5 * len(d) * np.log(2 * np.pi * sigma**2)
    w = np.exp(ll - ll.max())
    mean = (w / w.sum()) @ C
    cov = (C - mean).T @ ((C - mean) * (w / w.sum())[:, None])
    log_z = np.log(w.sum()) + ll.max() + np.log(0.005**2 / eng.model.region.area)
    return mean, cov, log_z


def test_weighted_particles_keep_the_exact_posterior_and_evidence_of_an_update(smooth, exact):
    """`reweight_ess`: an update whose last stage leaves the ESS above the threshold keeps the
    particles weighted (no resampling, no sweeps after it), and the weighted particles
    carry the exact posterior: n = 1 under a known flow, the weighted mean and covariance of
    the centre and the log evidence against the brute-force lattice after 6 + 2 readings; the
    next update starts from those weights."""
    theta = 0.7
    rng = np.random.default_rng(11)
    inst = smooth.sample(np.random.default_rng(12), n_sources=1)
    u = smooth.solve(inst.f, smooth.flow(theta))
    dom = smooth.domain
    x = np.array([[0.2, 0.1], [-0.1, 0.3], [0.3, -0.3], [0.0, 0.0], [-0.4, -0.1], [0.1, 0.5],
                  [-0.5, 0.4], [0.5, 0.2], [0.1, -0.6]])  # fmt: skip
    sigma = smooth.sigma * 5
    d = dom.interpolate(u, x) + sigma * rng.standard_normal(len(x))
    post = get_posterior("smc", n_particles=2000, counts=(1,), flow=theta, reweight_ess=0.5)
    eng = post.engine(smooth)
    post.sample(exact, Observations(x[:6], d[:6], sigma), 4, 1, np.random.default_rng(0))
    s = post.sample(exact, Observations(x[:8], d[:8], sigma), 4, 1, np.random.default_rng(1))
    pop = s.info["posterior"].pops[0]
    # the last stage left the ESS above 0.5: kept weighted
    assert pop.logw is not None and pop.ess >= 0.5 and pop.schedule[-1] == 1.0
    w = pop.weights()
    assert abs(w.sum() - 1) < 1e-12 and np.ptp(w) > 0
    mean, cov, log_z = _brute_force_one_source(smooth, eng, x[:8], d[:8], sigma, theta)
    c = pop.centres[:, 0]
    sd = np.sqrt(np.diag(cov))
    m_w = w @ c
    assert np.all(np.abs(m_w - mean) < 0.15 * sd), (m_w, mean, sd)
    np.testing.assert_allclose(np.cov(c.T, aweights=w), cov, rtol=0.25, atol=0.05 * sd.max() ** 2)
    assert abs(pop.log_z - log_z) < 0.2, (pop.log_z, log_z)
    # the draws and the mean source are the weighted ones (the unweighted mean is off here)
    assert np.abs(c.mean(0) - m_w).max() > 1e-4
    src = eng.responses.sources(pop.centres, pop.beta())
    want = w @ src
    assert np.abs(src.mean(0) - want).max() > 1e-3 * want.max()
    np.testing.assert_allclose(s.info["posterior"].mean_source(), want, rtol=1e-9, atol=1e-12)
    # the next update enters with the weights: the evidence of all nine readings
    s9 = post.sample(exact, Observations(x, d, sigma), 4, 1, np.random.default_rng(2))
    mean9, _, log_z9 = _brute_force_one_source(smooth, eng, x, d, sigma, theta)
    p9 = s9.info["posterior"].pops[0]
    assert abs(p9.log_z - log_z9) < 0.2, (p9.log_z, log_z9)
    assert np.all(np.abs(p9.weights() @ p9.centres[:, 0] - mean9) < 0.15 * sd)


def test_weighted_particles_are_drawn_averaged_and_counted_by_weight(smooth, exact):
    """A population whose weight sits on one particle: every draw is that particle, the mean
    source is its source, the flow probabilities its flow's stencil."""
    rng = np.random.default_rng(5)
    _, obs = readings(smooth, 6, rng)
    post = get_posterior("smc", n_particles=64, counts=(1,), n_angles=4, reweight_ess=0.5)
    state = post.sample(exact, obs, 4, 1, np.random.default_rng(0)).info["posterior"]
    pop = state.pops[0]
    j = 7
    pop.logw = np.full(len(pop.flow), -np.inf)
    pop.logw[j] = 0.0
    state.__dict__.pop("_mean", None)  # the cached mean of the weights before
    _, flow, c, b = state.draw(16, np.random.default_rng(1))
    np.testing.assert_array_equal(c[:, 0], np.repeat(pop.centres[j : j + 1, 0], 16, 0))
    np.testing.assert_array_equal(flow, np.full(16, pop.flow[j]))
    rm = state.engine.responses
    one = rm.sources(pop.centres[j : j + 1], pop.beta()[j : j + 1])[0]
    np.testing.assert_allclose(state.mean_source(), one, rtol=1e-9, atol=1e-12)
    fi, fw = rm.flow_stencil(pop.flow[j : j + 1])
    want = np.zeros(rm.n_flows)
    np.add.at(want, fi.ravel(), fw.ravel())
    np.testing.assert_allclose(state.flow_probs(), want, atol=1e-12)


@pytest.mark.parametrize(
    "kw, says",
    [
        ({"reweight_ess": 0.3}, "in [ess, 1]"),
        ({"reweight_ess": 1.5}, "in [ess, 1]"),
        ({"reweight_ess": True}, "must not be a boolean"),
        ({"reweight_ess": 0.6, "jumps": True}, "fixed counts"),
    ],
)
def test_reweight_ess_out_of_range_is_refused(kw, says):
    with pytest.raises(UserInputError, match=re.escape(says)):
        get_posterior("smc", **kw)
