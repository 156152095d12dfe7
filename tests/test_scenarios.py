"""Scenarios: registry, instances (sources, sensing) and the hallway's outlet flows."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import TINY_H

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry import HALLWAY_OUTLETS
from infotaxis_bench.physics import mean_speed, stokes
from infotaxis_bench.scenarios import Hallway, available_scenarios, get_scenario, hallway
from infotaxis_bench.scenarios import flows as flow_cache


@pytest.fixture(scope="module")
def tiny_hallway() -> Hallway:
    return get_scenario("hallway", h=TINY_H["hallway"])


@pytest.fixture(scope="module", params=["circle", "hallway"])
def scenario(request, tiny_hallway):
    if request.param == "hallway":
        return tiny_hallway
    return get_scenario("circle", h=TINY_H["circle"])


def test_registry_lists_both_scenarios():
    assert {"circle", "hallway"} <= set(available_scenarios())
    assert isinstance(get_scenario("hallway", h=TINY_H["hallway"]), Hallway)


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(
        UserInputError, match=r"unknown scenario 'hallwya'; known: .*circle, hallway"
    ):
        get_scenario("hallwya")


def test_bad_scenario_parameters_refused():
    with pytest.raises(UserInputError, match="max_sources"):
        get_scenario("circle", h=TINY_H["circle"], max_sources=6)
    with pytest.raises(UserInputError, match="Peclet"):
        get_scenario("circle", h=TINY_H["circle"], pe=-1.0)
    with pytest.raises(UserInputError, match="sigma"):
        get_scenario("circle", h=TINY_H["circle"], sigma=-0.1)


def test_instances(scenario):
    rng = np.random.default_rng(7)
    domain = scenario.domain
    counts = set()
    for _ in range(12):
        inst = scenario.sample(rng)
        k = len(inst.source_xy)
        counts.add(k)
        assert 1 <= k <= 5 and inst.amplitudes.shape == (k,)
        assert inst.f.shape == inst.u.shape == (domain.n,)
        assert inst.velocity.shape == (domain.n, 2)
        # f is a density
        assert domain.weights @ inst.f == pytest.approx(1.0, rel=1e-12)
        assert np.all(inst.f >= 0)
        # sources inside, at a margin (one width) from the walls
        assert domain.contains(inst.source_xy).all()
        assert np.all(domain.distance_to_boundary(inst.source_xy) >= scenario.width - 1e-12)
        assert np.all(inst.u[domain.boundary] == 0.0) and np.all(np.isfinite(inst.u))
        # f is the normalised sum of the drawn bumps a_k exp(-|x - c_k|^2 / (2 w^2))
        d2 = np.sum((domain.points[:, None] - inst.source_xy[None]) ** 2, -1)
        bumps = np.exp(-d2 / (2 * scenario.width**2)) @ inst.amplitudes
        np.testing.assert_allclose(inst.f, bumps / (domain.weights @ bumps), rtol=1e-12)
        # u solves the P1 system of its own flow: (K / Pe + C(v)) u = M f on interior rows
        A = domain.space.K / scenario.pe + domain.space.advection(inst.velocity)
        r = (A @ inst.u - domain.space.M @ inst.f)[~domain.boundary]
        assert np.abs(r).max() < 1e-10 * np.abs(domain.space.M @ inst.f).max()
    assert len(counts) > 1


def test_source_count_and_centres_are_uniform(tiny_circle):
    """The prior: k ~ U{1..max_sources}, centres uniform over the points at least one width
    from the wall (on the unit disk: a disk of radius 1 - w, so each quadrant holds 1/4 of
    them and the disk of radius (1 - w) / 2 a quarter)."""
    from infotaxis_bench.scenarios.sources import sample_source_params

    dom, w = tiny_circle.domain, tiny_circle.width
    rng = np.random.default_rng(0)
    draws = [sample_source_params(dom, rng, 5, w, (0.5, 1.5)) for _ in range(1000)]
    counts = np.bincount([len(a) for _, a in draws], minlength=6)
    assert counts[0] == 0 and np.all(np.abs(counts[1:] - 200) < 50), counts  # sd 12.6
    amps = np.concatenate([a for _, a in draws])
    assert amps.min() >= 0.5 and amps.max() <= 1.5 and abs(amps.mean() - 1.0) < 0.02
    c = np.concatenate([xy for xy, _ in draws])  # about 3000 centres
    quadrant = (c[:, 0] > 0).astype(int) + 2 * (c[:, 1] > 0)
    share = np.bincount(quadrant, minlength=4) / len(c)
    assert np.all(np.abs(share - 0.25) < 0.04), share  # sd 0.008
    r_max = np.sqrt(np.sum(dom.points**2, 1)).max() - w  # the polygon's inradius is a bit less
    inner = np.mean(np.sqrt(np.sum(c**2, 1)) < r_max / 2)
    assert inner == pytest.approx(0.25, abs=0.04)


def test_exact_number_of_sources(scenario, rng):
    assert len(scenario.sample(rng, n_sources=4).source_xy) == 4
    with pytest.raises(UserInputError, match="n_sources"):
        scenario.sample(rng, n_sources=6)


def test_same_seed_same_instance(scenario):
    a = scenario.sample(np.random.default_rng(11))
    b = scenario.sample(np.random.default_rng(11))
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.source_xy, b.source_xy)


def test_sensing_at_points(scenario, rng):
    inst = scenario.sample(rng)
    x = inst.source_xy
    clean = inst.sense(x, rng, sigma=0.0)
    np.testing.assert_allclose(clean, scenario.domain.interpolate(inst.u, x))
    np.testing.assert_allclose(
        inst.sense(scenario.domain.points, rng, sigma=0.0), inst.u, atol=1e-9
    )
    noisy = inst.sense(np.repeat(x[:1], 4000, axis=0), np.random.default_rng(0))
    assert noisy.std() == pytest.approx(inst.sigma, rel=0.05)
    assert noisy.mean() == pytest.approx(clean[0], abs=5 * inst.sigma / np.sqrt(4000))
    far = scenario.domain.points.max(0) + 1.0
    with pytest.raises(UserInputError, match="outside the domain"):
        inst.sense(far[None], rng)
    with pytest.raises(UserInputError, match="sigma"):
        inst.sense(x, rng, sigma=-1.0)


def test_circle_flow_is_unit_speed(rng):
    sc = get_scenario("circle", h=TINY_H["circle"])
    flow = sc.sample_flow(rng)
    theta = flow.params["theta"]
    assert 0 <= theta < 2 * np.pi
    # the velocity points along theta everywhere: v = (cos theta, sin theta)
    np.testing.assert_allclose(
        flow.velocity, np.tile([np.cos(theta), np.sin(theta)], (sc.domain.n, 1))
    )
    assert flow.direction == pytest.approx((np.cos(theta), np.sin(theta)))
    thetas = np.array([sc.sample_flow(rng).params["theta"] for _ in range(2000)])
    assert np.histogram(thetas, bins=4, range=(0, 2 * np.pi))[0].min() > 420  # U[0, 2 pi): 500
    hyp = sc.flow_hypotheses()
    assert len(hyp) == 36  # a grid of angles 10 degrees apart, from 0
    np.testing.assert_allclose([f.params["theta"] for f in hyp], np.arange(36) * np.pi / 18)
    np.testing.assert_allclose(hyp[9].direction, (0.0, 1.0), atol=1e-15)


# ---- hallway ---------------------------------------------------------------------------------
def test_hallway_outlet_subsets_are_non_empty_and_uniform(tiny_hallway):
    rng = np.random.default_rng(5)
    codes = []
    for _ in range(630):
        mask = tiny_hallway.sample_flow(rng).params["open_outlets"]
        assert mask.dtype == bool and mask.shape == (6,) and mask.any()
        codes.append(int(mask @ (1 << np.arange(6))))
    hist = np.bincount(codes, minlength=64)
    assert hist[0] == 0 and np.all(hist[1:] > 0)  # every one of the 63 subsets occurs
    assert hist[1:].max() < 30  # expected 10 each


def test_hallway_flow_hypotheses(tiny_hallway):
    flows = tiny_hallway.flow_hypotheses()
    masks = np.array([f.params["open_outlets"] for f in flows])
    assert masks.shape == (63, 6) and masks.any(axis=1).all()
    # hypothesis i is outlet set code i + 1 (bit j opens outlet_j): the order the SMC flow
    # move and the stored `open_outlets` codes rely on
    np.testing.assert_array_equal(masks @ (1 << np.arange(6)), np.arange(1, 64))
    np.testing.assert_array_equal(hallway.outlet_mask(5), [True, False, True, False, False, False])
    domain = tiny_hallway.domain
    wall_nodes = np.unique(domain.edge_groups["wall"])
    for f in flows[::10]:
        assert mean_speed(domain.weights, f.velocity) == pytest.approx(1.0, rel=1e-10)
        np.testing.assert_array_equal(f.velocity[wall_nodes], 0.0)
        for name, is_open in zip(HALLWAY_OUTLETS, f.params["open_outlets"], strict=True):
            nodes = np.unique(domain.edge_groups[name])
            speed = np.linalg.norm(f.velocity[nodes], axis=1)
            assert (speed.max() > 0) == bool(is_open)
    # cached in memory: the same array every time, and read-only
    again = tiny_hallway.flow(flows[4].params["open_outlets"])
    assert again.velocity is flows[4].velocity
    assert not again.velocity.flags.writeable


def test_hallway_bad_outlet_sets_refused(tiny_hallway):
    with pytest.raises(UserInputError, match="at least one outlet"):
        tiny_hallway.flow(np.zeros(6, dtype=bool))
    with pytest.raises(UserInputError, match=r"shape \(6,\)"):
        tiny_hallway.flow(np.ones(5, dtype=bool))
    with pytest.raises(UserInputError, match="1..63"):
        hallway.outlet_mask(64)


def test_hallway_cached_matrix_gives_the_plain_solution(tiny_hallway, rng):
    inst = tiny_hallway.sample(rng)
    plain = tiny_hallway.solver.solve(inst.f, np.array(inst.velocity))
    np.testing.assert_allclose(inst.u, plain, atol=1e-12)


def test_hallway_flow_cache_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    sc = get_scenario("hallway", h=TINY_H["hallway"])
    mask = np.array([True, False, True, False, False, True])
    v = np.array(sc.velocity(mask))
    assert len(list((tmp_path / "flows").glob(f"hallway-{sc.domain.hash}-101001-*.npz"))) == 1
    # a fresh process (empty memory cache) reads it back without recomputing
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    monkeypatch.setattr(stokes, "stokes_velocity", _must_not_be_called)
    np.testing.assert_array_equal(sc.velocity(mask), v)


def _must_not_be_called(*args, **kwargs):
    raise AssertionError("the flow should have come from the disk cache")


@pytest.mark.parametrize("damage", ["garbage", "wrong_shape", "wrong_speed"])
def test_corrupt_flow_cache_is_rebuilt(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    sc = get_scenario("hallway", h=TINY_H["hallway"])
    mask = np.array([False, True, False, False, True, False])
    v = np.array(sc.velocity(mask))
    (path,) = (tmp_path / "flows").glob("hallway-*.npz")
    if damage == "garbage":
        path.write_bytes(b"\x00" * 10)
    else:
        bad = v[:-1] if damage == "wrong_shape" else 2 * v
        from infotaxis_bench.paths import save_checked_npz  # a true checksum: the checks still bite

        save_checked_npz(
            path, {"velocity": bad, "mesh_hash": np.array(sc.domain.hash), "open_outlets": mask}
        )
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    with pytest.warns(UserWarning, match="flow cache .* is corrupt"):
        rebuilt = sc.velocity(mask)
    np.testing.assert_allclose(rebuilt, v, atol=1e-12)
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(sc.velocity(mask), v, atol=1e-12)
