"""BALD estimators against the closed form of the linear-Gaussian reference; variance; errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import xlogy
from scipy.stats import norm

from infotaxis_bench.acquisitions import (
    ERR_NEEDS_FORWARD_MODEL,
    check_compatible,
    get_acquisition,
    mixture_entropy,
    two_level_entropies,
)
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.exact import ExactPhysicsModel
from infotaxis_bench.posteriors import PosteriorSamples, get_posterior
from infotaxis_bench.sensing import Observations

SIGMA = 0.02


@pytest.fixture(scope="module")
def single(tiny_circle):
    """Linear-Gaussian reference with one flow hypothesis, conditioned on a few readings:
    `(model, obs, mean (n,), s2 (n,), closed-form BALD 0.5 log(1 + s2 / sigma^2) (n,))`."""
    m = ExactPhysicsModel(tiny_circle, n_angles=1)
    dom = tiny_circle.domain
    x = dom.points[~dom.boundary][::9]
    obs = Observations(x, np.full(len(x), 0.2), SIGMA)
    pr = m.posterior(obs).predictive()
    s2 = pr.var[0]
    return m, obs, pr.mean[0], s2, 0.5 * np.log1p(s2 / SIGMA**2)


def _samples(field: np.ndarray, sigma: float = SIGMA) -> PosteriorSamples:
    return PosteriorSamples(np.zeros(field.shape[::2]), field, sigma)


def test_exact_estimator_is_the_closed_form(single):
    m, obs, _, _, cf = single
    ps = get_posterior("gaussian").sample(m, obs, 4, 1, np.random.default_rng(0))
    U = get_acquisition("bald", estimator="exact")(ps, np.random.default_rng(0))
    np.testing.assert_allclose(U, cf, atol=1e-6)  # quadrature only
    U_auto = get_acquisition("bald")(ps, np.random.default_rng(0))
    np.testing.assert_array_equal(U_auto, U)  # 'auto' picks the closed form


def test_fast_is_exact_for_gaussian_draws_with_the_right_moments(single):
    """Draws standardised to the predictive's exact mean and variance at every node: the
    moment-matched estimator reproduces 0.5 log(1 + s2 / sigma^2) to round-off."""
    _, _, mean, s2, cf = single
    z = np.random.default_rng(1).standard_normal((64, mean.size))
    z = (z - z.mean(0)) / z.std(0)
    field = (mean + np.sqrt(s2) * z)[:, None, :]
    U = get_acquisition("bald", estimator="fast")(_samples(field), np.random.default_rng(0))
    np.testing.assert_allclose(U, cf, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("estimator", ["accurate", "fast"])
@pytest.mark.parametrize("T", [1, 3])
def test_estimators_match_closed_form_on_quantile_draws(single, estimator, T):
    """S = 500 draws at the Gaussian's quantiles (no Monte Carlo noise), T copies each:
    both estimators are within 1 % (relative) of the closed form — measured 0.2 %, the
    discretisation of the Gaussian by 500 points; quadrature error is < 1e-4 nats."""
    _, _, mean, s2, cf = single
    S = 500
    q = norm.ppf((np.arange(S) + 0.5) / S)
    field = np.repeat((mean + np.sqrt(s2) * q[:, None])[:, None], T, axis=1)
    U = get_acquisition("bald", estimator=estimator)(_samples(field), np.random.default_rng(0))
    np.testing.assert_allclose(U, cf, rtol=1e-2, atol=1e-6)


@pytest.mark.parametrize("estimator", ["accurate", "fast"])
def test_estimators_match_closed_form_on_posterior_draws(single, estimator):
    """S = 4000 random posterior draws: within 0.05 nats everywhere. The error is Monte Carlo:
    a variance from S draws has relative sd sqrt(2 / S) = 2.2 %, i.e. up to 0.011 nats in
    0.5 log(var + sigma^2); 0.05 is ~4.5 sd (measured max 0.025)."""
    m, obs, _, _, cf = single
    ps = get_posterior("gaussian").sample(m, obs, 4000, 1, np.random.default_rng(2))
    U = get_acquisition("bald", estimator=estimator)(ps, np.random.default_rng(0))
    np.testing.assert_allclose(U, cf, atol=0.05)


def test_accurate_tracks_the_exact_mixture_over_flows(tiny_circle):
    """Several flow hypotheses with comparable weights (a genuine mixture): the sample-based
    accurate estimator converges to the closed form; fast, moment-matched, does not have to."""
    m = ExactPhysicsModel(tiny_circle, n_angles=12)
    dom = tiny_circle.domain
    x = dom.points[~dom.boundary][::15]
    obs = Observations(x, np.full(len(x), 0.2), SIGMA)
    ps = get_posterior("gaussian").sample(m, obs, 4000, 1, np.random.default_rng(3))
    assert np.sort(ps.predictive.weights)[-2] > 0.05  # really a mixture
    rng = np.random.default_rng(0)
    U_exact = get_acquisition("bald", estimator="exact")(ps, rng)
    U_acc = get_acquisition("bald", estimator="accurate")(ps, rng)
    np.testing.assert_allclose(U_acc, U_exact, atol=0.05)


def test_accurate_quadrature_against_brute_force():
    """Two-cluster and spread draws: the windowed quadrature equals a dense 20k-point
    trapezoid of the same mixtures to 1e-4 nats."""
    rng = np.random.default_rng(4)
    S, T, n = 8, 4, 3
    field = np.stack(
        [
            rng.choice([0.0, 1.0], size=(S, T)),
            rng.normal(0.3, 0.5, (S, 1)) + rng.normal(0, 0.03, (S, T)),
            np.full((S, T), 0.7) + rng.normal(0, 0.001, (S, T)),
        ],
        axis=-1,
    )
    H_tot, H_in = two_level_entropies(field, SIGMA)
    for i in range(n):
        c = field[..., i]

        def brute(centres):
            g = np.linspace(centres.min() - 12 * SIGMA, centres.max() + 12 * SIGMA, 20_001)
            p = norm.pdf(g[:, None], centres[None], SIGMA).mean(axis=1)
            return -np.trapezoid(xlogy(p, p), g)

        assert H_tot[i] == pytest.approx(brute(c.ravel()), abs=1e-4)
        assert H_in[i] == pytest.approx(np.mean([brute(c[s]) for s in range(S)]), abs=1e-4)


def test_mixture_entropy_of_one_gaussian():
    var = np.array([[1e-4, 0.04, 2.0]])
    H = mixture_entropy(np.ones(1), np.zeros((1, 3)), var)
    np.testing.assert_allclose(H, 0.5 * np.log(2 * np.pi * np.e * var[0]), atol=1e-6)


@pytest.mark.parametrize("estimator", ["accurate", "fast"])
def test_bald_nonnegative_and_zero_where_draws_agree(estimator):
    rng = np.random.default_rng(5)
    field = rng.normal(0, 0.1, (16, 8, 40)) + rng.normal(0, 0.5, (16, 1, 40))
    field[:, :, :5] = 0.3  # every draw agrees here
    field[:, :, 5:10] = rng.normal(0, 0.2, (1, 8, 5))  # source draws change nothing here
    U = get_acquisition("bald", estimator=estimator)(_samples(field), rng)
    assert np.all(U >= 0)
    assert np.all(U[:5] == 0.0)
    np.testing.assert_allclose(U[5:10], 0.0, atol=1e-4)  # first term == second term
    assert np.all(U[10:] > 0.1)


def test_exact_bald_zero_where_the_predictive_is_certain():
    from infotaxis_bench.models.exact import NodalPredictive

    mean = np.zeros((2, 6))
    mean[1, 3:] = 0.5
    var = np.zeros((2, 6))
    var[:, 4:] = 0.01
    pred = NodalPredictive(np.array([0.5, 0.5]), mean, var, SIGMA, np.arange(2))
    ps = PosteriorSamples(np.zeros((2, 6)), np.zeros((2, 1, 6)), SIGMA, predictive=pred)
    U = get_acquisition("bald", estimator="exact")(ps, np.random.default_rng(0))
    assert np.all(U[:3] == 0.0)
    # two well-separated equal-weight point hypotheses: one bit, log 2 nats
    assert U[3] == pytest.approx(np.log(2), abs=1e-6)
    assert np.all(U[4:] > U[3])


def test_variance_is_the_spread_of_all_draws():
    rng = np.random.default_rng(6)
    field = rng.normal(0, 1, (5, 3, 20))
    field[:, :, 0] = 1.0
    ps = _samples(field)
    sd = get_acquisition("variance")(ps, rng)
    np.testing.assert_allclose(sd, field.reshape(15, 20).std(0))
    assert sd[0] == 0.0
    v = get_acquisition("variance", statistic="var")(ps, rng)
    np.testing.assert_allclose(v, sd**2)


def test_random_is_uniform_over_nodes():
    field = np.zeros((2, 1, 10))
    rng = np.random.default_rng(7)
    acq = get_acquisition("random")
    best = [int(np.argmax(acq(_samples(field), rng))) for _ in range(2000)]
    picks = np.bincount(best, minlength=10)
    assert picks.min() > 150  # expected 200 per node


class _Surrogate:
    def __init__(self, name, fwd):
        self.name, self.has_forward_model = name, fwd


def test_bald_refuses_a_surrogate_without_forward_model():
    with pytest.raises(UserInputError) as e:
        check_compatible(get_acquisition("bald"), _Surrogate("transformer", False))
    assert str(e.value) == (
        "acquisition 'bald' needs a forward model G(f); surrogate 'transformer' has none — use "
        "'variance' or 'random', or a surrogate with a forward model"
    )
    assert "needs a forward model" in ERR_NEEDS_FORWARD_MODEL
    check_compatible("bald", _Surrogate("cnwf", True))
    check_compatible("variance", _Surrogate("transformer", False))


def test_bald_errors():
    with pytest.raises(UserInputError, match="needs a closed-form predictive"):
        get_acquisition("bald", estimator="exact")(_samples(np.zeros((2, 1, 3))), None)
    with pytest.raises(UserInputError, match="unknown BALD estimator 'slow'; known: auto"):
        get_acquisition("bald", estimator="slow")
    with pytest.raises(UserInputError, match="grid_step"):
        get_acquisition("bald", grid_step=-1.0)


@pytest.mark.parametrize("sigma", [0.02, 1e-7])
def test_entropy_of_well_separated_components(sigma):
    """C equal-weight components far apart: H = log C + 0.5 log(2 pi e sigma^2), also when the
    spread is 1e7 sigma for the sample estimator (its grid then keeps only the occupied
    points, so memory and time stay small)."""
    centres = np.array([[0.0, 1.0, 2.0, 3.5]])
    H = two_level_entropies(centres[None].transpose(0, 2, 1).reshape(1, 4, 1), sigma)[0]
    expected = np.log(4) + 0.5 * np.log(2 * np.pi * np.e * sigma**2)
    assert H[0] == pytest.approx(expected, abs=1e-4)
    if sigma > 1e-3:  # the closed-form path grids densely at sigma spacing: keep it small
        Hx = mixture_entropy(np.full(4, 0.25), centres.T, np.full((4, 1), sigma**2))
        assert Hx[0] == pytest.approx(expected, abs=1e-4)
