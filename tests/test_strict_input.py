"""Values taken exactly as given, or refused: no reshaping, no booleans as numbers, no file
names outside the current folder, no velocity scaled to nothing (docs/faults.md, bad input).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
import test_bad_input as table
from test_own_geometry import GEO_OK, SQUARE

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.sensing import Observations


# ---- Observations: shapes must match exactly ----------------------------------------------------
@pytest.mark.parametrize(
    "x, d, message",
    [
        (np.zeros((2, 5)), np.zeros(5), r"shape \(k, 2\).*got shape \(2, 5\).*transpose"),
        (np.zeros((3, 3)), np.zeros(3), r"got shape \(3, 3\)"),
        (np.zeros(4), np.zeros(2), r"got shape \(4,\)"),
        (np.zeros((1, 1, 2)), np.zeros(1), r"got shape \(1, 1, 2\)"),
        (np.zeros((2, 2)), np.zeros((2, 2)), r"readings d of shape \(k,\).*got shape \(2, 2\)"),
        (np.zeros((3, 2)), np.zeros((3, 1)), r"got shape \(3, 1\)"),
        ([[0.0, 0.0]], [True], "not booleans"),
        ([[True, 0.0]], [1.0], "not booleans"),
        (np.array([[1, 0]], dtype=bool), [1.0], "not booleans"),
    ],
)
def test_observations_refuse_what_they_would_have_to_reshape_or_cast(x, d, message):
    with pytest.raises(UserInputError, match=message):
        Observations(x, d)


@pytest.mark.parametrize("sigma", [True, np.True_, "0.05"])
def test_observations_refuse_a_sigma_that_is_not_a_number(sigma):
    with pytest.raises(UserInputError, match="sigma must be positive and finite"):
        Observations([[0.0, 0.0]], [1.0], sigma)


def test_observations_of_the_right_shapes_and_the_empty_set():
    obs = Observations(np.arange(6.0).reshape(3, 2), np.ones(3), np.float64(0.1))
    assert obs.x.shape == (3, 2) and obs.d.shape == (3,)
    assert len(Observations([], [])) == 0 and Observations([], []).x.shape == (0, 2)
    assert len(Observations(np.zeros((0, 2)), np.zeros(0))) == 0


# ---- booleans are not numbers: component options, scenario arguments, surrogate options ----------
@pytest.mark.parametrize(
    "kind, name, options, message",
    [
        ("posterior", "smc", {"flow": True}, "option 'flow' must not be a boolean"),
        ("posterior", "smc", {"counts": [True]}, "option 'counts' must not be a boolean"),
        ("posterior", "smc", {"n_moves": True}, "option 'n_moves' must not be a boolean"),
        ("posterior", "smc", {"flow": [1]}, "option 'flow' must be a number or null"),
        ("posterior", "smc", {"spacing": "x"}, "option 'spacing' must be a number or null"),
        ("posterior", "smc", {"n_angles": 36.0}, "option 'n_angles' must be an integer"),
        ("posterior", "variational", {"steps": True}, "option 'steps' must not be a boolean"),
        ("acquisition", "bald", {"tail": True}, "option 'tail' must not be a boolean"),
        ("controller", "gossip", {"drop_prob": True}, "option 'drop_prob' must not be a boolean"),
        ("controller", "gossip", {"failed": [True]}, "option 'failed' must not be a boolean"),
        ("controller", "gossip", {"policy": 3}, "option 'policy' must be a string"),
    ],
)
def test_component_options_refuse_booleans_and_wrong_types(kind, name, options, message):
    from infotaxis_bench.acquisitions import get_acquisition
    from infotaxis_bench.controllers import get_controller
    from infotaxis_bench.posteriors import get_posterior

    get = {"posterior": get_posterior, "acquisition": get_acquisition}.get(kind, get_controller)
    with pytest.raises(UserInputError, match=rf"{kind} '{name}': {message}"):
        get(name, **options)


def test_component_options_of_the_right_types_still_build():
    from infotaxis_bench.controllers import get_controller
    from infotaxis_bench.posteriors import get_posterior

    smc = get_posterior("smc", counts=[1, 2], flow=3, spacing=0.05, n_particles=np.int64(64))
    assert smc.config.counts == (1, 2) and smc.config.flow == 3
    assert get_controller("gossip", r_c=float("inf"), failed=[1, 2]).config.failed == (1, 2)
    assert get_posterior("mc_dropout", calibration="auto").config.calibration == "auto"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"sigma": True}, "sensor noise sigma must be a finite number"),
        ({"pe": True}, "Peclet number must be a finite positive number"),
        ({"max_sources": True}, "max_sources must be an integer in 1..5"),
        ({"h": True}, "mesh size h must be a finite positive number"),
        ({"width": True}, "source width must be a finite positive number"),
        ({"amplitude_range": (True, 2.0)}, "amplitude_range must be two finite numbers"),
        ({"amplitude_range": (2.0, 1.0)}, "amplitude_range must be two finite numbers"),
        ({"pe": "10"}, "Peclet number must be a finite positive number"),
    ],
)
def test_scenario_arguments_refuse_booleans(kwargs, message):
    from infotaxis_bench.scenarios import get_scenario

    with pytest.raises(UserInputError, match=message):
        get_scenario("circle", **kwargs)


@pytest.mark.parametrize("option", ["n_modes", "n_angles"])
def test_exact_surrogate_counts_refuse_booleans(tiny_circle, option):
    from infotaxis_bench.models.exact import ExactPhysicsModel

    with pytest.raises(UserInputError, match=option):
        ExactPhysicsModel(tiny_circle, **{option: True})


# ---- an upper-case .GEO is meshed as a .geo ------------------------------------------------------
def test_an_upper_case_geo_is_meshed(tmp_path, monkeypatch):
    from infotaxis_bench.scenarios import get_scenario

    (tmp_path / "a.geo").write_text(GEO_OK)
    (tmp_path / "B.GEO").write_text(GEO_OK)
    meshed = {}
    for name in ("B.GEO", "a.geo"):  # each in its own cache: both meshed by gmsh here
        monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / f"cache-{name}"))
        meshed[name] = get_scenario(str(tmp_path / name))
    upper, lower = meshed["B.GEO"], meshed["a.geo"]
    assert upper.domain.n == lower.domain.n > 3
    assert upper.domain.hash == lower.domain.hash
    np.testing.assert_array_equal(upper.domain.points, lower.domain.points)


# ---- the bad-input table's invariant (one line, exit 2, the folder unchanged) --------------------
def _velocity(value: float):
    """A writer of a velocity file of `value` at every node of the h = 0.3 SQUARE plan."""

    def write(path: Path) -> None:
        import xarray as xr

        from infotaxis_bench.scenarios import get_scenario

        with tempfile.TemporaryDirectory() as tmp:
            plan = Path(tmp, "plan.toml")
            plan.write_text(SQUARE.format(h=0.3, family="constant"))
            p = get_scenario(str(plan)).domain.points
        v = np.full(len(p), value)
        xr.Dataset(
            {"vx": ("node", v), "vy": ("node", v)},
            coords={"x": ("node", p[:, 0]), "y": ("node", p[:, 1])},
        ).to_netcdf(path)

    return write


SQ = "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n"
FILE_FLOW = SQUARE.format(h=0.3, family="file") + 'file = "v.nc"\n'


def toml_case(id, text, *needles, files=None):
    return table.case(
        id, "scenario check s.toml", *needles, files={"s.toml": text, **(files or {})}
    )


CASES = [
    toml_case(
        "toml-true-vertex",
        SQ.replace("[1, 1]", "[1, true]"),
        "the outer polygon must be a list of [x, y] pairs of numbers, not booleans",
    ),
    toml_case(
        "toml-true-hole-vertex",
        SQUARE.format(h=0.3, family="constant").replace("[1.2, 1.2]", "[true, 1.2]"),
        "hole 0 must be a list of [x, y] pairs of numbers, not booleans",
    ),
    toml_case(
        "toml-true-region-vertex",
        SQ + "[sources]\nregion = [[0.2, 0.2], [true, 0.2], [0.5, 0.5]]\n",
        "sources.region must be a list of [x, y] pairs of numbers, not booleans",
    ),
    toml_case(
        "toml-true-door-end",
        SQ + "[boundary]\ninlets = [[[0, 0], [true, 0]]]\noutlets = [2]\n",
        "boundary.inlets[0]: give a segment index or its endpoints",
    ),
    toml_case("toml-name-up", 'name = "../x"\n' + SQ, "name '../x' must be a plain label"),
    toml_case("toml-name-slash", 'name = "/tmp/x"\n' + SQ, "no '/'"),
    toml_case("toml-name-dots", 'name = ".."\n' + SQ, "not '.' or '..'"),
    toml_case(
        "toml-velocity-1e308",
        FILE_FLOW,
        "velocity file v.nc: velocity components up to 1e+308 are outside 1e-100..1e+100",
        files={"v.nc": _velocity(1e308)},
    ),
    toml_case(
        "toml-velocity-1e-300",
        FILE_FLOW,
        "velocity components up to 1e-300 are outside",
        files={"v.nc": _velocity(1e-300)},
    ),
    table.case(
        "run-posterior-config-flow-true",
        'run s.py --posterior smc --posterior-config {"flow":true} --out r.nc',
        "posterior 'smc': option 'flow' must not be a boolean, got True",
        files=table.S,
    ),
    table.case(
        "run-posterior-config-counts-true",
        'run s.py --posterior smc --posterior-config {"counts":[true]} --out r.nc',
        "option 'counts' must not be a boolean",
        files=table.S,
    ),
    table.case(
        "run-posterior-config-flow-list",
        'run s.py --posterior smc --posterior-config {"flow":[1]} --out r.nc',
        "option 'flow' must be a number or null, got [1]",
        files=table.S,
    ),
    table.case(
        "run-posterior-config-spacing-text",
        'run s.py --posterior smc --posterior-config {"spacing":"x"} --out r.nc',
        "option 'spacing' must be a number or null, got 'x'",
        files=table.S,
    ),
    table.case(
        "train-model-config-negative-width",
        'train --model-config {"d_model":-3} --out r',
        "--model-config: d_model must be an integer >= 1, got -3",
    ),
    table.case(
        "train-model-config-heads",
        'train --model-config {"d_model":50} --out r',
        "--model-config: d_model (50) must be a multiple of heads (4)",
    ),
    table.case(
        "train-model-config-true-depth",
        'train --model-config {"enc_depth":true} --out r',
        "--model-config: enc_depth must not be a boolean, got True",
    ),
    table.case(
        "run-scenario-sigma-true",
        "run s.py --out r.nc",
        "sensor noise sigma must be a finite number >= 0, got True",
        files={"s.py": table.STUDY.replace("{H}", '{"h": 0.2, "sigma": True}')},
    ),
]


@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_bad_input(c, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    table.test_bad_input(c, tmp_path, monkeypatch, capsys)
