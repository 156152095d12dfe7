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
    assert len(counts) > 1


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
    assert 0 <= flow.params["theta"] < 2 * np.pi
    np.testing.assert_allclose(np.linalg.norm(flow.velocity, axis=1), 1.0)
    assert len(sc.flow_hypotheses()) == 36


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
    assert len({tuple(m) for m in masks}) == 63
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
        np.savez(path, velocity=bad, mesh_hash=np.array(sc.domain.hash), open_outlets=mask)
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    with pytest.warns(UserWarning, match="flow cache .* is corrupt"):
        rebuilt = sc.velocity(mask)
    np.testing.assert_allclose(rebuilt, v, atol=1e-12)
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(sc.velocity(mask), v, atol=1e-12)
