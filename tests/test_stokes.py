"""Taylor-Hood Stokes: exactness on Poiseuille flow, convergence rates, hallway flows."""

from __future__ import annotations

import numpy as np
import pytest
from _meshes import fitted_rate, rectangle

from infotaxis_bench.errors import SolverError, UserInputError
from infotaxis_bench.geometry import HALLWAY_INLETS, HALLWAY_OUTLETS, Domain
from infotaxis_bench.physics import stokes
from infotaxis_bench.physics.fem import reference_tabulation
from infotaxis_bench.physics.stokes import (
    TaylorHoodSpace,
    mean_speed,
    parabolic_inflow,
    solve_stokes,
    stokes_flow,
    stokes_velocity,
)

PI = np.pi


def _channel(length=3.0, nx=12, ny=4, jitter=0.2):
    points, triangles, groups = rectangle(nx, ny, length, 1.0, jitter=jitter, seed=3)
    space = TaylorHoodSpace(points, triangles)
    walls = space.edge_dofs(np.vstack([groups["bottom"], groups["top"]]))
    in_dofs, in_vals = parabolic_inflow(space, groups["left"])
    dofs = np.concatenate([walls, in_dofs])
    values = np.concatenate([np.zeros((len(walls), 2)), in_vals])
    return space, dofs, values


def test_p2_dof_numbering():
    points, triangles, _ = rectangle(3, 2)
    space = TaylorHoodSpace(points, triangles)
    # Euler: V - E + F = 1 for a disk-like mesh
    assert space.n - space.ne + len(triangles) == 1
    assert space.N2 == space.n + space.ne
    # local dof 3 + k is the midpoint of local edge (1,2), (0,2), (0,1)
    p = points[triangles]
    mid = np.stack([p[:, [1, 2]].mean(1), p[:, [0, 2]].mean(1), p[:, [0, 1]].mean(1)], axis=1)
    np.testing.assert_allclose(space.dof_points[space.dofs[:, 3:]], mid)
    np.testing.assert_array_equal(space.dofs[:, :3], triangles)
    assert len(space.boundary_edge_ids) == 2 * (3 + 2)


def test_poiseuille_reproduced_to_round_off():
    """Parabolic inflow, no-slip walls, do-nothing outlet: u = 4y(1-y), p = 8(L-x)."""
    length = 3.0
    space, dofs, values = _channel(length)
    sol = solve_stokes(space, dofs, values)
    x = space.dof_points
    exact = np.column_stack([4 * x[:, 1] * (1 - x[:, 1]), np.zeros(len(x))])
    np.testing.assert_allclose(sol.velocity, exact, atol=1e-11)
    np.testing.assert_allclose(sol.pressure, 8 * (length - space.points[:, 0]), atol=1e-10)
    assert sol.residual < 1e-12


def _mms_velocity(x):
    X, Y = x[..., 0], x[..., 1]
    return np.stack(
        [
            PI * np.sin(PI * X) ** 2 * np.sin(2 * PI * Y),
            -PI * np.sin(2 * PI * X) * np.sin(PI * Y) ** 2,
        ],
        axis=-1,
    )


def _mms_gradient(x):
    X, Y = x[..., 0], x[..., 1]
    g = np.empty(x.shape[:-1] + (2, 2))
    g[..., 0, 0] = PI**2 * np.sin(2 * PI * X) * np.sin(2 * PI * Y)
    g[..., 0, 1] = 2 * PI**2 * np.sin(PI * X) ** 2 * np.cos(2 * PI * Y)
    g[..., 1, 0] = -2 * PI**2 * np.cos(2 * PI * X) * np.sin(PI * Y) ** 2
    g[..., 1, 1] = -g[..., 0, 0]
    return g


def _mms_pressure(x):
    return np.cos(PI * x[..., 0]) * np.cos(PI * x[..., 1])  # zero mean on the unit square


def _mms_force(x):
    """b = -Lap u + grad p for the manufactured pair above."""
    X, Y = x[..., 0], x[..., 1]
    return np.stack(
        [
            -2 * PI**3 * np.sin(2 * PI * Y) * (2 * np.cos(2 * PI * X) - 1)
            - PI * np.sin(PI * X) * np.cos(PI * Y),
            2 * PI**3 * np.sin(2 * PI * X) * (2 * np.cos(2 * PI * Y) - 1)
            - PI * np.cos(PI * X) * np.sin(PI * Y),
        ],
        axis=-1,
    )


def test_manufactured_solution_converges_at_taylor_hood_rates():
    hs, errors = [], []
    for n in (6, 12, 24, 48):
        points, triangles, _ = rectangle(n, n, jitter=0.3, seed=n)
        space = TaylorHoodSpace(points, triangles)
        sol = solve_stokes(space, space.boundary_dofs, 0.0, body_force=_mms_force)
        xq, dx = space.quadrature(8)
        v, gv = space.evaluate(sol.velocity, 8)
        _, psi, _ = reference_tabulation(1, 8)
        p = np.einsum("qa,ca->cq", psi, sol.pressure[triangles])
        hs.append(1.0 / n)
        errors.append(
            [
                np.sqrt(np.sum(dx[..., None] * (v - _mms_velocity(xq)) ** 2)),
                np.sqrt(np.sum(dx[..., None, None] * (gv - _mms_gradient(xq)) ** 2)),
                np.sqrt(np.sum(dx * (p - _mms_pressure(xq)) ** 2)),
            ]
        )
    errors = np.array(errors)
    rates = [fitted_rate(hs, errors[:, k]) for k in range(3)]
    assert rates[0] == pytest.approx(3.0, abs=0.3), rates
    assert rates[1] == pytest.approx(2.0, abs=0.3), rates
    assert rates[2] == pytest.approx(2.0, abs=0.3), rates
    assert errors[-1, 0] < 1e-3


@pytest.fixture(scope="module")
def hallway_flows():
    """Three outlets open, on three tiny meshes (coarse to fine)."""
    out = {}
    for h in (0.35, 0.25, 0.18):
        domain = Domain.build("hallway", h)
        out[h] = (domain, stokes_flow(domain, HALLWAY_INLETS, ["outlet_1", "outlet_3", "outlet_4"]))
    return out


def test_hallway_divergence_small_and_decreasing(hallway_flows):
    rel = []
    for _domain, sol in hallway_flows.values():
        Bx, By = sol.space.divergence
        # weakly divergence free: every P1 moment of div v vanishes to round-off
        moments = Bx @ sol.velocity[:, 0] + By @ sol.velocity[:, 1]
        assert np.abs(moments).max() < 1e-10 * np.abs(sol.velocity).max()
        div, grad = sol.space.divergence_norm(sol.velocity)
        rel.append(div / grad)
    assert rel[-1] < 0.15
    assert all(b < a for a, b in zip(rel, rel[1:], strict=False)), rel


def test_hallway_flow_boundary_conditions(hallway_flows):
    domain, sol = hallway_flows[0.25]
    space = sol.space
    np.testing.assert_allclose(mean_speed(domain.weights, sol.vertex_velocity), 1.0, rtol=1e-12)
    groups = domain.edge_groups
    closed = ["wall"] + [
        g for g in HALLWAY_OUTLETS if g not in ("outlet_1", "outlet_3", "outlet_4")
    ]
    for name in closed:
        np.testing.assert_array_equal(sol.velocity[space.edge_dofs(groups[name])], 0.0)
    fluxes = {}
    for name, edges in groups.items():
        # Simpson's rule is exact for the quadratic normal velocity on each edge
        a, b = domain.points[edges[:, 0]], domain.points[edges[:, 1]]
        mid = sol.velocity[space.n + space.edge_ids(edges)]
        vbar = (sol.velocity[edges[:, 0]] + 4 * mid + sol.velocity[edges[:, 1]]) / 6
        outward = -space.inward_normals(edges)
        fluxes[name] = float(
            np.sum(np.einsum("ed,ed->e", vbar, outward) * np.linalg.norm(b - a, axis=1))
        )
    assert fluxes["inlet_0"] < 0 and fluxes["inlet_1"] == pytest.approx(fluxes["inlet_0"])
    assert all(fluxes[g] > 0 for g in ("outlet_1", "outlet_3", "outlet_4"))
    assert sum(fluxes.values()) == pytest.approx(0.0, abs=1e-10)


def test_stokes_velocity_is_p2_vertex_values(hallway_flows):
    domain, sol = hallway_flows[0.35]
    v = stokes_velocity(domain, HALLWAY_INLETS, ["outlet_1", "outlet_3", "outlet_4"])
    assert v.shape == (domain.n, 2)
    np.testing.assert_allclose(v, sol.velocity[: domain.n], atol=1e-12)


def test_bad_boundary_groups_refused():
    domain = Domain.build("hallway", 0.35)
    with pytest.raises(UserInputError, match="known: .*outlet_0"):
        stokes_flow(domain, HALLWAY_INLETS, ["outlet_9"])
    with pytest.raises(UserInputError, match="at least one open outlet"):
        stokes_flow(domain, HALLWAY_INLETS, [])
    with pytest.raises(UserInputError, match="both as inlets and as outlets"):
        stokes_flow(domain, HALLWAY_INLETS, ["inlet_0"])


def test_unbalanced_closed_boundary_refused():
    """Inflow through a boundary with the outlet closed too: nowhere for the fluid to go."""
    space, dofs, values = _channel(nx=6, ny=3, jitter=0.0)
    _, _, groups = rectangle(6, 3, 3.0, 1.0)
    outlet = space.edge_dofs(groups["right"])
    all_dofs = np.concatenate([dofs, outlet])
    all_values = np.concatenate([values, np.zeros((len(outlet), 2))])
    with pytest.raises(UserInputError, match="net flux"):
        solve_stokes(space, all_dofs, all_values)


def test_large_residual_raises_solver_error(monkeypatch):
    space, dofs, values = _channel(nx=4, ny=2)
    monkeypatch.setattr(stokes, "RESIDUAL_TOL", -1.0)
    with pytest.raises(SolverError, match="did not converge"):
        solve_stokes(space, dofs, values)
