"""The compiled SMC kernels (`models/kernels.py`, `proposal_kernels.py`, `sweeps.py`,
`table_kernels.py`) against the numpy reference path.

Each kernel is compared with the reference function it replaces on the same inputs; one MCMC
stage is compared draw for draw (both paths consume the same random numbers); a whole
posterior agrees within Monte Carlo error. Tiny meshes, a circle (continuous flow) and the
hallway (a finite family of flows).
"""

from __future__ import annotations

import copy

import numba
import numpy as np
import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models import kernels, load_surrogate, proposal_kernels, table_kernels
from infotaxis_bench.models.responses import ResponseMap
from infotaxis_bench.posteriors import get_posterior
from infotaxis_bench.posteriors.smc import SMCConfig, SMCEngine
from infotaxis_bench.posteriors.smc_proposals import _CentreProposal, _FlowProposal
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations


@pytest.fixture(scope="module", params=["circle", "hallway"])
def case(request):
    name = request.param
    sc = get_scenario(name, h={"circle": 0.2, "hallway": 0.35}[name], width=0.3)
    cfg = {"n_particles": 64, "n_angles": 8}
    eng = {k: SMCEngine(sc, SMCConfig(kernels=k, **cfg)) for k in ("numba", "numpy")}
    rng = np.random.default_rng(11)
    inst = sc.sample(rng)
    dom = sc.domain
    x = rng.uniform(dom.points.min(0), dom.points.max(0), (200, 2))
    x = x[dom.contains(x)][:12]
    obs = Observations(x, inst.sense(x, rng), sc.sigma)
    table = eng["numpy"].responses.table(obs.x)
    return sc, eng, obs, table


def _population(eng, n, table, obs, m0, seed):
    """A prior population of count n with its responses and log-likelihood at the first `m0`
    readings."""
    pop = eng.prior_population(n, np.random.default_rng(seed))
    if eng.responses.continuous:  # off the tabulated angles
        pop.flow = np.random.default_rng(seed).uniform(0, 2 * np.pi, len(pop.flow))
    pop.R = eng._resp(table, pop.flow, pop.centres)
    pop.ll = eng._loglik(pop.beta(), pop.R[:, :, :m0], obs.d[:m0], obs.sigma)
    return pop


def test_each_kernel_matches_the_reference_function(case):
    sc, eng, obs, table = case
    fast, ref = eng["numba"], eng["numpy"]
    rm = ref.responses
    rng = np.random.default_rng(3)
    N, n, m0 = 64, 3, 5
    pop = _population(ref, n, table, obs, m0, 4)
    c = pop.centres.reshape(-1, 2)
    f = np.repeat(pop.flow, n)
    scale = np.abs(table).max()
    # the gather (the reference in float32), the bump masses, the split likelihood
    r_ref = rm.responses(table[:, :, 4:], f, c)
    r_new = fast._resp(table, pop.flow, pop.centres, 4).reshape(N * n, -1)
    np.testing.assert_allclose(r_new, r_ref, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(fast._mass(c), rm.mass(c), rtol=1e-12)
    lo, ln = kernels.loglik(pop.amp, pop.Z, pop.R, obs.d, m0, obs.sigma)
    beta = pop.beta()
    np.testing.assert_allclose(lo, ref._loglik(beta, pop.R[:, :, :m0], obs.d[:m0], obs.sigma))
    np.testing.assert_allclose(ln, ref._loglik(beta, pop.R[:, :, m0:], obs.d[m0:], obs.sigma))
    # a centre move of source k: its responses, mass and the moved particle's likelihood
    k = 1
    new = rng.uniform(sc.domain.points.min(0), sc.domain.points.max(0), (N, 2))
    ok = ref.model.region.contains(new)
    assert ok.sum() > N // 8 and not ok.all()
    geo = fast._geo
    flat, L = fast._flat(table)
    r_k, z_k, lo, ln = kernels.centre_move(
        flat, L, rm.mass_table, pop.flow, new, ok, k, pop.amp, pop.Z, pop.R, obs.d, m0,
        obs.sigma, *geo,
    )  # fmt: skip
    R2, Z2 = pop.R.copy(), pop.Z.copy()
    R2[:, k] = ref._resp(table, pop.flow, new[:, None])[:, 0]
    Z2[:, k] = rm.mass(new)
    b2 = pop.beta(Z=Z2)
    np.testing.assert_allclose(r_k[ok], R2[ok, k], rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(z_k[ok], Z2[ok, k], rtol=1e-12)
    for got, sl in ((lo, slice(0, m0)), (ln, slice(m0, None))):
        want = ref._loglik(b2, R2[:, :, sl], obs.d[sl], obs.sigma)
        np.testing.assert_allclose(got[ok], want[ok], rtol=1e-5, atol=1e-5)
    # a flow move: every source's responses under the new flows
    f_new = (
        rng.uniform(0, 2 * np.pi, N)
        if rm.continuous
        else rng.integers(0, rm.n_flows, N).astype(float)
    )
    ok = rng.random(N) < 0.8
    R_new, lo, ln = kernels.flow_move(
        flat, L, f_new, ok, pop.centres, pop.amp, pop.Z, obs.d, m0, obs.sigma, *geo
    )
    R3 = ref._resp(table, f_new, pop.centres)
    np.testing.assert_allclose(R_new[ok], R3[ok], rtol=0, atol=1e-6 * scale)
    want = ref._loglik(beta, R3[:, :, m0:], obs.d[m0:], obs.sigma)
    np.testing.assert_allclose(ln[ok], want[ok], rtol=1e-5, atol=1e-5)
    # the proposals' kernel densities, the raster test and the prior draws on A
    region = ref.model.region
    kc_ref = _CentreProposal(pop.centres, 0.1, region, np.random.default_rng(5))
    kc_new = _CentreProposal(pop.centres, 0.1, region, np.random.default_rng(5), proposal_kernels)
    pts = np.concatenate([new, c + 10.0])  # far points: every kernel underflows (-inf)
    np.testing.assert_allclose(kc_new.log_kde(pts), kc_ref.log_kde(pts), rtol=1e-10, atol=1e-9)
    assert np.isneginf(kc_new.log_kde(c[:3] + 10.0)).all()
    kf_ref = _FlowProposal(pop.flow, 0.2, rm, np.random.default_rng(6))
    kf_new = _FlowProposal(pop.flow, 0.2, rm, np.random.default_rng(6), proposal_kernels)
    if rm.continuous:
        to = rng.uniform(-7, 7, 50)
        np.testing.assert_allclose(kf_new.log_kde(to), kf_ref.log_kde(to), rtol=1e-10)
    box = rng.uniform(-1.5, 4, (5000, 2))
    assert np.array_equal(fast._contains(box), region.contains(box))
    a = kc_new._sample_region((40,), np.random.default_rng(7))
    b = region.sample((40,), np.random.default_rng(7))
    assert np.array_equal(a, b)


def test_compiled_angle_proposal_matches_the_reference_draw_for_draw():
    """`sweeps.angle_propose` against `_FlowProposal.propose` (numpy) from the same generator
    state: the same proposals, Hastings terms and kernel densities, angles near 0 and 2 pi
    included (where the wrapped kernels' reduction adds or subtracts 2 pi)."""
    from infotaxis_bench.models import sweeps
    from infotaxis_bench.posteriors.smc_engine import _MIX

    sc = get_scenario("circle", h=0.3, width=0.3)
    rm = ResponseMap(sc, n_angles=8)
    rng = np.random.default_rng(4)
    flow = np.concatenate([rng.uniform(0, 2 * np.pi, 200), [0.0, 1e-9, 2 * np.pi - 1e-9]])
    flow[:40] = rng.normal(0.0, 0.3, 40) % (2 * np.pi)  # a mode across 0 = 2 pi
    for h in (0.05, 0.4, 2.0):
        kf = _FlowProposal(flow, h, rm, np.random.default_rng(1), proposal_kernels)
        kde = kf.log_kde(flow)
        want, want_q = kf.propose(flow, np.random.default_rng(9), kde)
        N = len(flow)
        out, log_q, kde_new = np.empty(N), np.empty(N), np.empty(N)
        walk = np.empty(N, dtype=bool)
        sweeps.angle_propose(
            np.random.default_rng(9), flow, kf.pts, kf.step, kde, _MIX, out, log_q, kde_new, walk
        )
        np.testing.assert_allclose(out, want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(kde_new, kf.kde_new, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(log_q, want_q, rtol=1e-12, atol=1e-12)
        assert np.array_equal(walk, kf.walk)


def test_compiled_exponential_is_within_one_ulp_of_numpys():
    """`exp_into`, the vectorised exponential of the kernel densities, the posterior mean and
    the joint rule: within 1 ulp of numpy's over the whole range it serves, 0 below its
    floor, in place as out of place."""
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [-708 * rng.random(20_000), -3 * rng.random(20_000), 709 * rng.random(5_000),
         [0.0, -708.0, 709.0, -1e-300, np.log(2.0), -np.log(2.0) / 2]]
    )  # fmt: skip
    out = np.empty_like(x)
    kernels.exp_into(x, out)
    ref = np.exp(x)
    assert np.all(np.abs(out - ref) <= np.spacing(ref))
    low = np.array([-708.5, -745.0, -1e6, -np.inf])
    got = low.copy()
    kernels.exp_into(got, got)
    assert np.array_equal(got, np.zeros(4))
    y = x.copy()
    kernels.exp_into(y, y)
    assert np.array_equal(y, out)


def test_compiled_mean_source_matches_the_nodal_bumps(case):
    """The posterior-mean source of a population (`SMCState.mean_source` on the compiled
    path) against the reference's nodal bumps, a zero weight included."""
    sc, eng, obs, table = case
    pop = _population(eng["numpy"], 3, table, obs, 4, 8)
    beta = pop.beta()
    beta[::5, 1] = 0.0
    rm, dom = eng["numpy"].responses, sc.domain
    want = rm.sources(pop.centres, beta).mean(0)
    got = table_kernels.mean_bumps(pop.centres, beta, dom.points, dom.weights, rm.width)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())


def test_one_stage_of_moves_agrees_draw_for_draw(case):
    """The same population, phi and random numbers through both sweeps: the same proposals
    are accepted, so the same particles come out (a decision could flip only where the two
    likelihoods' rounding straddles the uniform draw)."""
    sc, eng, obs, table = case
    m0 = 6
    for n in (1, 3):
        base = _population(eng["numpy"], n, table, obs, m0, 20 + n)
        ll_o = base.ll
        ll_n = eng["numpy"]._loglik(base.beta(), base.R[:, :, m0:], obs.d[m0:], obs.sigma)
        out = {}
        for k, e in eng.items():
            pop, rng = copy.deepcopy(base), np.random.default_rng(30 + n)
            move = e._move_compiled if k == "numba" else e._move
            lo, ln = move(pop, table, obs.d, m0, obs.sigma, 0.4, ll_o.copy(), ll_n.copy(), rng)
            out[k] = (pop, lo, ln, rng.random())
        (p1, lo1, ln1, u1), (p2, lo2, ln2, u2) = out["numba"], out["numpy"]
        assert u1 == u2  # the same random numbers were drawn
        same = np.all(np.isclose(p1.centres, p2.centres, atol=1e-12), axis=(1, 2))
        same &= np.isclose(p1.flow, p2.flow, atol=1e-12)
        same &= np.all(np.isclose(p1.amp, p2.amp, atol=1e-12), axis=1)
        assert same.mean() >= 0.98, same.mean()
        assert np.sum(np.asarray(p1.accept) > 0) >= 2  # moves were accepted
        # log-likelihoods agree to the float32 rounding of the reference's gather
        np.testing.assert_allclose(lo1[same], lo2[same], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(ln1[same], ln2[same], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(p1.R[same], p2.R[same], atol=1e-6 * np.abs(table).max())
        assert p1.steps == pytest.approx(p2.steps, rel=0.2)


def test_whole_posteriors_agree_within_monte_carlo_error():
    sc = get_scenario("circle", h=0.2, width=0.3)
    ex = load_surrogate("exact", sc, n_angles=4)
    rng = np.random.default_rng(2)
    inst = sc.sample(rng)
    dom = sc.domain
    x = rng.uniform(dom.points.min(0), dom.points.max(0), (200, 2))
    x = x[dom.contains(x)][:10]
    obs = Observations(x, inst.sense(x, rng), sc.sigma)
    res = {}
    for k in ("numba", "numpy"):
        post = get_posterior("smc", kernels=k, n_particles=128, n_angles=8, counts=(1, 2, 3))
        s = post.sample(ex, obs, 8, 1, np.random.default_rng(9))
        state = s.info["posterior"]
        res[k] = (state.p_n, state.mean_source(), state.flow_probs())
    (p1, m1, f1), (p2, m2, f2) = res["numba"], res["numpy"]
    assert np.abs(p1 - p2).max() < 0.1
    assert np.abs(m1 - m2).max() < 0.1 * np.abs(m2).max()
    assert np.abs(f1 - f2).sum() < 0.2


def test_the_table_order_visits_every_particle_once_in_key_order():
    """The kernels visit particles in table order (`kernels._order`, by the radix sort
    `_argsort_keys`); a wrong permutation would leave particles uncomputed. Against numpy's
    stable argsort: empty, single, tied, negative and wide-spanning keys."""
    rng = np.random.default_rng(3)
    cases = [np.zeros(0, np.int64), np.array([7]), rng.integers(0, 3, 50),
             rng.integers(-40, 5, 513), rng.integers(0, 400_000, 512),
             rng.integers(-(10**12), 10**12, 2048)]  # fmt: skip
    for key in cases:
        key = key.astype(np.int64)
        np.testing.assert_array_equal(kernels._argsort_keys(key), np.argsort(key, kind="stable"))


def test_bad_kernel_choice_is_refused():
    with pytest.raises(UserInputError, match="kernels must be one of numba, numpy"):
        SMCConfig(kernels="cuda")


def test_cache_goes_under_the_project_cache_when_the_package_folder_is_read_only(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    blocker = tmp_path / "file"
    blocker.write_text("")
    path = kernels._place_cache(str(blocker / "__pycache__"))  # cannot be created
    assert path == str(tmp_path / "cache" / "numba") == numba.config.CACHE_DIR
    writable = tmp_path / "pkg" / "__pycache__"
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    assert kernels._place_cache(str(writable)) == str(writable)
    assert numba.config.CACHE_DIR == ""  # numba's own in-tree cache
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "mine"))
    assert kernels._place_cache(str(blocker / "__pycache__")) == str(tmp_path / "mine")


@pytest.mark.parametrize("name", ["circle", "hallway"])
@pytest.mark.parametrize("spacing", [None, 0.3])
def test_separable_lattice_product_matches_the_dense_one(name, spacing):
    sc = get_scenario(name, h={"circle": 0.2, "hallway": 0.35}[name], width=0.3)
    x = sc.domain.points[np.random.default_rng(8).choice(sc.domain.n, 9, replace=False)]
    dense = ResponseMap(sc, spacing, n_angles=8, product="dense").table(x)
    sep = ResponseMap(sc, spacing, n_angles=8).table(x)
    assert np.abs(sep - dense).max() < 1e-5 * np.abs(dense).max()
    with pytest.raises(UserInputError, match="lattice product must be one of separable, dense"):
        ResponseMap(sc, product="fft")


def test_compiled_spreading_matches_scipys_sparse_product_bit_for_bit():
    """The separable product's spreading `S @ Y` (nodes to the fine grid, float32) by the
    compiled kernel sums in scipy's order, so the tables of both `solves` agree exactly in
    that step; on the table as a whole both are the same to float32 rounding."""
    sc = get_scenario("circle", h=0.2, width=0.3)
    rm = ResponseMap(sc, n_angles=8)
    S = rm._separable[0]
    Y = np.random.default_rng(2).standard_normal((sc.domain.n, 37)).astype(np.float32)
    got = table_kernels.csr_dense(S.indptr, S.indices, S.data, Y)
    assert got.dtype == np.float32 and np.array_equal(got, S @ Y)
    x = sc.domain.points[np.random.default_rng(8).choice(sc.domain.n, 9, replace=False)]
    ref = ResponseMap(sc, n_angles=8, solves="superlu").table(x)
    assert np.abs(rm.table(x) - ref).max() <= 1e-6 * np.abs(ref).max()


@pytest.mark.parametrize("lower", [True, False])
def test_compiled_triangular_solve_matches_scipy(lower):
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve_triangular

    rng = np.random.default_rng(3)
    n = 60
    T = sp.random(n, n, density=0.1, random_state=4).toarray()
    T = (np.tril(T, -1) if lower else np.triu(T, 1)) + np.diag(rng.uniform(1, 2, n))
    T = sp.csr_matrix(T)
    B = rng.standard_normal((n, 5))
    X = B.copy()
    table_kernels.tri_solve(T.indptr, T.indices, T.data, X, lower)
    assert np.allclose(X, spsolve_triangular(T, B, lower=lower), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["circle", "hallway"])
def test_compiled_adjoint_solves_match_superlu(name):
    sc = get_scenario(name, h={"circle": 0.2, "hallway": 0.35}[name], width=0.3)
    x = sc.domain.points[np.random.default_rng(9).choice(sc.domain.n, 7, replace=False)]
    ref = ResponseMap(sc, n_angles=8, solves="superlu")
    fast = ResponseMap(sc, n_angles=8)
    assert fast.solves == "compiled"
    a, b = ref.table(x), fast.table(x)
    assert np.abs(a).max() > 0
    assert np.abs(a - b).max() < 1e-6 * np.abs(a).max()
    with pytest.raises(UserInputError, match="adjoint solves must be one of compiled, superlu"):
        ResponseMap(sc, solves="dense")


def test_product_factors_hold_no_subnormal_floats():
    """The far tails of the Gaussians are flushed to 0: subnormal float32 entries made the
    lattice products 10-15x slower (the default circle lattice held 4-7 % of them)."""
    from infotaxis_bench.models import responses

    rm = ResponseMap(get_scenario("circle"))
    _, Kx, Ky = rm._separable
    tiny = np.finfo(np.float32).tiny
    for a in (Kx, Ky, rm._unit_bumps):
        assert not np.any((a != 0) & (np.abs(a) < tiny))
    # what is left is the bumps: unit integrals, the Gaussian's peak row by row
    assert np.allclose(rm._unit_bumps @ rm.domain.weights, 1.0, rtol=1e-6)
    assert np.all(Kx.max(1) == 1.0) and np.count_nonzero(Kx) > 0.5 * Kx.size
    Y = np.full((4, 3), 1e-39, dtype=np.float32)
    Y[0] = 1.0
    assert np.count_nonzero(responses._flush(Y, axis=0)) == 3
