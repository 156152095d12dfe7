"""The `smc` posterior's memory measures give the same numbers: released column buffers come
back as the same floats, a branch from a released history draws what it drew resident, and
the forward map with a few SuperLU factorisations kept (the triangles of every flow, their
index arrays shared) gives the same tables and fields as with every one kept."""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.models import load_surrogate
from infotaxis_bench.models.responses import ResponseMap
from infotaxis_bench.posteriors import get_posterior
from infotaxis_bench.posteriors import smc as smc_mod
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations


@pytest.fixture(scope="module")
def smooth():
    return get_scenario("circle", h=0.2, width=0.3)


@pytest.fixture(scope="module")
def exact(smooth):
    return load_surrogate("exact", smooth, n_angles=4)


def _readings(sc, m, seed):
    rng = np.random.default_rng(seed)
    inst = sc.sample(rng, n_sources=2)
    dom = sc.domain
    x = rng.uniform(dom.points.min(0), dom.points.max(0), (6 * m + 20, 2))
    x = x[dom.contains(x)][:m]
    return Observations(x, inst.sense(x, rng), sc.sigma)


def _loop(exact, obs, budget, branch_at=None):
    """A closed loop of +3 readings from 6 to 18, then (optionally) a branch from the history
    of `branch_at` readings with the last 3 readings; returns the posterior, the kept
    histories' columns and every call's draws."""
    old = smc_mod._Columns.budget
    smc_mod._Columns.budget = budget
    try:
        post = get_posterior("smc", n_particles=32, n_moves=1, n_angles=12, counts=(1, 2))
        draws = []
        for m in range(6, 19, 3):
            o = Observations(obs.x[:m], obs.d[:m], obs.sigma)
            draws.append(post.sample(exact, o, 8, 1, np.random.default_rng(m)).source)
        if branch_at is not None:
            idx = np.r_[np.arange(branch_at), np.arange(len(obs) - 3, len(obs))]
            o = Observations(obs.x[idx], obs.d[idx], obs.sigma)
            draws.append(post.sample(exact, o, 8, 1, np.random.default_rng(99)).source)
        return post, draws
    finally:
        smc_mod._Columns.budget = old


def test_released_buffers_come_back_as_the_same_floats(smooth, exact):
    """With no budget the older buffers of a closed loop are released as soon as a newer one
    is in use; `restore` recomputes each by the calls that made its columns: the buffer and
    its prefix equal, bit for bit, what they held."""
    obs = _readings(smooth, 24, 3)
    kept, _ = _loop(exact, obs, None)
    held = {id(k.columns): k.columns for k in kept._kept.values()}
    assert len(held) >= 2  # the loop grew its buffer
    copies = {i: (c.buf.copy(), c.prefix.copy()) for i, c in held.items()}
    released = 0
    for i, c in held.items():
        c.release()
        released += c.buf is None
        c.restore()
        np.testing.assert_array_equal(c.buf, copies[i][0])
        np.testing.assert_array_equal(c.prefix, copies[i][1])
    assert released == len(held)


def test_a_branch_from_a_released_history_draws_what_it_drew_resident(smooth, exact):
    """Budget 0: every buffer but the one in use is released (the loop's older histories keep
    their particles only). A branch from an older history then restores its buffer; every
    draw, the branch's included, equals the draws with every buffer resident."""
    obs = _readings(smooth, 24, 5)
    post, lean = _loop(exact, obs, 0, branch_at=9)
    _, full = _loop(exact, obs, None, branch_at=9)
    for a, b in zip(lean, full, strict=True):
        np.testing.assert_array_equal(a, b)
    cols = [k.columns for k in post._kept.values()]
    assert any(c.restored for c in cols)  # the branch's base buffer came back
    newest = list(post._kept.values())[-1].columns
    assert all(c.buf is None for c in cols if c is not newest and not c.restored)
    assert any(c.buf is None for c in cols)


@pytest.mark.parametrize("name", ["circle", "hallway"])
def test_few_factorisations_kept_give_the_same_tables_and_fields(name):
    """`ResponseMap.kept_factors`: the tables (compiled solves on the triangles of every flow)
    and the exact field solves (SuperLU, a flow factorised again once evicted) are the same
    floats as with every factorisation kept; the flows' triangles share their index arrays."""
    sc = get_scenario(name, h={"circle": 0.2, "hallway": 0.35}[name])
    lean, full = ResponseMap(sc, n_angles=8), ResponseMap(sc, n_angles=8)
    lean.kept_factors, full.kept_factors = 2, None
    rng = np.random.default_rng(0)
    x = sc.domain.points[rng.choice(sc.domain.n, 4, replace=False)]
    np.testing.assert_array_equal(lean.table(x), full.table(x))
    assert len(lean._factors) <= 2 and len(full._factors) == full.n_flows
    S = 6
    c = rng.uniform(sc.domain.points.min(0), sc.domain.points.max(0), (S, 2, 2)) * 0.3
    b = np.full((S, 2), 0.5)
    src = full.sources(c, b)
    flow = rng.uniform(0, lean.n_flows, S) if not lean.continuous else rng.uniform(0, 6.28, S)
    if not lean.continuous:
        flow = np.floor(flow)
    np.testing.assert_array_equal(lean.fields(src, flow), full.fields(src, flow))
    tri = [lean._triangle(j) for j in range(lean.n_flows)]
    # no view of a SuperLU object is kept (a permutation's view kept it all alive)
    assert all(a.base is None for t in tri for a in t[:2])
    shared = sum(t[2].indices is tri[0][2].indices for t in tri)
    assert shared >= lean.n_flows // 2, shared
