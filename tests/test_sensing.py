"""Observations are immutable, finite, and carry a finite positive noise level."""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.sensing import Observations


def test_arrays_are_read_only_copies():
    x = np.array([[0.1, 0.2], [0.3, -0.1]])
    d = np.array([0.5, 0.7])
    obs = Observations(x, d)
    x[0, 0] = np.nan  # the caller's arrays change later: the observations do not
    d[1] = np.nan
    assert np.all(np.isfinite(obs.x)) and np.all(np.isfinite(obs.d))
    for a in (obs.x, obs.d):
        assert not a.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 1.0
    assert np.shares_memory(obs.x, obs.concat(obs).x) is False


def test_concat_and_empty_stay_read_only():
    obs = Observations.empty().concat(Observations([[0.0, 0.0]], [1.0]))
    assert len(obs) == 1 and not obs.x.flags.writeable and not obs.d.flags.writeable


def test_concat_appends_the_others_readings_in_order_and_keeps_sigma():
    """A history grows by `concat`: the first set's points and readings, then the other's,
    paired as given, at the first set's noise level."""
    a = Observations([[0.1, 0.2], [0.3, 0.4]], [1.0, 2.0], 0.05)
    b = Observations([[-0.5, 0.6]], [3.0], 0.05)
    ab = a.concat(b)
    np.testing.assert_array_equal(ab.x, [[0.1, 0.2], [0.3, 0.4], [-0.5, 0.6]])
    np.testing.assert_array_equal(ab.d, [1.0, 2.0, 3.0])
    assert ab.sigma == 0.05
    assert len(Observations.empty(0.05)) == 0 and Observations.empty(0.05).sigma == 0.05


@pytest.mark.parametrize("sigma", [np.inf, -np.inf, np.nan, 0.0, -0.1, "big", None])
def test_sigma_must_be_finite_and_positive(sigma):
    with pytest.raises(UserInputError, match="sigma must be positive and finite"):
        Observations([[0.0, 0.0]], [1.0], sigma)


@pytest.mark.parametrize(
    "x, d, message",
    [
        ([[0.0, np.nan]], [1.0], "NaN or infinite"),
        ([[0.0, 0.0]], [np.inf], "NaN or infinite"),
        ([[0.0, 0.0], [1.0, 1.0]], [1.0], "one reading per point"),
        ([["a", "b"]], [1.0], "as numbers"),
    ],
)
def test_bad_readings_are_refused(x, d, message):
    with pytest.raises(UserInputError, match=message):
        Observations(x, d)


def test_sigma_is_stored_as_a_float():
    assert type(Observations([[0.0, 0.0]], [1.0], np.float32(0.05)).sigma) is float
