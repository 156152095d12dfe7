"""P1 assembly and the advection-diffusion solver: element matrices, rates, conservation."""

from __future__ import annotations

import numpy as np
import pytest
from _meshes import fitted_rate, p1_errors, rectangle

from infotaxis_bench.errors import SolverError
from infotaxis_bench.geometry import Domain
from infotaxis_bench.physics import AdvectionDiffusion, CellGeometry, P1Space, advection_diffusion

PE = 10.0


def test_element_matrices_of_one_triangle():
    """Right triangle with legs 2 and 1: textbook P1 mass and stiffness."""
    space = P1Space(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]]), np.array([[0, 1, 2]]))
    area = 1.0
    M = area / 12 * np.array([[2, 1, 1], [1, 2, 1], [1, 1, 2]])
    # K_ij = area * grad phi_i . grad phi_j, grads (-1/2, -1), (1/2, 0), (0, 1)
    g = np.array([[-0.5, -1.0], [0.5, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(space.M.toarray(), M, atol=1e-15)
    np.testing.assert_allclose(space.K.toarray(), area * g @ g.T, atol=1e-15)
    np.testing.assert_allclose(space.lumped, [1 / 3] * 3)
    # C_ij = int phi_i v . grad phi_j = area/3 * (v . grad phi_j) for constant v
    v = np.array([0.3, -0.7])
    C = np.outer(np.full(3, area / 3), g @ v)
    np.testing.assert_allclose(space.constant_advection(tuple(v)).toarray(), C, atol=1e-15)
    np.testing.assert_allclose(space.advection(np.tile(v, (3, 1))).toarray(), C, atol=1e-15)


def test_clockwise_cells_refused():
    with pytest.raises(ValueError, match="counter-clockwise"):
        CellGeometry.of(np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]]), np.array([[0, 1, 2]]))


def test_constant_and_nodal_advection_agree():
    points, triangles, _ = rectangle(5, 4, jitter=0.2)
    space = P1Space(points, triangles)
    d = (np.cos(1.1), np.sin(1.1))
    nodal = space.advection(np.tile(d, (space.n, 1)))
    assert abs(nodal - space.constant_advection(d)).max() < 1e-14


# ---- manufactured solution on the (polygonal) unit disk --------------------------------------
# u = (1 - x^2 - y^2)(1 + x y) vanishes at every boundary vertex of the gmsh disk meshes.
def _u(x):
    X, Y = x[..., 0], x[..., 1]
    return (1 - X**2 - Y**2) * (1 + X * Y)


def _grad_u(x):
    X, Y = x[..., 0], x[..., 1]
    a, b = 1 - X**2 - Y**2, 1 + X * Y
    return np.stack([-2 * X * b + a * Y, -2 * Y * b + a * X], axis=-1)


def _source(x, v):
    """f = -(1/Pe) Lap u + v . grad u, with Lap u = -4 - 12 x y."""
    return (4 + 12 * x[..., 0] * x[..., 1]) / PE + np.sum(v * _grad_u(x), axis=-1)


@pytest.mark.parametrize("flow", ["constant", "rotation"])
def test_manufactured_solution_rates(flow):
    """Fitted rates of the P1 error on refined unstructured disk meshes: L2 ~ 2, H1 ~ 1."""
    hs, errors = [], []
    for h in (0.2, 0.14, 0.1, 0.07):
        domain = Domain.build("circle", h)
        x = domain.points
        solver = AdvectionDiffusion(domain.space, domain.boundary, PE)
        if flow == "constant":
            d = (0.6, 0.8)
            u = solver.solve(_source(x, np.array(d)), direction=d)
        else:  # solid-body rotation: a non-constant divergence-free nodal velocity
            v = 0.8 * np.column_stack([-x[:, 1], x[:, 0]])
            u = solver.solve(_source(x, v), v)
        h, l2, h1 = p1_errors(domain, u, _u, _grad_u)
        hs.append(h)
        errors.append([l2, h1])
    errors = np.array(errors)
    assert fitted_rate(hs, errors[:, 0]) == pytest.approx(2.0, abs=0.25)
    assert fitted_rate(hs, errors[:, 1]) == pytest.approx(1.0, abs=0.2)


# ---- discrete conservation ------------------------------------------------------------------
@pytest.mark.parametrize("flow", ["constant", "rotation"])
def test_boundary_outflow_balances_source(tiny_circle, rng, flow):
    """With g = 0 and a divergence-free velocity, what leaves through the boundary (diffusive
    plus advective flux, from the residual of the Dirichlet rows) equals int f."""
    inst = tiny_circle.sample(rng)
    solver, domain = tiny_circle.solver, tiny_circle.domain
    assert domain.weights @ inst.f == pytest.approx(1.0, rel=1e-12)
    if flow == "constant":
        u = inst.u
        out = solver.boundary_outflow(u, inst.f, direction=inst.flow.direction)
    else:
        x = domain.points
        v = np.column_stack([-x[:, 1], x[:, 0]])
        u = solver.solve(inst.f, v)
        out = solver.boundary_outflow(u, inst.f, velocity=v)
    assert out == pytest.approx(1.0, abs=1e-11)
    assert np.all(u[domain.boundary] == 0.0)


def test_batched_solve_matches_single(tiny_circle, rng):
    insts = [tiny_circle.sample(rng) for _ in range(3)]
    d = insts[0].flow.direction
    F = np.stack([i.f for i in insts])
    U = tiny_circle.solver.solve(F, direction=d)
    assert U.shape == F.shape
    for k in range(3):
        np.testing.assert_allclose(U[k], tiny_circle.solver.solve(F[k], direction=d), atol=1e-13)


def test_dirichlet_data_is_imposed(tiny_circle):
    """u = g on the boundary; with f = 0 and g = 1 the solution is u = 1 (constants are in P1
    and are annihilated by diffusion and advection)."""
    n = tiny_circle.domain.n
    u = tiny_circle.solver.solve(np.zeros(n), direction=(1.0, 0.0), g=1.0)
    np.testing.assert_allclose(u, 1.0, atol=1e-12)


def test_solver_errors(tiny_circle, monkeypatch):
    space, boundary = tiny_circle.domain.space, tiny_circle.domain.boundary
    with pytest.raises(ValueError, match="Peclet"):
        AdvectionDiffusion(space, boundary, pe=0.0)
    with pytest.raises(ValueError, match="velocity must have shape"):
        space.advection(np.zeros((3, 2)))
    monkeypatch.setattr(advection_diffusion, "RESIDUAL_TOL", -1.0)
    with pytest.raises(SolverError, match="did not converge"):
        tiny_circle.solver.solve(np.ones(space.n), direction=(1.0, 0.0))
