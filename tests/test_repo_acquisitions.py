"""The plug-in acquisitions of the repository's top-level `acquisitions/` folder: what each rule
promises, on constructed posteriors where the right site is known, and a study that loads
them by path giving the serial result on every executor.

`thompson`: the team's sites are the peaks of distinct draws, in a random order, each draw
first with equal probability. `w2_reduction`: the expected fall of the posterior-mean
estimate's W2^2 after one reading, against its definition computed by quadrature; it prefers
the reading that separates distant modes, where BALD prefers the one that carries more
information about draws a hair's breadth apart.
"""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from _repo_plugins import REPO, RepoPlugins
from scipy import stats

from infotaxis_bench.acquisitions import get_acquisition
from infotaxis_bench.controllers import ControllerState, get_controller
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.metrics import w2_squared
from infotaxis_bench.plugins import Plugins, PluginSource
from infotaxis_bench.posteriors import PosteriorSamples
from infotaxis_bench.studies import load_study

REPO_PLUGINS = RepoPlugins()
SIGMA = 0.02


@pytest.fixture(scope="module", autouse=True)
def repo_plugins():
    with REPO_PLUGINS.registered():
        yield


@pytest.fixture(scope="module")
def domain(tiny_circle):
    return tiny_circle.domain


def bump(domain, centre, width=0.15, amplitude=1.0) -> np.ndarray:
    d2 = np.sum((domain.points - np.asarray(centre)) ** 2, axis=1)
    return amplitude * np.exp(-0.5 * d2 / width**2)


def spread_nodes(domain, k: int, min_dist: float) -> np.ndarray:
    """`k` interior nodes pairwise farther apart than `min_dist` (farthest-point order)."""
    inner = np.flatnonzero(~domain.boundary)
    picked = [inner[0]]
    while len(picked) < k:
        d = np.min(
            np.linalg.norm(domain.points[inner, None] - domain.points[picked][None], axis=-1), 1
        )
        picked.append(inner[int(np.argmax(d))])
    picked = np.array(picked)
    gaps = np.linalg.norm(domain.points[picked, None] - domain.points[picked][None], axis=-1)
    assert gaps[~np.eye(k, dtype=bool)].min() > min_dist
    return picked


# ---- Thompson sampling ---------------------------------------------------------------------
S, T = 6, 2


@pytest.fixture(scope="module")
def peaked(domain):
    """Draws whose fields and sources each peak at a known node: field draw (s, t) at
    `field_peak[s, t]`, source draw s at `source_peak[s]`, all these nodes far apart."""
    nodes = spread_nodes(domain, 3 * S, 0.25)
    field_peak = nodes[: 2 * S].reshape(S, T)
    source_peak = nodes[2 * S :]
    field = np.stack([[bump(domain, domain.points[j], 0.08) for j in row] for row in field_peak])
    source = np.stack([bump(domain, domain.points[j], 0.08) for j in source_peak])
    return PosteriorSamples(source, field, SIGMA), field_peak, source_peak


def documented_order(seed: int):
    """The order `thompson` documents: a permutation of the source draws, then one field
    draw of each (the same generator, in that order)."""
    rng = np.random.default_rng(seed)
    return rng.permutation(S), rng.integers(T, size=S)


def test_thompson_puts_the_chosen_draws_peak_first_and_the_next_draws_after(peaked):
    ps, field_peak, _ = peaked
    acq = get_acquisition("thompson")
    for seed in range(20):
        U = acq(ps, np.random.default_rng(seed))
        order, t = documented_order(seed)
        expected = field_peak[order, t]
        assert np.argmax(U) == expected[0]  # the argmax of the chosen draw's field
        np.testing.assert_array_equal(np.argsort(-U)[:S], expected)  # then the next draws
        others = np.setdiff1d(np.arange(len(U)), expected)
        assert U[others].max() < U[expected].min()


def test_thompson_source_target_takes_the_source_draws_peak(peaked):
    ps, _, source_peak = peaked
    acq = get_acquisition("thompson", target="source")
    for seed in range(10):
        U = acq(ps, np.random.default_rng(seed))
        assert np.argmax(U) == source_peak[documented_order(seed)[0][0]]
    with pytest.raises(UserInputError, match="unknown Thompson target 'centre'"):
        get_acquisition("thompson", target="centre")


def test_thompson_each_draw_is_chosen_first_equally_often(peaked):
    """Probability matching: the first site is the peak of a uniformly chosen draw."""
    ps, field_peak, _ = peaked
    acq = get_acquisition("thompson")
    owner = {int(j): s for s, row in enumerate(field_peak) for j in row}
    first = [owner[int(np.argmax(acq(ps, np.random.default_rng(k))))] for k in range(600)]
    counts = np.bincount(first, minlength=S)
    assert stats.chisquare(counts).pvalue > 1e-3, counts


def _sites(domain, U, R, seed=0):
    ctrl = get_controller("global_waypoint")
    inner = np.flatnonzero(~domain.boundary)
    x0 = domain.points[np.random.default_rng(seed).choice(inner, R, replace=False)]
    state = ControllerState(positions=x0, histories=[])
    x = ctrl.targets(state, U, domain)
    return {int(np.argmin(np.linalg.norm(domain.points - p, axis=1))) for p in x}


def test_thompson_sends_each_robot_to_a_distinct_draws_peak(peaked, domain):
    ps, field_peak, _ = peaked
    acq = get_acquisition("thompson")
    for seed in range(5):
        U = acq(ps, np.random.default_rng(seed))
        order, t = documented_order(seed)
        assert _sites(domain, U, 4) == set(field_peak[order, t][:4].tolist())


def test_thompson_passes_over_a_draw_whose_peak_is_taken(peaked, domain):
    """Two draws with the same peak: the team takes the next draw's instead of a second robot
    on the same site."""
    ps, field_peak, _ = peaked
    field = ps.field.copy()
    order, t = documented_order(3)
    first, second = order[0], order[1]
    field[second] = field[first, t[0]]  # the second draw now peaks where the first does
    U = get_acquisition("thompson")(
        PosteriorSamples(ps.source, field, SIGMA), np.random.default_rng(3)
    )
    assert _sites(domain, U, 3) == {field_peak[first, t[0]], *field_peak[order[2:4], t[2:4]]}


# ---- expected W2-error reduction -----------------------------------------------------------
def with_readings(domain, sources, readings, base=0.3) -> PosteriorSamples:
    """Draws with the given sources whose field is `base` everywhere (all draws agree) except
    at the nodes of `readings` ({node: (S,) predicted reading per draw})."""
    field = np.full((len(sources), 1, domain.n), base)
    for node, values in readings.items():
        field[:, 0, node] = values
    return PosteriorSamples(np.asarray(sources), field, SIGMA)


def w2_rule(domain, **config):
    return get_acquisition("w2_reduction", **config).bind(domain)


def test_w2_reduction_prefers_the_site_that_tells_two_modes_apart(domain):
    """Half the draws put the source on the left, half on the right. A site whose readings
    differ between the modes removes nearly all the error; one where every draw predicts the
    same reading removes none; one that differs by two noise widths removes part of it."""
    left = [bump(domain, (-0.5, 0.02 * k)) for k in range(4)]
    right = [bump(domain, (0.5, 0.02 * k)) for k in range(4)]
    tell, agree, weak = spread_nodes(domain, 3, 0.2)
    ps = with_readings(
        domain,
        left + right,
        {tell: [1.0] * 4 + [0.0] * 4, agree: [0.5] * 8, weak: [0.52] * 4 + [0.48] * 4},
    )
    U = w2_rule(domain, n_readings=16)(ps, np.random.default_rng(0))
    D_modes = w2_squared(left[0], right[0], domain.points, domain.weights)
    before = D_modes / 2  # half the draws are a mode away from the estimate's other half
    assert np.argmax(U) == tell
    assert U[agree] == 0
    assert 0.9 * before < U[tell] <= 1.05 * before
    assert 0.05 * U[tell] < U[weak] < 0.8 * U[tell]


def test_w2_reduction_is_decision_focused_where_bald_is_not(domain):
    """Three near-identical draws on the left, three on the right. One site tells the three
    of each side apart but not the sides (more information: log 3 nats), another tells the
    sides apart (log 2): BALD takes the first, the W2 rule the second."""
    sources = [bump(domain, (-0.5, 0.03 * k)) for k in range(3)]
    sources += [bump(domain, (0.5, 0.03 * k)) for k in range(3)]
    within, sides = spread_nodes(domain, 2, 0.2)
    ps = with_readings(domain, sources, {within: [0.0, 0.5, 1.0] * 2, sides: [1.0] * 3 + [0.0] * 3})
    bald = get_acquisition("bald")(ps, np.random.default_rng(0))
    assert bald[within] > 1.4 * bald[sides]
    U = w2_rule(domain)(ps, np.random.default_rng(0))
    assert U[sides] > 20 * U[within] > 0


def _risk(D, mass, w):
    v = w * mass / np.sum(w * mass)
    return float(w @ D @ v)


def test_w2_reduction_matches_its_definition_by_quadrature(domain):
    """Four draws of unequal mass, two field draws each: `R(1/S) - E_y R(w(y))` with the
    expectation over the predictive by Gauss-Hermite quadrature per component, against the
    rule's stratified Monte Carlo with many readings."""
    rng = np.random.default_rng(4)
    centres = [(-0.4, 0.1), (-0.2, -0.3), (0.3, 0.2), (0.45, -0.1)]
    sources = np.stack(
        [bump(domain, c, amplitude=a) for c, a in zip(centres, (1, 2, 0.5, 1.5), strict=True)]
    )
    nodes = spread_nodes(domain, 3, 0.2)
    field = 0.3 + 0.01 * rng.standard_normal((4, 1, domain.n)) * np.ones((1, 2, 1))
    # each source draw's readings about 2 sigma from the next one's, its field draws close
    levels = 0.5 + 0.04 * rng.permuted(np.tile(np.arange(4.0), (3, 1)), axis=1).T  # (S, 3)
    field[:, :, nodes] = levels[:, None] + 0.005 * rng.standard_normal((4, 2, 3))
    ps = PosteriorSamples(sources, field, SIGMA)
    U = w2_rule(domain, support_tol=0.0, n_readings=4000)(ps, np.random.default_rng(1))

    D = np.array(
        [[w2_squared(a, b, domain.points, domain.weights) for b in sources] for a in sources]
    )
    mass = (sources * domain.weights).sum(1)
    before = _risk(D, mass, np.full(4, 0.25))
    z, gw = np.polynomial.hermite_e.hermegauss(60)
    gw = gw / gw.sum()
    for x in nodes:
        u = field[:, :, x]  # (S, T)
        after = 0.0
        for s in range(4):
            for t in range(2):
                for y, q in zip(u[s, t] + SIGMA * z, gw, strict=True):
                    lik = np.exp(-0.5 * ((y - u) / SIGMA) ** 2).mean(1)
                    after += q * _risk(D, mass, lik / lik.sum()) / 8
        assert abs(U[x] - (before - after)) < 0.01 * before, (x, U[x], before - after)
        assert before - after > 0.1 * before  # the nodes are informative: a real check


def test_the_transport_bound_holds_and_is_exact_for_a_point_mass(domain):
    """The rule's approximation: W2^2(sum_s w_s f_s, f_r) <= sum_s v_s W2^2(f_s, f_r), with
    equality when f_r is a point mass."""
    rng = np.random.default_rng(2)
    sources = np.stack([bump(domain, rng.uniform(-0.5, 0.5, 2), amplitude=a) for a in (1, 2, 0.7)])
    point = np.zeros(domain.n)
    point[np.flatnonzero(~domain.boundary)[0]] = 1.0
    mass = (sources * domain.weights).sum(1)
    for target, exact in ((bump(domain, (0.1, 0.1)), False), (point, True)):
        d = [w2_squared(f, target, domain.points, domain.weights) for f in sources]
        for w in rng.dirichlet(np.ones(3), size=5):
            v = w * mass / (w * mass).sum()
            mixture = w2_squared(w @ sources, target, domain.points, domain.weights)
            bound = float(v @ d)
            assert mixture <= bound + 1e-9
            if exact:
                assert mixture == pytest.approx(bound, rel=1e-6)
            else:
                assert mixture < 0.99 * bound


def test_w2_reduction_refuses_a_draw_without_mass_and_bad_options(domain):
    ps = with_readings(domain, [bump(domain, (0, 0)), np.zeros(domain.n)], {0: [0.0, 1.0]})
    with pytest.raises(UserInputError, match="source draw 1 has no positive mass"):
        w2_rule(domain)(ps, np.random.default_rng(0))
    for bad, match in (
        ({"n_draws": 1}, "at least 2"),
        ({"n_readings": 0}, "n_readings must be a positive integer"),
        ({"support_tol": 1.0}, "support_tol"),
    ):
        with pytest.raises(UserInputError, match=match):
            get_acquisition("w2_reduction", **bad)


# ---- from a study, by path, on every executor -------------------------------------------------
STUDY = """
from pathlib import Path

from infotaxis_bench.plugins import load_plugin_file
from infotaxis_bench.studies import Arm, Study

for name in ("thompson.py", "w2_reduction.py"):
    load_plugin_file(Path({folder!r}) / name)

study = Study(
    name="repo_acquisitions",
    scenario="circle",
    scenario_kwargs={{"h": 0.2}},
    arms=[Arm("thompson", posterior="gaussian", acquisition="thompson"), Arm("w2", posterior="gaussian", acquisition="w2_reduction")],
    n_robots=3,
    n_iterations=1,
    n_trials=2,
    n_source=4,
    n_field=2,
    seed=5,
)
"""


def test_a_study_loads_them_by_path_and_every_executor_gives_the_serial_result(tmp_path):
    path = tmp_path / "study.py"
    path.write_text(STUDY.format(folder=str(REPO / "acquisitions")))
    study = load_study(path)
    shipped = Plugins.needed(study)
    files = {REPO / "acquisitions" / n for n in ("thompson.py", "w2_reduction.py")}
    assert set(shipped.sources) == {PluginSource.read(p) for p in files}  # their texts
    serial = study.run(progress=False)
    assert np.all(np.isfinite(serial["w2"]))
    runs = {"serial": serial.drop_vars("wall_time")}
    for executor in ("processes", "dask"):  # one worker each: the same shipping, less start-up
        ds = study.run(executor=executor, workers=1, progress=False)
        xr.testing.assert_identical(ds.drop_vars("wall_time"), runs["serial"])
    # the arms differ: each ran its own rule
    assert not np.array_equal(serial["position"].isel(arm=0), serial["position"].isel(arm=1))


def test_the_comparison_study_loads():
    study = load_study(REPO / "benchmarks" / "acquisitions_vs_bald.py")
    assert [a.acquisition for a in study.arms] == ["bald", "w2_reduction", "thompson", "random"]
