"""`register_posterior`, as `register_acquisition`: a posterior written from scratch (the one in
`examples/posterior_from_scratch.py`) registers under its name, draws `PosteriorSamples` of
the documented shapes, and a different class under the same name is refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models import load_surrogate
from infotaxis_bench.plugins import load_plugin_file
from infotaxis_bench.posteriors import (
    POSTERIORS,
    Posterior,
    get_posterior,
    register_posterior,
)
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "posterior_from_scratch.py"


@pytest.fixture
def from_scratch():
    names = set(POSTERIORS.names())
    ns = load_plugin_file(EXAMPLE)
    try:
        yield ns
    finally:
        for name in set(POSTERIORS.names()) - names:
            POSTERIORS.unregister(name)


def test_register_posterior_sets_the_name_and_refuses_another_class_under_it(from_scratch):
    cls = from_scratch["PriorResampling"]
    assert cls.name == "prior_resampling"
    assert POSTERIORS.get("prior_resampling") is cls

    class Other(Posterior):
        def sample(self, surrogate, obs, n_source, n_field, rng):
            raise NotImplementedError

    with pytest.raises(UserInputError, match="already registered"):
        register_posterior("prior_resampling")(Other)


def test_a_posterior_from_scratch_draws_the_documented_shapes(from_scratch):
    scenario = get_scenario("circle", h=0.2)
    surrogate = load_surrogate("exact", scenario)
    post = get_posterior("prior_resampling", n_prior=300)
    rng = np.random.default_rng(0)
    n = surrogate.domain.points.shape[0]
    x = surrogate.domain.points[:4]
    obs = Observations(x, np.full(4, 0.1), 0.05)
    draws = post.sample(surrogate, obs, 6, 3, rng)
    assert draws.source.shape == (6, n) and draws.field.shape == (6, 3, n)
    assert draws.sigma == 0.05
    assert np.array_equal(draws.field[:, 0], draws.field[:, 2])  # deterministic forward model
    with pytest.raises(UserInputError, match="n_prior must be a positive integer"):
        get_posterior("prior_resampling", n_prior=0)
