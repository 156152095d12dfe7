"""Conformance: every registered acquisition and controller through the same checks.

Parametrised over the registries, so a newly registered plug-in is checked without editing
this file (the Optax `contrib/_common_test.py` pattern): shapes, finiteness, determinism for a
seed, positions inside Omega, bad configuration and bad input refused with `UserInputError`.
The repository's plug-in files (top-level `acquisitions/`) are loaded by path and checked
too, each file without a line here (`tests/_repo_plugins.py`).
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest
from _repo_plugins import RepoPlugins
from scipy import stats

from infotaxis_bench.acquisitions import ACQUISITIONS, check_compatible, get_acquisition
from infotaxis_bench.controllers import CONTROLLERS, ControllerState, get_controller
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.exact import ExactPhysicsModel
from infotaxis_bench.posteriors import PosteriorSamples, get_posterior
from infotaxis_bench.sensing import Observations

REPO_PLUGINS = RepoPlugins()  # acquisitions/*.py, registered while this module runs
ACQ = REPO_PLUGINS.names(ACQUISITIONS)
CTRL = REPO_PLUGINS.names(CONTROLLERS)
SIGMA = 0.02


@pytest.fixture(scope="module", autouse=True)
def repo_plugins():
    with REPO_PLUGINS.registered():
        yield


@pytest.fixture(scope="module")
def domain(tiny_circle):
    return tiny_circle.domain


@pytest.fixture(scope="module")
def samples(tiny_circle):
    """Two kinds of input: exact-posterior draws (with a closed form) and raw two-level draws."""
    m = ExactPhysicsModel(tiny_circle, n_angles=6, n_modes=32)
    dom = tiny_circle.domain
    x = dom.points[~dom.boundary][::11]
    obs = Observations(x, np.full(len(x), 0.3), SIGMA)
    exact = get_posterior("gaussian").sample(m, obs, 16, 2, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    raw = PosteriorSamples(
        rng.normal(size=(8, dom.n)),
        rng.normal(0, 0.3, (8, 1, dom.n)) + rng.normal(0, 0.05, (8, 4, dom.n)),
        SIGMA,
    )
    return {"exact": exact, "raw": raw}


# ---- acquisitions ---------------------------------------------------------------------------
def _entropy(w, m, sd) -> float:
    """Differential entropy of the 1-D Gaussian mixture `sum w N(m, sd^2)` by adaptive
    quadrature (scipy), independent of the acquisitions' own grids."""
    from scipy import integrate

    def p(y):
        return np.sum(w * np.exp(-0.5 * ((y - m) / sd) ** 2) / (np.sqrt(2 * np.pi) * sd))

    def integrand(y):
        v = p(y)
        return -v * np.log(v) if v > 0 else 0.0

    lo, hi = np.min(m - 12 * sd), np.max(m + 12 * sd)
    pts = np.unique(np.clip(m, lo, hi))[:50]
    return integrate.quad(integrand, lo, hi, points=pts, limit=500, epsabs=1e-10)[0]


def _bald(ps, nodes):
    """BALD at `nodes` from the definition: H[y] - E_s H[y | s], readings y = u + N(0, sigma^2);
    with a closed-form predictive, the entropy of its mixture minus the noise entropy."""
    sig = ps.sigma
    noise = 0.5 * np.log(2 * np.pi * np.e * sig**2)
    out = []
    for i in nodes:
        if ps.predictive is not None:
            pr = ps.predictive
            out.append(_entropy(pr.weights, pr.mean[:, i], np.sqrt(pr.var[:, i] + sig**2)) - noise)
            continue
        F = ps.field[:, :, i]  # (S, T)
        S, T = F.shape
        total = _entropy(np.full(S * T, 1 / (S * T)), F.ravel(), np.full(S * T, sig))
        within = np.mean([_entropy(np.full(T, 1 / T), F[k], np.full(T, sig)) for k in range(S)])
        out.append(total - within)
    return np.array(out)


def _std(ps, nodes):
    """The predicted field's standard deviation at `nodes`: of the closed-form mixture when
    there is one, else of all S x T draws."""
    if ps.predictive is not None:
        pr = ps.predictive
        w = np.asarray(pr.weights)[:, None]
        mean = (w * pr.mean[:, nodes]).sum(0)
        return np.sqrt((w * (pr.var[:, nodes] + pr.mean[:, nodes] ** 2)).sum(0) - mean**2)
    return ps.field[:, :, nodes].reshape(-1, len(nodes)).std(0)


#: the built-ins' utilities from their definitions (a plug-in is held to the generic checks)
CLOSED_FORM = {"bald": _bald, "variance": _std}


@pytest.mark.parametrize("kind", ["exact", "raw"])
@pytest.mark.parametrize("name", ACQ)
def test_acquisition_shape_finite_deterministic(name, kind, samples, domain):
    acq = get_acquisition(name).bind(domain)
    ps = samples[kind]
    U = acq(ps, np.random.default_rng(5))
    assert U.shape == (domain.n,) and U.dtype == float
    assert np.all(np.isfinite(U))
    np.testing.assert_array_equal(U, acq(ps, np.random.default_rng(5)))
    if name in CLOSED_FORM:
        # the nodes where the draws disagree most and least, and a few between
        spread = _std(ps, np.arange(domain.n))
        order = np.argsort(spread)
        nodes = order[np.linspace(0, domain.n - 1, 6).astype(int)]
        expect = CLOSED_FORM[name](ps, nodes)
        np.testing.assert_allclose(U[nodes], expect, rtol=1e-3, atol=1e-4)
        assert np.ptp(expect) > 0.1 * np.max(expect)  # the nodes tell the draws apart
    elif name == "random":  # i.i.d. U[0, 1) from the generator, whatever the draws
        other = acq(PosteriorSamples(ps.source, ps.field * 0, ps.sigma), np.random.default_rng(5))
        np.testing.assert_array_equal(U, other)
        assert not np.array_equal(U, acq(ps, np.random.default_rng(6)))
        assert U.min() >= 0 and U.max() < 1
        assert stats.kstest(U, "uniform").pvalue > 1e-3


@pytest.mark.parametrize("name", ACQ)
def test_acquisition_declares_itself(name):
    cls = ACQUISITIONS.get(name)
    assert cls.name == name
    assert isinstance(cls.needs_forward_model, bool)
    assert dataclasses.is_dataclass(cls.Config)

    class NoForward:
        name, has_forward_model = "baseline", False

    if cls.needs_forward_model:
        with pytest.raises(UserInputError, match=f"acquisition '{name}' needs a forward model"):
            check_compatible(cls, NoForward())
    else:
        check_compatible(cls, NoForward())


@pytest.mark.parametrize("name", ACQ)
def test_acquisition_without_its_mesh(name, samples, domain):
    """One that needs the mesh refuses draws it was not bound to; the others need none."""
    acq, ps = get_acquisition(name), samples["raw"]
    if not acq.needs_domain:
        assert acq(ps, np.random.default_rng(5)).shape == (domain.n,)
        return
    with pytest.raises(UserInputError, match=f"{name!r} needs the mesh.*got none.*bind"):
        acq(ps, np.random.default_rng(5))
    other = get_acquisition(name).bind(types.SimpleNamespace(n=domain.n - 1))
    with pytest.raises(UserInputError, match=f"got one of {domain.n - 1} nodes"):
        other(ps, np.random.default_rng(5))


@pytest.mark.parametrize("name", ACQ)
def test_acquisition_bad_input(name, domain):
    acq = get_acquisition(name)
    rng = np.random.default_rng(0)
    with pytest.raises(UserInputError, match="expects PosteriorSamples"):
        acq(np.zeros((4, 2, domain.n)), rng)
    field = np.zeros((4, 2, domain.n))
    field[0, 0, 0] = np.nan
    with pytest.raises(UserInputError, match="NaN"):
        acq(PosteriorSamples(np.zeros((4, domain.n)), field, SIGMA), rng)
    with pytest.raises(UserInputError, match=f"unknown option.*'no_such_option'.*{name!r}"):
        get_acquisition(name, no_such_option=1)


def test_unknown_acquisition_lists_known():
    with pytest.raises(UserInputError, match="unknown acquisition 'bal'; known: " + ", ".join(ACQ)):
        get_acquisition("bal")


# ---- controllers ----------------------------------------------------------------------------
def _start(domain, R, seed=0):
    inner = np.flatnonzero(~domain.boundary)
    return domain.points[np.random.default_rng(seed).choice(inner, R, replace=False)]


def _cycle(ctrl, domain, x0, K, seed, team_field):
    rng = np.random.default_rng(seed)
    state = ctrl.init(x0, domain, rng)
    trace = [state.positions]
    for _ in range(K):
        state = ctrl.share(state, rng.normal(size=state.n_robots), SIGMA, rng)
        U = rng.random(domain.n) if team_field else rng.random((state.n_robots, domain.n))
        state = ctrl.move(state, U, domain, rng)
        trace.append(state.positions)
    return state, np.array(trace)


@pytest.mark.parametrize("team_field", [False, True])
@pytest.mark.parametrize("R", [1, 5])
@pytest.mark.parametrize("name", CTRL)
def test_controller_cycle(name, R, team_field, domain):
    ctrl = get_controller(name)
    state, trace = _cycle(ctrl, domain, _start(domain, R), 4, 3, team_field)
    assert isinstance(state, ControllerState)
    assert trace.shape == (5, R, 2) and np.all(np.isfinite(trace))
    assert domain.contains(trace.reshape(-1, 2)).all()  # positions stay in Omega
    hist = ctrl.histories(state)
    assert len(hist) == R and all(isinstance(h, Observations) for h in hist)
    assert all(0 < len(h) <= 4 * R for h in hist)
    assert state.iteration == 4
    frac = ctrl.knowledge_fraction(state)
    assert frac.shape == (R, 4) and np.all((frac > 0) & (frac <= 1))
    _, again = _cycle(get_controller(name), domain, _start(domain, R), 4, 3, team_field)
    np.testing.assert_array_equal(trace, again)  # deterministic for a seed


@pytest.mark.parametrize("name", CTRL)
def test_controller_declares_itself(name):
    cls = CONTROLLERS.get(name)
    assert cls.name == name
    assert isinstance(cls.distributed, bool)
    assert dataclasses.is_dataclass(cls.Config)


@pytest.mark.parametrize("name", CTRL)
def test_controller_refuses_bad_teams(name, domain):
    ctrl = get_controller(name)
    rng = np.random.default_rng(0)
    with pytest.raises(UserInputError, match="at least one robot"):
        ctrl.init(np.zeros((0, 2)), domain, rng)
    with pytest.raises(UserInputError, match="at least one robot"):
        ctrl.init(np.zeros(3), domain, rng)
    with pytest.raises(UserInputError, match="outside the domain.*robot 1"):
        ctrl.init(np.array([[0.0, 0.0], [1.5, 0.0]]), domain, rng)
    with pytest.raises(UserInputError, match="NaN"):
        ctrl.init(np.array([[np.nan, 0.0]]), domain, rng)


@pytest.mark.parametrize("name", CTRL)
def test_controller_refuses_bad_readings_and_utilities(name, domain):
    ctrl = get_controller(name)
    rng = np.random.default_rng(0)
    state = ctrl.init(_start(domain, 3), domain, rng)
    with pytest.raises(UserInputError, match="one reading per robot"):
        ctrl.share(state, np.zeros(2), SIGMA, rng)
    with pytest.raises(UserInputError, match="sigma"):
        ctrl.share(state, np.zeros(3), 0.0, rng)
    state = ctrl.share(state, np.zeros(3), SIGMA, rng)
    with pytest.raises(UserInputError, match="utilities must have shape"):
        ctrl.move(state, np.zeros((2, domain.n)), domain, rng)
    with pytest.raises(UserInputError, match="NaN"):
        ctrl.move(state, np.full(domain.n, np.nan), domain, rng)


LENGTH_OPTIONS = ("dt", "exclusion_radius", "r_c", "speed", "budget", "sample_every")
BAD_CONFIGS = [
    (name, opt, value)
    for name in CTRL
    for opt in LENGTH_OPTIONS
    if opt in {f.name for f in dataclasses.fields(CONTROLLERS.get(name).Config)}
    for value in (-0.1, float("nan"))
]


@pytest.mark.parametrize("name,option,value", BAD_CONFIGS)
def test_controller_bad_lengths(name, option, value):
    with pytest.raises(UserInputError, match=option):
        get_controller(name, **{option: value})


@pytest.mark.parametrize("name", CTRL)
def test_controller_unknown_option(name):
    with pytest.raises(UserInputError, match=f"unknown option.*'warp'.*controller {name!r}"):
        get_controller(name, warp=2.0)


def test_unknown_controller_lists_known():
    known = ", ".join(CTRL)
    with pytest.raises(UserInputError, match=f"unknown controller 'gosip'; known: {known}"):
        get_controller("gosip")


@pytest.mark.parametrize(
    "bad", [{"drop_prob": 1.5}, {"failure_prob": -0.1}, {"policy": "teleport"}, {"failed": (-1,)}]
)
def test_gossip_specific_bad_options(bad):
    with pytest.raises(UserInputError, match=next(iter(bad))):
        get_controller("gossip", **bad)


def test_gossip_failed_index_beyond_the_team(domain):
    ctrl = get_controller("gossip", failed=(7,))
    with pytest.raises(UserInputError, match="failed lists robot"):
        ctrl.init(_start(domain, 3), domain, np.random.default_rng(0))
