"""Scenarios from a user's file (`scenarios/user.py`, `geometry/user_mesh.py`, `scenario check`).

Tiny meshes throughout: the lab example at h = 0.5 (about 200 nodes), a square with a hole.
Every test runs with a private cache folder, so "nothing cached on error" is checked by
listing it.
"""

from __future__ import annotations

import hashlib
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
from _meshes import fitted_rate, p1_errors

from infotaxis_bench import cli
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.physics import AdvectionDiffusion
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.scenarios.user import UserScenario, read_spec

LAB = Path(__file__).parents[1] / "examples" / "lab" / "lab.toml"
TINY = 0.5  # mesh size for the lab in these tests


@pytest.fixture
def cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(root))
    return root


def cached_files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


SQUARE = """
[geometry]
outer = [[0, 0], [2, 0], [2, 2], [0, 2]]
holes = [[[0.8, 0.8], [1.2, 0.8], [1.2, 1.2], [0.8, 1.2]]]
h = {h}
[boundary]
inlets = [3]
outlets = [1]
[sources]
width = 0.1
[flow]
family = "{family}"
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


# ---- parsing ---------------------------------------------------------------------------------
def test_the_example_parses_with_tags_by_index_and_by_endpoints(cache):
    spec = read_spec(LAB)
    assert spec.label == "lab" and spec.family == "stokes" and spec.count == (1, 3)
    # inlets = [10]; outlets = [[[8, 1], [8, 2]], 7]: the endpoint pair is segment 2
    assert spec.geometry.tags == {10: "inlet_0", 2: "outlet_0", 7: "outlet_1"}
    assert len(spec.geometry.holes) == 2 and spec.h == 0.2


def test_the_example_meshes_into_its_groups(cache):
    sc = get_scenario(str(LAB), h=TINY)
    assert isinstance(sc, UserScenario) and sc.flow_param == "open_outlets"
    dom = sc.domain
    assert sorted(dom.edge_groups) == ["inlet_0", "outlet_0", "outlet_1", "wall"]

    def length(name):
        e = dom.edge_groups[name]
        return np.linalg.norm(dom.points[e[:, 0]] - dom.points[e[:, 1]], axis=1).sum()

    for door in ("inlet_0", "outlet_0", "outlet_1"):
        assert length(door) == pytest.approx(1.0)
    assert length("wall") == pytest.approx(25.0 + 2 * 1.6)  # outer walls and two pillars
    assert dom.area == pytest.approx(8 * 3 + 3 * 3 - 2 * 0.16)
    # the same file again: the cached mesh, the same content hash
    assert get_scenario(str(LAB), h=TINY).domain.hash == dom.hash
    assert any(p.startswith("meshes/user-") for p in cached_files(cache))


def test_the_hash_covers_the_boundary_tags(cache, tmp_path):
    a = get_scenario(str(write(tmp_path, SQUARE.format(h=0.3, family="stokes"), "a.toml")))
    text = SQUARE.format(h=0.3, family="stokes").replace("outlets = [1]", "outlets = [2]")
    b = get_scenario(str(write(tmp_path, text, "b.toml")))
    assert np.array_equal(a.domain.points, b.domain.points)  # same polygon, same mesh
    assert a.domain.hash != b.domain.hash  # another door: another scenario


def test_stokes_family_is_ordered_by_outlet_set_code(cache, monkeypatch):
    """Code c opens outlet i when bit i of c is set (hypothesis c - 1), and each hypothesis's
    velocity is that outlet set's flow: zero on a closed door (a wall), through an open one."""
    from infotaxis_bench.scenarios import flows as flow_cache

    monkeypatch.setattr(flow_cache, "_FLOWS", {})  # solved here, all three in one process
    sc = get_scenario(str(LAB), h=TINY)
    flows = sc.flow_hypotheses()
    assert len(flows) == 2**sc.n_outlets - 1 == 3
    masks = [[True, False], [False, True], [True, True]]  # codes 1, 2, 3; bit 0: outlet_0
    dom = sc.domain
    for code, (flow, mask) in enumerate(zip(flows, masks, strict=True), start=1):
        assert flow.params["open_outlets"].tolist() == mask == sc.outlet_mask(code).tolist()
        for name, is_open in zip(sc.outlet_names, mask, strict=True):
            speed = np.linalg.norm(flow.velocity[np.unique(dom.edge_groups[name])], axis=1)
            if is_open:
                assert speed.max() > 0.1, (code, name)
            else:
                assert speed.max() < 1e-12, (code, name)


def test_constant_family_is_the_circles_contract(cache, tmp_path):
    sc = get_scenario(str(write(tmp_path, SQUARE.format(h=0.3, family="constant"))))
    assert sc.flow_param == "theta"
    f = sc.flow(np.pi / 2)
    assert f.direction == pytest.approx((0.0, 1.0)) and f.params["theta"] == pytest.approx(
        np.pi / 2
    )
    # as the circle: n equispaced angles from 0, each a uniform velocity along its direction
    hyps = sc.flow_hypotheses(12)
    thetas = np.array([h.params["theta"] for h in hyps])
    np.testing.assert_allclose(thetas, np.arange(12) * 2 * np.pi / 12, atol=1e-12)
    circle = get_scenario("circle", h=0.3).flow_hypotheses(12)
    np.testing.assert_allclose(thetas, [h.params["theta"] for h in circle], atol=1e-12)
    for t, h in zip(thetas, hyps, strict=True):
        assert h.direction == pytest.approx((np.cos(t), np.sin(t)))
        np.testing.assert_allclose(h.velocity, np.tile(h.direction, (sc.domain.n, 1)))
    inst = sc.sample(np.random.default_rng(0))
    assert np.all(np.isfinite(inst.u)) and inst.sense(
        sc.domain.points[:3], np.random.default_rng(1)
    ).shape == (3,)
    np.testing.assert_allclose(inst.u, sc.solve(inst.f, inst.flow))  # its own flow's field
    # the flow carries the plume downstream: reversed, the field's centre of mass moves back
    dom = sc.domain
    com = lambda u: (dom.points * (u * dom.weights)[:, None]).sum(0) / (u @ dom.weights)  # noqa: E731
    for t in (0.3, 2.0, 4.0):
        ahead, back = (com(sc.solve(inst.f, sc.flow(a))) for a in (t, t + np.pi))
        assert (ahead - back) @ [np.cos(t), np.sin(t)] > 0.05, t


def test_source_prior_honours_count_margin_and_region(cache, tmp_path):
    text = SQUARE.format(h=0.2, family="constant").replace(
        "[sources]\nwidth = 0.1",
        "[sources]\nwidth = 0.1\ncount = [2, 3]\nmargin = 0.2\nregion = [[0, 0], [1, 0], [1, 0.7], [0, 0.7]]",
    )
    sc = get_scenario(str(write(tmp_path, text)))
    rng = np.random.default_rng(0)
    for _ in range(20):
        xy, amp = sc.sample_source_params(rng)
        assert 2 <= len(xy) <= 3 and np.all((amp >= 0.5) & (amp <= 1.5))
        assert np.all(xy[:, 0] <= 1 + 1e-12) and np.all(xy[:, 1] <= 0.7 + 1e-12)
        assert np.all(sc.domain.distance_to_boundary(xy) >= 0.2)
    region = sc.admissible_region  # the raster rule the SMC sampler uses agrees on the nodes
    inner = sc.admissible_nodes & (region.exact(sc.domain.points))
    assert region.contains(sc.domain.points[inner]).mean() > 0.95


# ---- numerics on a polygon with a hole ---------------------------------------------------------
PE = 4.0


def _u(x):
    return np.sin(1.3 * x[..., 0]) * np.cos(0.9 * x[..., 1]) + x[..., 0] * x[..., 1]


def _grad_u(x):
    X, Y = x[..., 0], x[..., 1]
    return np.stack(
        [1.3 * np.cos(1.3 * X) * np.cos(0.9 * Y) + Y, -0.9 * np.sin(1.3 * X) * np.sin(0.9 * Y) + X],
        axis=-1,
    )


def _source(x, v):
    lap = -(1.3**2 + 0.9**2) * np.sin(1.3 * x[..., 0]) * np.cos(0.9 * x[..., 1])
    return -lap / PE + np.sum(v * _grad_u(x), axis=-1)


def test_manufactured_solution_rates_on_a_polygon_with_a_hole(cache, tmp_path):
    """As `test_fem.test_manufactured_solution_rates`, on the square with a pillar, with the
    exact solution as Dirichlet data on every wall: L2 ~ h^2, H1 ~ h."""
    hs, errors = [], []
    for h in (0.3, 0.2, 0.14, 0.1):
        dom = get_scenario(str(write(tmp_path, SQUARE.format(h=h, family="constant")))).domain
        x = dom.points
        d = np.array([0.6, 0.8])
        solver = AdvectionDiffusion(dom.space, dom.boundary, PE)
        u = solver.solve(_source(x, d), direction=tuple(d), g=_u(x))
        h, l2, h1 = p1_errors(dom, u, _u, _grad_u)
        hs.append(h)
        errors.append([l2, h1])
    errors = np.array(errors)
    assert fitted_rate(hs, errors[:, 0]) == pytest.approx(2.0, abs=0.25)
    assert fitted_rate(hs, errors[:, 1]) == pytest.approx(1.0, abs=0.2)


def _group_flux(sol, edges) -> float:
    """Outward flux of the P2 velocity through boundary edges (Simpson: exact for P2)."""
    sp = sol.space
    e = np.asarray(edges)
    mid = sp.n + sp.edge_ids(e)
    v = sol.velocity
    a, b = sp.points[e[:, 0]], sp.points[e[:, 1]]
    n_out = -sp.inward_normals(e) * np.linalg.norm(b - a, axis=1)[:, None]  # times length
    vn = (v[e[:, 0]] + 4 * v[mid] + v[e[:, 1]]) / 6
    return float(np.sum(vn * n_out))


@pytest.mark.parametrize("code", [1, 2, 3])
def test_stokes_on_the_example_conserves_mass(cache, code, monkeypatch):
    from infotaxis_bench.physics import stokes_flow
    from infotaxis_bench.scenarios import flows

    monkeypatch.setattr(flows, "_FLOWS", {})  # solved here, so written to this test's cache

    sc = get_scenario(str(LAB), h=TINY)
    mask = sc.outlet_mask(code)
    opened = [n for n, o in zip(sc.outlet_names, mask, strict=True) if o]
    sol = stokes_flow(sc.domain, sc.inlet_names, opened)
    flux = {g: _group_flux(sol, e) for g, e in sc.domain.edge_groups.items()}
    inflow = -flux["inlet_0"]
    outflow = sum(flux[g] for g in opened)
    assert inflow > 0
    assert abs(inflow - outflow) <= 1e-10 * inflow  # inflow = outflow to round-off
    assert abs(flux["wall"]) <= 1e-12 * inflow
    for g in set(sc.outlet_names) - set(opened):
        assert abs(flux[g]) <= 1e-12 * inflow  # a closed door is a wall
    # the cached P1 flow of that subset is the same flow at unit mean speed
    v = sc.flow(mask).velocity
    assert np.allclose(v, sol.vertex_velocity) and v.flags.writeable is False
    assert f"flows/user-{sc.domain.hash}-{''.join('1' if o else '0' for o in mask)}-v1.npz" in (
        cached_files(cache)
    )


# ---- a user's velocity field ------------------------------------------------------------------
def _rotation(x):
    return np.column_stack([-(x[:, 1] - 1.0), x[:, 0] - 1.0]) * 3.0


@pytest.mark.parametrize("fmt", ["nc", "vtu", "vtu-cells"])
def test_user_velocity_round_trips(cache, tmp_path, fmt):
    import meshio
    import xarray as xr

    from infotaxis_bench.physics import mean_speed

    base = get_scenario(str(write(tmp_path, SQUARE.format(h=0.3, family="constant"))))
    dom = base.domain
    v = _rotation(dom.points)
    perm = np.random.default_rng(0).permutation(dom.n)  # another node order: matched back
    if fmt == "nc":
        ds = xr.Dataset(
            {"vx": ("node", v[perm, 0]), "vy": ("node", v[perm, 1])},
            coords={"x": ("node", dom.points[perm, 0]), "y": ("node", dom.points[perm, 1])},
        )
        ds.to_netcdf(tmp_path / "v.nc")
        name = "v.nc"
    else:
        inv = np.argsort(perm)
        pts = np.column_stack([dom.points[perm], np.zeros(dom.n)])
        cells = [("triangle", inv[dom.triangles])]
        if fmt == "vtu":
            m = meshio.Mesh(pts, cells, point_data={"velocity": v[perm]})
        else:  # cell data: a constant field projects to itself
            m = meshio.Mesh(
                pts, cells, cell_data={"velocity": [np.tile([0.3, -0.4], (len(dom.triangles), 1))]}
            )
            v = np.tile([0.3, -0.4], (dom.n, 1))
        m.write(tmp_path / "v.vtu")
        name = "v.vtu"
    text = SQUARE.format(h=0.3, family="file") + f'file = "{name}"\n'
    sc = get_scenario(str(write(tmp_path, text, "f.toml")))
    assert sc.flow_param == "open_outlets" and len(sc.flow_hypotheses()) == 1
    got = sc.flow_hypotheses()[0].velocity
    assert np.allclose(got, v / mean_speed(dom.weights, v), atol=1e-12)
    assert mean_speed(dom.weights, got) == pytest.approx(1.0)
    assert sc.flow_report["relative_divergence"] < 1e-10  # rotation and constants: div-free
    inst = sc.sample(np.random.default_rng(0))
    assert np.all(np.isfinite(inst.u))


# ---- the exact posterior on the example ---------------------------------------------------------
def test_smc_runs_on_the_example(cache):
    """The SMC on a floor plan's outlet-set flows (the flip / empirical flow proposal): at
    n = 1 its posterior flow probabilities match brute force, the likelihood summed over a
    lattice of centres on A for each of the 3 outlet sets (uniform prior; one source, so the
    amplitude drops out). Measured: within 0.014 with 2048 particles; 0.13 off with 256."""
    from scipy.special import logsumexp

    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.sensing import Observations

    sc = get_scenario(str(LAB), h=TINY)
    exact = load_surrogate("exact", sc)
    post = get_posterior("smc", n_particles=2048, n_moves=8, counts=(1,))
    eng = post.engine(sc)
    lo, hi = sc.domain.points.min(0), sc.domain.points.max(0)
    g = [np.arange(lo[i], hi[i], 0.02) for i in (0, 1)]
    C = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 2)
    C = C[eng.model.region.contains(C)]
    for seed in (3, 5):
        rng = np.random.default_rng(seed)
        inst = sc.sample(rng, n_sources=1)
        x = sc.admissible_region.sample((6,), rng)
        obs = Observations(x, inst.sense(x, rng), sc.sigma)
        s = post.sample(exact, obs, 4, 1, np.random.default_rng(0))
        assert s.source.shape == (4, sc.domain.n) and s.field.shape == (4, 1, sc.domain.n)
        assert np.all(np.isfinite(s.source)) and np.all(np.isfinite(s.field))
        T = eng.responses.table(x)
        log_z = []
        for h in range(3):
            r = eng.responses.responses(T, np.full(len(C), float(h)), C)
            log_z.append(logsumexp(-0.5 * np.sum(((obs.d - r) / obs.sigma) ** 2, 1)))
        brute = np.exp(log_z - logsumexp(log_z))
        assert brute.max() < 0.9  # the readings leave more than one outlet set possible
        np.testing.assert_allclose(s.info["flow_probs"], brute, atol=0.035)


def test_a_study_names_the_file_and_hashes_its_content(cache, tmp_path, monkeypatch):
    from infotaxis_bench.studies import Arm, Study

    p = write(tmp_path, SQUARE.format(h=0.3, family="constant"))
    monkeypatch.chdir(tmp_path)
    study = Study(name="t", scenario="s.toml", arms=[Arm("bald", posterior="gaussian")], n_trials=1)
    assert study.scenario == str(p.resolve())  # absolute: workers rebuild it by this path
    h0 = study.trial_hash()
    # the same file in another folder is the same study (a moved project resumes)
    (tmp_path / "moved").mkdir()
    q = tmp_path / "moved" / "s.toml"
    q.write_text(p.read_text())
    assert (
        Study(
            name="t", scenario=str(q), arms=[Arm("bald", posterior="gaussian")], n_trials=1
        ).trial_hash()
        == h0
    )
    p.write_text(p.read_text().replace("width = 0.1", "width = 0.12"))
    assert study.trial_hash() != h0  # an edited file is another study


# ---- bad files: one line, nothing cached ---------------------------------------------------------
BAD_TOML = {
    "unclosed": ("[geometry]\nouter = [[0, 0], [1, 0]]\nh = 0.2\n", "not a closed polygon"),
    "self-intersecting": (
        "[geometry]\nouter = [[0, 0], [1, 1], [1, 0], [0, 1]]\nh = 0.2\n",
        "self-intersecting",
    ),
    "hole-outside": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\n"
        "holes = [[[2, 2], [3, 2], [3, 3]]]\nh = 0.2\n",
        "hole 0 is not inside the domain",
    ),
    "holes-overlap": (
        "[geometry]\nouter = [[0, 0], [3, 0], [3, 3], [0, 3]]\n"
        "holes = [[[1, 1], [2, 1], [2, 2], [1, 2]], [[1.5, 1.5], [2.5, 1.5], [2.5, 2.5]]]\n"
        "h = 0.2\n",
        "holes 0 and 1 overlap",
    ),
    "no-such-segment": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n[boundary]\ninlets = [7]\n",
        "segment 7 does not exist",
    ),
    "no-such-endpoints": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n"
        "[boundary]\ninlets = [[[0, 0], [0.5, 0]]]\n",
        "no segment of the outer polygon runs from",
    ),
    "stokes-no-outlet": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n"
        '[boundary]\ninlets = [3]\n[flow]\nfamily = "stokes"\n',
        "a stokes flow needs at least one outlet",
    ),
    "no-admissible-node": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n"
        "[sources]\nwidth = 0.1\nregion = [[0, 0], [0.05, 0], [0.05, 0.05], [0, 0.05]]\n",
        "no mesh node is an admissible source centre inside sources.region",
    ),
    "margin-too-wide": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n[sources]\nmargin = 0.6\n",
        "no mesh node is an admissible source centre at margin 0.6",
    ),
    "unknown-key": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\nmesh_size = 1\n",
        "unknown key(s) mesh_size in [geometry]",
    ),
    "unknown-table": ("[geomtry]\nouter = []\n", "unknown key(s) geomtry in the top level"),
    "bad-family": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n"
        '[flow]\nfamily = "potential"\n',
        "unknown flow family 'potential'",
    ),
    "count-above-5": (
        "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n[sources]\ncount = [1, 6]\n",
        "sources.count must be [min, max] within 1..5",
    ),
    "not-toml": ("[geometry\nouter = 1\n", "not valid TOML"),
}

GEO = """
Point(1) = {0, 0, 0, 0.25}; Point(2) = {1, 0, 0, 0.25};
Point(3) = {1, 1, 0, 0.25}; Point(4) = {0, 1, 0, 0.25};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
"""
GEO_OK = GEO + 'Physical Curve("wall") = {1, 3};\nPhysical Curve("inlet_0") = {4};\n'
GEO_OK += 'Physical Curve("outlet_0") = {2};\nPhysical Surface("domain") = {1};\n'
GEO_NO_WALL = GEO + 'Physical Curve("walls") = {1, 2, 3, 4};\n'
GEO_INNER_INLET = (
    GEO
    + "Point(5) = {0.3, 0.5, 0, 0.25}; Point(6) = {0.7, 0.5, 0, 0.25}; Line(5) = {5, 6};\n"
    + "Line{5} In Surface{1};\n"
    + 'Physical Curve("wall") = {1, 2, 3, 4};\nPhysical Curve("inlet_0") = {5};\n'
)
GEO_NO_OUTLET = GEO + 'Physical Curve("wall") = {1, 2, 3};\nPhysical Curve("inlet_0") = {4};\n'
GEO_UNTAGGED = GEO + 'Physical Curve("wall") = {1, 2, 3};\n'
GEO_BENT_INLET = (  # the west side as two segments with a kink, both in inlet_0
    GEO.replace(
        "Line(4) = {4, 1};", "Point(5) = {0.1, 0.5, 0, 0.25}; Line(4) = {4, 5}; Line(5) = {5, 1};"
    ).replace("Curve Loop(1) = {1, 2, 3, 4}", "Curve Loop(1) = {1, 2, 3, 4, 5}")
    + 'Physical Curve("wall") = {1, 3};\nPhysical Curve("inlet_0") = {4, 5};\n'
    + 'Physical Curve("outlet_0") = {2};\n'
)

BAD_FILES = {
    "geo-no-wall": ({"m.geo": GEO_NO_WALL}, "m.geo", "no physical curve group named 'wall'"),
    "geo-inlet-inside": (
        {"m.geo": GEO_INNER_INLET},
        "m.geo",
        "group 'inlet_0' is not on the boundary",
    ),
    "geo-untagged-edges": ({"m.geo": GEO_UNTAGGED}, "m.geo", "boundary edges are in no physical"),
    "geo-stokes-no-outlet": (
        {
            "m.geo": GEO_NO_OUTLET,
            "s.toml": '[geometry]\nfile = "m.geo"\n[flow]\nfamily = "stokes"\n',
        },
        "s.toml",
        "a stokes flow needs an 'outlet_*' group",
    ),
    "geo-edge-in-two-groups": (
        {
            "m.geo": GEO
            + 'Physical Curve("wall") = {1, 2, 3, 4};\nPhysical Curve("inlet_0") = {4};\n'
        },
        "m.geo",
        "boundary edges are in both 'inlet_0' and 'wall'",
    ),
    "geo-bent-inlet": (
        {"m.geo": GEO_BENT_INLET},
        "m.geo",
        "inlet group 'inlet_0' is not one straight segment",
    ),
    "geo-unclosed-loop": (
        {
            "m.geo": GEO.replace("Curve Loop(1) = {1, 2, 3, 4}", "Curve Loop(1) = {1, 2, 3}")
            + 'Physical Curve("wall") = {1, 2, 3};\n'
        },
        "m.geo",
        "gmsh cannot",
    ),
}


def _velocity_for_another_mesh(tmp_path: Path) -> None:
    import xarray as xr

    x = np.random.default_rng(0).random((50, 2))
    xr.Dataset(
        {"vx": ("node", x[:, 0]), "vy": ("node", x[:, 1])},
        coords={"x": ("node", x[:, 0]), "y": ("node", x[:, 1])},
    ).to_netcdf(tmp_path / "v.nc")


def _run_check(work: Path, target: str, capsys) -> str:
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in work.iterdir()}
    rc = cli.main(["scenario", "check", target])
    _, err = capsys.readouterr()
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("infotaxis-bench scenario: error: "), err
    assert len(lines[0]) < 500 and "Traceback" not in err
    after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in work.iterdir()}
    assert after == before  # no picture, nothing else
    return err


@pytest.mark.parametrize("case", sorted(BAD_TOML))
def test_bad_toml_is_one_line_and_nothing_is_cached(case, cache, tmp_path, monkeypatch, capsys):
    text, needle = BAD_TOML[case]
    work = tmp_path / "work"
    work.mkdir()
    (work / "s.toml").write_text(text)
    monkeypatch.chdir(work)
    err = _run_check(work, "s.toml", capsys)
    assert needle in err, err
    assert cached_files(cache) == []


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_gmsh_files_are_one_line_and_nothing_is_cached(
    case, cache, tmp_path, monkeypatch, capsys
):
    files, target, needle = BAD_FILES[case]
    work = tmp_path / "work"
    work.mkdir()
    for name, text in files.items():
        (work / name).write_text(text)
    monkeypatch.chdir(work)
    err = _run_check(work, target, capsys)
    assert needle in err, err
    assert cached_files(cache) == []


def test_velocity_file_for_another_mesh_is_refused(cache, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    _velocity_for_another_mesh(work)
    (work / "s.toml").write_text(SQUARE.format(h=0.3, family="file") + 'file = "v.nc"\n')
    monkeypatch.chdir(work)
    err = _run_check(work, "s.toml", capsys)
    assert "is for another mesh: 50 points" in err
    assert cached_files(cache) == []


def test_a_missing_file_and_a_wrong_suffix(cache, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert "does not exist" in _run_check(tmp_path, "nowhere.toml", capsys)
    (tmp_path / "plan.txt").write_text("x")
    assert "ends in .toml, .geo or .msh" in _run_check(tmp_path, "plan.txt", capsys)
    with pytest.raises(UserInputError, match="unknown scenario option"):
        get_scenario(str(LAB), colour="red")


# ---- gmsh files that are right ----------------------------------------------------------------------
def test_geo_and_msh_files_give_the_same_scenario(cache, tmp_path):
    import gmsh

    geo = write(tmp_path, GEO_OK, "m.geo")
    a = get_scenario(str(geo))
    assert sorted(a.domain.edge_groups) == ["inlet_0", "outlet_0", "wall"]
    assert a.family == "stokes" and len(a.flow_hypotheses()) == 1
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(geo))
        gmsh.model.mesh.generate(2)
        gmsh.write(str(tmp_path / "m.msh"))
    finally:
        gmsh.finalize()
    with pytest.raises(UserInputError, match="used as it is"):
        get_scenario(str(tmp_path / "m.msh"), h=0.1)
    b = get_scenario(str(tmp_path / "m.msh"))
    assert b.domain.n == a.domain.n and b.domain.area == pytest.approx(1.0)
    assert {k: len(v) for k, v in b.domain.edge_groups.items()} == {
        k: len(v) for k, v in a.domain.edge_groups.items()
    }


# ---- scenario check --------------------------------------------------------------------------------
def test_scenario_check_prints_the_groups_and_writes_a_picture(cache, tmp_path, capsys):
    out = tmp_path / "lab.png"
    assert cli.main(["scenario", "check", str(LAB), "--h", str(TINY), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    sc = get_scenario(str(LAB), h=TINY)
    dom = sc.domain
    # the printed numbers: counts of this mesh, and the plan's own area and lengths by hand
    # (a 8 x 3 room and a 3 x 3 one less two 0.4 x 0.4 pillars; 25 of outer wall beside the
    # three doors of length 1, plus the pillars' 1.6 each)
    assert f"mesh: {dom.n} nodes, {len(dom.triangles)} triangles, h = 0.5, area 32.68," in text
    assert f"content hash {dom.hash}" in text
    lines = {line.split()[0]: line for line in text.splitlines() if line.startswith("    ")}
    wall = dom.edge_groups["wall"]
    assert f"{len(wall)} edges, length 28.2" in lines["wall"]
    for door, seg in (("inlet_0", 10), ("outlet_0", 2), ("outlet_1", 7)):
        assert re.search(rf"\d+ edges, length 1  \(outer segment {seg}\)", lines[door]), door
    assert "bit 0 of the outlet-set code" in lines["outlet_0"]
    assert "bit 1 of the outlet-set code" in lines["outlet_1"]
    area = sc.admissible_region.area
    assert f"admissible area {area:.4g} ({area / dom.area:.0%} of the domain)" in text
    assert f"{int(sc.admissible_nodes.sum())} admissible nodes" in text
    assert 0.5 * dom.area < area < dom.area  # a margin of one bump width from every wall
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- the example study ------------------------------------------------------------------------
def test_the_example_study_runs_on_the_exact_posterior(cache, tmp_path, monkeypatch):
    """`examples/lab/study.py` in a tiny configuration: its path resolves from any folder,
    no training is needed, the results name the file."""
    from dataclasses import replace

    from infotaxis_bench.studies import load_study

    monkeypatch.chdir(tmp_path)
    study = load_study(LAB.with_name("study.py"))
    assert study.scenario == str(LAB.resolve())
    assert {a.surrogate for a in study.arms} == {"exact"}
    assert {a.posterior for a in study.arms} == {"smc"}
    tiny = study.replace(
        n_trials=1, n_iterations=1, n_source=4, n_field=1, scenario_kwargs={"h": TINY}
    )
    tiny.arms = [replace(a, posterior_config={"n_particles": 32, "n_moves": 1}) for a in tiny.arms]
    ds = tiny.run(progress=False)
    assert ds.attrs["scenario"] == str(LAB.resolve())
    assert np.all(np.isfinite(ds["w2"]))


def test_smc_infers_under_the_files_prior(cache, tmp_path):
    """A count range, a margin and a leak region reach the exact posterior: its populations
    hold only the file's counts, and every particle's centres lie in the leak region."""
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.sensing import Observations

    text = SQUARE.format(h=0.25, family="constant").replace(
        "[sources]\nwidth = 0.1",
        "[sources]\nwidth = 0.1\ncount = [2, 3]\nmargin = 0.15\n"
        "region = [[0, 0], [2, 0], [2, 0.7], [0, 0.7]]",
    )
    sc = get_scenario(str(write(tmp_path, text)))
    rng = np.random.default_rng(0)
    inst = sc.sample(rng)
    x = sc.domain.points[::9][:8]
    obs = Observations(x, inst.sense(x, rng), sc.sigma)
    s = get_posterior("smc", n_particles=32, n_moves=1).sample(
        load_surrogate("exact", sc), obs, 4, 1, rng
    )
    state = s.info["posterior"]
    assert sorted(p.n for p in state.pops) == [2, 3]
    for p in state.pops:
        c = p.centres.reshape(-1, 2)
        assert np.all(c[:, 1] <= 0.7 + 1e-9) and sc.admissible_region.contains(c).all()
        # the margin itself, measured from the walls (the pillar's too), within the raster's
        # error: not the default margin of one bump width (0.1)
        assert sc.domain.distance_to_boundary(c).min() > 0.15 * (1 - 2e-2)
