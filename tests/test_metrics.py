"""The error metric against closed forms, and a stored trial's error recomputed from the file."""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.metrics import w2_barycenter_to, w2_squared


def _grid(n=24, step=0.1):
    g = step * np.arange(n)
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    return pts, np.full(len(pts), step * step)  # uniform node weights


def _point_mass(pts, w, i):
    f = np.zeros(len(pts))
    f[i] = 1.0 / w[i]
    return f


def test_two_point_masses_are_their_squared_distance():
    pts, w = _grid()
    i, j = 30, 400
    assert w2_squared(_point_mass(pts, w, i), _point_mass(pts, w, j), pts, w) == pytest.approx(
        np.sum((pts[i] - pts[j]) ** 2), rel=1e-12
    )


def test_a_point_mass_against_two_halves_is_the_mean_squared_distance():
    pts, w = _grid()
    a, b, c = 100, 7, 555
    half = 0.5 * (_point_mass(pts, w, b) + _point_mass(pts, w, c))
    expect = 0.5 * (np.sum((pts[a] - pts[b]) ** 2) + np.sum((pts[a] - pts[c]) ** 2))
    assert w2_squared(_point_mass(pts, w, a), half, pts, w) == pytest.approx(expect, rel=1e-12)


def test_node_weights_make_a_nodal_density_a_measure():
    """A density is mass per area: equal nodal values on nodes of weights 3 : 1 put 3/4 and
    1/4 of the probability there, so against a point mass the W2^2 is the 3 : 1 weighted
    mean squared distance (equal weights would give the plain mean)."""
    pts, w = _grid()
    i, j, k = 30, 400, 555
    w = w.copy()
    w[i] *= 3.0
    f = np.zeros(len(pts))
    f[[i, j]] = 1.0
    d2 = np.sum((pts[[i, j]] - pts[k]) ** 2, 1)
    expect = 0.75 * d2[0] + 0.25 * d2[1]
    assert w2_squared(f, _point_mass(pts, w, k), pts, w) == pytest.approx(expect, rel=1e-12)
    assert abs(expect - d2.mean()) > 0.1 * expect  # the weights matter here


@pytest.mark.parametrize("shift", [(3, 0), (2, -4), (0, 5)])
def test_a_translated_density_is_the_squared_shift(shift):
    """Translation is the optimal map for the quadratic cost: W2^2 = |shift|^2, exactly,
    for a density and its copy moved by whole grid steps (both inside the grid)."""
    pts, w = _grid()
    n, step = 24, 0.1
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)
    rng = np.random.default_rng(0)
    f = np.zeros(len(pts))
    inner = np.flatnonzero(np.all((ij >= 6) & (ij < 17), axis=1))
    f[inner] = rng.random(len(inner))  # an arbitrary density on an inner block
    g = np.zeros(len(pts))
    moved = (ij[inner] + np.array(shift)) @ np.array([n, 1])
    g[moved] = f[inner]
    s = step * np.array(shift, float)
    assert w2_squared(f, g, pts, w) == pytest.approx(np.sum(s**2), rel=1e-9)
    assert w2_squared(f, f, pts, w) == pytest.approx(0.0, abs=1e-14)
    assert w2_squared(g, f, pts, w) == pytest.approx(w2_squared(f, g, pts, w), rel=1e-12)


def test_support_tolerance_only_drops_negligible_mass():
    """`support_tol` drops, on each side, the nodes whose probability is below `support_tol`
    times that side's largest one, and renormalises. Against a single point mass the W2^2 is
    the mass-weighted squared distance, so the result says which masses were kept: with
    tol = 1e-2 a mass at half the tolerance goes (on both sides) and one at twice it stays;
    with tol = 1e-6 nothing here is dropped."""
    pts, w = _grid()
    main, keep, drop, far = [30, 31, 54, 55], 400, 570, 99
    f = sum(_point_mass(pts, w, i) for i in main)
    f = f + 0.02 * _point_mass(pts, w, keep) + 0.005 * _point_mass(pts, w, drop)
    g = _point_mass(pts, w, 60) + 0.005 * _point_mass(pts, w, far)

    def to_60(nodes, mass):
        p = np.asarray(mass, float) / np.sum(mass)
        return float(p @ np.sum((pts[nodes] - pts[60]) ** 2, 1))

    expect = to_60([*main, keep], [1, 1, 1, 1, 0.02])  # the `drop` and `far` masses gone
    assert w2_squared(f, g, pts, w, support_tol=1e-2) == pytest.approx(expect, rel=1e-9)
    exact = w2_squared(f, g, pts, w)
    assert abs(exact - expect) > 1e-3 * expect  # the dropped masses do matter
    assert w2_squared(f, g, pts, w, support_tol=1e-6) == pytest.approx(exact, rel=1e-9)
    # a negligible mass changes nothing that a tolerance would
    tiny = _point_mass(pts, w, 50) + 1e-12 * _point_mass(pts, w, 500)
    assert w2_squared(tiny, _point_mass(pts, w, 60), pts, w, support_tol=1e-6) == pytest.approx(
        np.sum((pts[50] - pts[60]) ** 2), rel=1e-9
    )


def test_the_barycenter_of_copies_of_a_density_is_that_density():
    pts, w = _grid()
    ij = np.stack(np.meshgrid(np.arange(24), np.arange(24), indexing="ij"), -1).reshape(-1, 2)
    f = np.exp(-0.5 * np.sum((ij - 11.5) ** 2, 1) / 2.0**2)
    d = w2_barycenter_to(np.stack([f] * 4), f, pts, w, np.random.default_rng(0))
    spread = w2_squared(f, _point_mass(pts, w, int(np.argmax(f))), pts, w)
    assert d < 0.05 * spread  # 100 quantisation points of a density with W2^2 spread `spread`


def test_the_barycenter_of_a_density_and_its_translate_is_the_halfway_translate():
    """McCann's interpolation: for f and f moved by s, the W2 barycenter (equal weights) is f
    moved by s / 2, at W2^2 |s / 2|^2 from each. The starting points, drawn from the inputs'
    average measure, lie half at either end (W2^2 0.15 from the midpoint, measured): the
    fixed-point iterations must move them there."""
    pts, w = _grid()
    ij = np.stack(np.meshgrid(np.arange(24), np.arange(24), indexing="ij"), -1).reshape(-1, 2)

    def blob(c):
        return np.exp(-0.5 * np.sum((ij - np.array(c)) ** 2, 1) / 1.5**2)

    f, g, mid = blob((6, 6)), blob((6, 16)), blob((6, 11))  # s = 10 steps = 1.0
    half2 = 0.5**2
    d = w2_barycenter_to(np.stack([f, g]), mid, pts, w, np.random.default_rng(0))
    assert d < 0.02 * half2  # measured 0.0012 (100 quantisation points)
    end = w2_barycenter_to(np.stack([f, g]), f, pts, w, np.random.default_rng(0))
    assert end == pytest.approx(half2, abs=0.01)


def test_a_stored_trials_error_is_the_w2_of_its_stored_estimate():
    """The dataset's final `w2` is W2 (not squared) between the stored final estimate
    (clipped at 0) and the stored true source, on the stored mesh."""
    from infotaxis_bench.reports.figures import domain_of
    from infotaxis_bench.studies import Arm, Study

    ds = Study(
        name="tiny",
        arms=[
            Arm("bald", posterior="gaussian", acquisition="bald"),
            Arm("random", posterior="gaussian", acquisition="random"),
        ],
        scenario="circle",
        scenario_kwargs={"h": 0.2},
        n_robots=2,
        n_iterations=1,
        n_trials=2,
        n_source=4,
        n_field=2,
        seed=5,
    ).run(progress=False)
    dom = domain_of(ds)
    for a in range(ds.sizes["arm"]):
        for t in range(ds.sizes["trial"]):
            est = np.clip(ds["source_estimate"].values[a, t], 0.0, None)
            true = ds["true_source"].values[t]
            w2 = np.sqrt(w2_squared(est, true, dom.points, dom.weights))
            assert ds["w2"].values[a, t, -1] == pytest.approx(w2, rel=1e-4, abs=1e-6)


def test_mixture_log_density_is_the_log_of_the_mean_density():
    """The sampled predictive's log density at a reading: log (1/R) sum_r N(d; u_r, sigma^2),
    by hand with scipy for a few draws (identical draws, as in the oracle-posterior test,
    cannot tell it from the mean of the log densities)."""
    from scipy.stats import norm

    from infotaxis_bench.metrics import mixture_log_density

    gen = np.random.default_rng(2)
    pred = gen.normal(0.0, 0.1, (4, 3, 5))  # (batch, R draws, K readings)
    d = gen.normal(0.0, 0.1, (4, 5))
    sigma = 0.05
    expect = np.log(norm.pdf(d[:, None, :], pred, sigma).mean(axis=1))
    np.testing.assert_allclose(mixture_log_density(pred, d, sigma), expect, rtol=1e-12)
    # far from every draw the log-sum-exp keeps its precision (the density underflows)
    far = mixture_log_density(np.array([[0.0], [1.0]]), np.array([40.0]), 1.0)
    assert far[0] == pytest.approx(-0.5 * 39.0**2 - 0.5 * np.log(2 * np.pi) - np.log(2), rel=1e-9)


def test_predictive_coverage_of_a_calibrated_predictive_is_its_level():
    """Readings drawn like the draws (plus noise) fall in the central 90 % of the draws'
    Gaussian mixture about 90 % of the time, with as few as 32 draws; the sample quantiles of
    32 noisy draws, the estimator this replaces, hold only about 85 %."""
    from infotaxis_bench.metrics import predictive_coverage

    gen = np.random.default_rng(0)
    N, R, K, sigma = 400, 32, 25, 0.02
    mu = gen.normal(size=(N, 1, K))
    s = gen.uniform(0.005, 0.1, size=(N, 1, K))
    pred = mu + s * gen.standard_normal((N, R, K))  # posterior draws of the field
    d = (mu + s * gen.standard_normal((N, 1, K)))[:, 0] + sigma * gen.standard_normal((N, K))
    assert 0.88 <= predictive_coverage(pred, d, sigma) <= 0.91
    many = mu + s * gen.standard_normal((N, 512, K))  # with many draws: the level itself
    assert predictive_coverage(many, d, sigma) == pytest.approx(0.90, abs=0.01)
    noisy = pred + sigma * gen.standard_normal(pred.shape)
    lo, hi = np.quantile(noisy, [0.05, 0.95], axis=-2)
    assert np.mean((d >= lo) & (d <= hi)) < 0.87  # 0.845 + the noise's smoothing
    # over-confident draws (half the spread) cover less
    narrow = mu + 0.5 * (pred - mu)
    assert predictive_coverage(narrow, d, sigma) < 0.85
