"""Controllers: gossip communication (Algorithm 2), waypoint batch rule, gradient ascent."""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.controllers import get_controller, greedy_sites
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry import Domain
from infotaxis_bench.sensing import Observations

SIGMA = 0.02


@pytest.fixture(scope="module")
def domain(tiny_circle):
    return tiny_circle.domain


def _start(domain, R, seed=0):
    rng = np.random.default_rng(seed)
    inner = np.flatnonzero(~domain.boundary)
    return domain.points[rng.choice(inner, R, replace=False)]


def _run(ctrl, domain, x0, K, seed=0, move=True):
    """K iterations with readings and utilities drawn from a generator of their own, so two
    controllers see the same inputs; returns the list of states after each share."""
    data = np.random.default_rng(100 + seed)
    rng = np.random.default_rng(seed)
    state = ctrl.init(x0, domain, rng)
    out = []
    for _ in range(K):
        readings = data.normal(size=state.n_robots)
        state = ctrl.share(state, readings, SIGMA, rng)
        out.append(state)
        if move:
            U = data.random((state.n_robots, domain.n))
            state = ctrl.move(state, U, domain, rng)
    return out


def _same(a: Observations, b: Observations) -> bool:
    return np.array_equal(a.x, b.x) and np.array_equal(a.d, b.d) and a.sigma == b.sigma


def test_gossip_with_infinite_radius_is_the_centralised_run(domain):
    x0 = _start(domain, 5)
    central = _run(get_controller("gradient_ascent", dt=0.15), domain, x0, 4)
    gossip = _run(get_controller("gossip", r_c=np.inf, dt=0.15), domain, x0, 4)
    for c, g in zip(central, gossip, strict=True):
        np.testing.assert_array_equal(c.positions, g.positions)
        hc, hg = get_controller("gradient_ascent").histories(c), g.histories
        assert all(h is hc[0] for h in hc)  # centralised: one shared history object
        assert all(_same(a, b) for a, b in zip(hc, hg, strict=True))
        assert len(hc[0]) == 5 * c.iteration


def test_gossip_with_zero_radius_keeps_only_own_readings(domain):
    ctrl = get_controller("gossip", r_c=0.0)
    states = _run(ctrl, domain, _start(domain, 4), 3)
    final = states[-1]
    for i, h in enumerate(ctrl.histories(final)):
        assert len(h) == 3
        assert ctrl.known_ids(final, i) == {(k, i) for k in range(3)}
    assert not final.comm.any()


def test_histories_only_grow(domain):
    ctrl = get_controller("gossip", r_c=0.6, drop_prob=0.3)
    states = _run(ctrl, domain, _start(domain, 6), 5)
    for before, after in zip(states[:-1], states[1:], strict=True):
        assert np.all(after.known[:, : before.known.shape[1]] >= before.known)
        for i in range(6):
            assert ctrl.known_ids(before, i) <= ctrl.known_ids(after, i)


def _line(R, spacing=0.2):
    return np.column_stack([np.linspace(-0.1 * (R - 1), 0.1 * (R - 1), R), np.zeros(R)])


def test_information_travels_one_hop_per_iteration(domain):
    """Robots on a line, neighbours only adjacent: robot 0's first reading reaches robot 1 in
    the round it is taken and then one more robot per round: after r rounds it is known to
    robots 0..r, never farther (single hop, synchronous, pre-round histories)."""
    R = 8
    ctrl = get_controller("gossip", r_c=0.25)
    states = _run(ctrl, domain, _line(R), R, move=False)
    for r, state in enumerate(states, start=1):
        holders = [i for i in range(R) if (0, 0) in ctrl.known_ids(state, i)]
        assert holders == list(range(min(r + 1, R)))
    frac = ctrl.knowledge_fraction(states[3], 4)  # after 4 rounds
    assert frac.shape == (R, 4)
    # lag 0 (iteration 3): own + 2 neighbours (1 at the ends) of 8 readings
    np.testing.assert_allclose(frac[:, 3], [2 / 8] + [3 / 8] * 6 + [2 / 8])
    # robot 0 holds iteration k's readings of robots 0..(4 - k): 5/8, 4/8, 3/8, 2/8
    np.testing.assert_allclose(frac[0], [5 / 8, 4 / 8, 3 / 8, 2 / 8])
    assert np.all(np.diff(frac[0]) <= 0)  # older iterations are better known


def test_knowledge_fraction_centralised_and_not_yet_run(domain):
    ctrl = get_controller("global_waypoint")
    final = _run(ctrl, domain, _start(domain, 3), 2)[-1]
    frac = ctrl.knowledge_fraction(final, 4)
    np.testing.assert_array_equal(frac[:, :2], 1.0)
    assert np.all(np.isnan(frac[:, 2:]))


def test_message_loss(domain):
    x0 = _line(6)
    lost = _run(get_controller("gossip", r_c=0.25, drop_prob=1.0), domain, x0, 3, move=False)
    for h in lost[-1].histories:
        assert len(h) == 3  # every message lost: own readings only
    half = _run(get_controller("gossip", r_c=10.0, drop_prob=0.5), domain, _start(domain, 20), 1)
    frac = half[0].comm.sum() / (20 * 19)
    assert 0.4 < frac < 0.6
    # deterministic for a seed
    again = _run(get_controller("gossip", r_c=10.0, drop_prob=0.5), domain, _start(domain, 20), 1)
    np.testing.assert_array_equal(half[0].comm, again[0].comm)


def test_failed_robots_stop_sensing_communicating_and_moving(domain):
    ctrl = get_controller("gossip", r_c=np.inf, failed=(1,))
    x0 = _start(domain, 4)
    states = _run(ctrl, domain, x0, 3)
    final = states[-1]
    assert not final.alive[1]
    assert len(final.histories[1]) == 0
    assert all(len(final.histories[i]) == 3 * 3 for i in (0, 2, 3))
    assert not np.any(final.log_id[:, 1] == 1)
    np.testing.assert_array_equal(final.positions[1], x0[1])
    assert not final.comm[1].any() and not final.comm[:, 1].any()
    dead = _run(get_controller("gossip", failure_prob=1.0), domain, x0, 2)[-1]
    assert not dead.alive.any() and len(dead.log_d) == 0
    some = _run(get_controller("gossip", failure_prob=0.3), domain, _start(domain, 10), 4)
    alive = np.array([s.alive for s in some])
    assert np.all(alive[1:] <= alive[:-1])  # failures are permanent
    assert 0 < alive[-1].sum() < 10


def test_a_robot_failing_at_round_k_keeps_what_it_had_and_adds_nothing(domain):
    ctrl = get_controller("gossip", r_c=np.inf, failed=(1,), fail_at=2)
    x0 = _start(domain, 4)
    states = _run(ctrl, domain, x0, 4)
    assert [bool(s.alive[1]) for s in states] == [True, True, False, False]
    # its own readings of rounds 0 and 1 (and the team's, all-to-all) stay, frozen
    assert len(states[-1].histories[1]) == len(states[1].histories[1]) == 2 * 4
    assert np.sum(states[-1].log_id[:, 1] == 1) == 2  # it sensed twice, then never again
    assert all(len(states[-1].histories[i]) == 2 * 4 + 2 * 3 for i in (0, 2, 3))
    with pytest.raises(UserInputError, match="fail_at"):
        get_controller("gossip", failed=(1,), fail_at=-1)


def test_share_and_move_do_not_modify_the_state_passed_in(domain):
    ctrl = get_controller("gossip", r_c=0.5)
    rng = np.random.default_rng(0)
    s0 = ctrl.init(_start(domain, 3), domain, rng)
    x = s0.positions.copy()
    s1 = ctrl.share(s0, np.ones(3), SIGMA, rng)
    assert s0.iteration == 0 and s0.known.shape == (3, 0) and s1.iteration == 1
    ctrl.move(s1, rng.random(domain.n), domain, rng)
    np.testing.assert_array_equal(s0.positions, x)


# ---- waypoint -------------------------------------------------------------------------------
def test_waypoint_single_robot_goes_to_the_maximiser(domain):
    ctrl = get_controller("global_waypoint")
    rng = np.random.default_rng(0)
    state = ctrl.init(_start(domain, 1), domain, rng)
    U = rng.random(domain.n)
    new = ctrl.move(state, U, domain, rng)
    np.testing.assert_array_equal(new.positions[0], domain.points[np.argmax(U)])


def test_waypoint_exclusion_radius_spreads_the_team(domain):
    ctrl = get_controller("global_waypoint", exclusion_radius=0.5)
    rng = np.random.default_rng(1)
    state = ctrl.init(_start(domain, 4), domain, rng)
    U = np.exp(-np.sum(domain.points**2, axis=1) / 0.1)  # one sharp peak at the centre
    new = ctrl.move(state, U, domain, rng).positions
    d = np.linalg.norm(new[:, None] - new[None], axis=-1)
    assert d[np.triu_indices(4, 1)].min() > 0.5
    sites = greedy_sites(U[None].repeat(4, 0), domain.points, 0.5)
    assert {tuple(p) for p in new} == {tuple(p) for p in domain.points[sites]}
    assert np.argmax(U) in sites
    # without exclusion (radius 0) they still take distinct nodes, the four best
    ctrl0 = get_controller("global_waypoint", exclusion_radius=0.0)
    best = ctrl0.move(state, U, domain, rng).positions
    assert len({tuple(p) for p in best}) == 4
    assert {tuple(p) for p in best} == {tuple(p) for p in domain.points[np.argsort(U)[-4:]]}


def test_waypoint_falls_back_when_the_discs_cover_the_domain(domain):
    ctrl = get_controller("global_waypoint", exclusion_radius=10.0)
    rng = np.random.default_rng(2)
    state = ctrl.init(_start(domain, 3), domain, rng)
    U = rng.random(domain.n)
    new = ctrl.move(state, U, domain, rng).positions
    # the first site excludes every node; the others take the best not-yet-chosen nodes
    assert {tuple(p) for p in new} == {tuple(p) for p in domain.points[np.argsort(U)[-3:]]}


def test_fantasised_batch_picks_sites_from_recomputed_utilities(domain):
    ctrl = get_controller("global_waypoint", batch="fantasize", exclusion_radius=0.0)
    assert ctrl.wants_fantasies and not get_controller("global_waypoint").wants_fantasies
    rng = np.random.default_rng(3)
    state = ctrl.init(_start(domain, 3), domain, rng)
    U = np.exp(-np.sum(domain.points**2, axis=1) / 0.1)  # one peak at the centre
    calls = []

    def utility(picked):  # a fantasy at a node flattens the utility within 0.4 of it
        calls.append(picked)
        u = U.copy()
        for j in picked:
            u[np.linalg.norm(domain.points - domain.points[j], axis=1) < 0.4] = 0.0
        return u

    new = ctrl.move(state, utility, domain, rng).positions
    assert calls == [(), calls[1], calls[2]] and len(calls[2]) == 2  # one call per robot
    assert calls[1] == (int(np.argmax(U)),)
    d = np.linalg.norm(new[:, None] - new[None], axis=-1)
    assert d[np.triu_indices(3, 1)].min() >= 0.4  # spread by the fantasies, radius 0
    with pytest.raises(UserInputError, match="needs batch='fantasize'"):
        get_controller("global_waypoint").move(state, utility, domain, rng)
    with pytest.raises(UserInputError, match="unknown batch rule"):
        get_controller("global_waypoint", batch="kriging")


def test_conditioning_on_a_fantasised_reading_is_gaussian_conditioning():
    """Linear-Gaussian check: conditioning draws u ~ N(0, v) on the reading y = E[u] at a node
    leaves the mean and gives the variance v sigma^2 / (v + sigma^2) there."""
    from infotaxis_bench.posteriors.base import PosteriorSamples, condition_on_readings

    rng = np.random.default_rng(0)
    S, T, n, sigma, v = 4000, 1, 3, 0.5, 1.0
    field = rng.normal(0.0, np.sqrt(v), (S, T, n))
    exact = object()
    ps = PosteriorSamples(rng.random((S, n)), field, sigma, predictive=exact)
    assert condition_on_readings(ps, [], rng) is ps
    cond = condition_on_readings(ps, [1], rng)
    assert cond.field.shape == (S, T, n) and cond.source.shape == (S, n) and cond.predictive is None
    y = field[:, :, 1].mean()
    assert abs(cond.field[:, :, 1].mean() - y) < 0.05
    want = v * sigma**2 / (v + sigma**2)  # 0.2
    assert cond.field[:, :, 1].var() == pytest.approx(want, rel=0.1)
    # an independent node keeps its spread (resampling noise: ~1000 distinct draws kept)
    assert cond.field[:, :, 0].var() == pytest.approx(field[:, :, 0].var(), rel=0.2)
    # rows are whole draws: each conditioned source row is one of the original rows
    src = {tuple(r) for r in ps.source}
    assert all(tuple(r) in src for r in cond.source[:50])


# ---- gradient ascent -----------------------------------------------------------------------
def test_gradient_ascent_steps_dt_up_the_gradient(domain):
    ctrl = get_controller("gradient_ascent", dt=0.1)
    rng = np.random.default_rng(0)
    x0 = np.array([[0.0, 0.0], [-0.3, 0.2]])
    state = ctrl.init(x0, domain, rng)
    U = 2.0 * domain.points[:, 0] + domain.points[:, 1]  # linear: recovered gradient exact
    new = ctrl.move(state, U, domain, rng).positions
    step = np.array([2.0, 1.0]) / np.sqrt(5.0) * 0.1
    np.testing.assert_allclose(new, x0 + step, atol=1e-10)
    same = ctrl.move(state, np.full(domain.n, 3.0), domain, rng).positions  # flat: stay
    np.testing.assert_array_equal(same, x0)


def test_gradient_ascent_stops_at_the_wall(domain):
    ctrl = get_controller("gradient_ascent", dt=0.5)
    rng = np.random.default_rng(0)
    state = ctrl.init(np.array([[0.7, 0.0]]), domain, rng)
    new = ctrl.move(state, domain.points[:, 0], domain, rng).positions
    assert domain.contains(new).all()
    assert new[0, 0] > 0.9  # slid to the wall, not left behind


def test_gradient_ascent_does_not_tunnel_through_a_hallway_wall():
    """The wall between the east corridor (x < 4.5) and the south-east room (x > 4.7) is
    0.2 thick; a 0.6 step east from x = 4.4 would land inside the room."""
    dom = Domain.build("hallway", 0.35)
    ctrl = get_controller("gradient_ascent", dt=0.6)
    rng = np.random.default_rng(0)
    x0 = np.array([[4.4, 0.7]])
    assert dom.contains(x0 + [0.6, 0.0]).all()  # the naive step is "inside"
    state = ctrl.init(x0, dom, rng)
    new = ctrl.move(state, dom.points[:, 0], dom, rng).positions
    assert dom.contains(new).all()
    assert 4.4 < new[0, 0] <= 4.5 + 1e-9


def test_robots_with_the_same_readings_share_one_history_object(domain):
    """Two pairs of adjacent robots far apart: within a pair the histories are one object."""
    x0 = np.array([[-0.5, 0.0], [-0.45, 0.0], [0.5, 0.0], [0.55, 0.0]])
    final = _run(get_controller("gossip", r_c=0.1), domain, x0, 2, move=False)[-1]
    h = final.histories
    assert h[0] is h[1] and h[2] is h[3] and h[0] is not h[2]
    assert len(h[0]) == len(h[2]) == 4
