"""The joint batch rule: joint mutual information of a batch of readings (BatchBALD)."""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.acquisitions.joint import joint_information, noise_draws
from infotaxis_bench.errors import UserInputError


def _independent_draws(rng):
    """Draws whose readings at node 0 and node 1 are independent (a product set); node 2 reads
    exactly what node 0 reads."""
    a, b = rng.normal(0, 0.3, 8), rng.normal(0, 0.3, 5)
    A, B = np.meshgrid(a, b, indexing="ij")
    return np.stack([A.ravel(), B.ravel(), A.ravel()], -1)[:, None, :]


def test_independent_sites_add_and_a_site_taken_twice_is_one_reading_at_half_the_variance():
    rng = np.random.default_rng(0)
    field, sigma = _independent_draws(rng), 0.1
    eps = noise_draws(field.shape[0], 3, 400, rng)
    one = joint_information(field, sigma, [], eps)
    two = joint_information(field, sigma, [0], eps)
    assert two[1] == pytest.approx(one[0] + one[1], rel=0.02)  # independent: they add
    # a copy (the same readings at another node, or the same node again) is worth one reading
    # of noise sigma / sqrt(2): the average of the two is sufficient
    half = joint_information(field, sigma / np.sqrt(2), [], eps)[0]
    assert two[0] == pytest.approx(half, rel=0.03) and two[2] == two[0]
    assert two[0] < one[0] + one[2] - 0.2  # far from adding


def test_one_site_is_bald_for_exact_draws():
    from infotaxis_bench.acquisitions import get_acquisition
    from infotaxis_bench.posteriors import PosteriorSamples

    rng = np.random.default_rng(1)
    field = rng.normal(0, 0.2, (32, 1, 6))
    eps = noise_draws(32, 1, 2000, rng)
    mc = joint_information(field, 0.05, [], eps)
    s = PosteriorSamples(np.zeros((32, 6)), field, 0.05)
    bald = get_acquisition("bald")(s, rng)
    np.testing.assert_allclose(mc, bald, rtol=0.03, atol=0.01)


def test_joint_batch_rule_runs_in_a_study_and_needs_bald(monkeypatch):
    """The study loop hands the controller the joint information: robot i's site is the best
    node of `joint_information(..., picked = sites of robots < i, ...)` outside the exclusion
    discs (without the rule the default exclusion batch also gives three distinct sites)."""
    from infotaxis_bench.acquisitions import joint
    from infotaxis_bench.studies import Arm, Study

    calls = []

    def spy(field, sigma, picked, eps):
        out = joint_information(field, sigma, picked, eps)
        calls.append((tuple(picked), out))
        return out

    monkeypatch.setattr(joint, "joint_information", spy)

    base = dict(
        name="joint",
        scenario="circle",
        scenario_kwargs={"h": 0.2},
        n_robots=3,
        n_iterations=1,
        n_trials=1,
        n_source=6,
        n_field=2,
        seed=2,
    )
    arm = Arm("joint", posterior="gaussian", controller_config={"batch": "joint"})
    ds = Study(arms=[arm], **base).run(progress=False)
    pos = ds["position"].isel(arm=0, trial=0, iteration=1).values
    assert len({tuple(p) for p in pos}) == 3 and np.isfinite(ds["w2"].values).all()
    assert [c[0][: len(c[0]) - 1] for c in calls[1:]] == [c[0] for c in calls[:-1]]
    assert [len(c[0]) for c in calls] == [0, 1, 2]  # one greedy step per robot
    first = int(np.argmax(calls[0][1]))  # nothing excluded yet: the joint maximiser
    assert calls[1][0] == (first,)
    from infotaxis_bench.controllers import get_controller
    from infotaxis_bench.scenarios import get_scenario

    domain = get_scenario("circle", h=0.2).domain
    points, radius = domain.points, get_controller("global_waypoint").config.radius(domain)
    sites = [*calls[2][0], None]
    free = np.ones(len(points), dtype=bool)
    for j in calls[2][0]:
        free &= np.sum((points - points[j]) ** 2, 1) > radius**2
    sites[2] = int(np.argmax(np.where(free, calls[2][1], -np.inf)))
    assert {tuple(p) for p in pos} == {tuple(points[j]) for j in sites}
    bad = Arm(
        "joint-var",
        posterior="gaussian",
        acquisition="variance",
        controller_config={"batch": "joint"},
    )
    with pytest.raises(UserInputError, match="needs acquisition 'bald'"):
        Study(arms=[bad], **base).run(progress=False)


@pytest.mark.parametrize("S,T", [(6, 1), (3, 4)])
def test_compiled_joint_information_matches_the_numpy_reference(S, T):
    """The compiled kernel (the default) against the numpy reference, with exact draws and
    with several field draws per source draw, an empty batch, one site and a site taken
    twice: equal to rounding. A bad `kernels` is refused."""
    rng = np.random.default_rng(4)
    field = rng.normal(0, 0.05, (S, T, 40))
    eps = noise_draws(S * T, 4, 12, rng)
    for picked in ([], [5], [5, 9, 9]):
        ref = joint_information(field, 0.02, picked, eps, kernels="numpy")
        got = joint_information(field, 0.02, picked, eps)
        assert np.abs(ref).max() > 0.1
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="kernels must be one of numba, numpy"):
        joint_information(field, 0.02, [], eps, kernels="cuda")
