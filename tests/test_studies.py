"""Studies: spec and validation, the trial loop, executors, storage/resume, schema, CLI.

Everything runs on the tiny circle mesh (h = 0.2), 2 robots, 1-2 iterations, S = 4, T = 2.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.studies import Arm, Study, load_study, trial_seed
from infotaxis_bench.studies.results import ARM_VARIABLES, ERROR_METRIC, TRIAL_VARIABLES
from infotaxis_bench.studies.trial import build_context, initial_positions

H = 0.2


def tiny(**changes) -> Study:
    base = dict(
        name="tiny",
        arms=Arm.product(
            posterior="gaussian", acquisition=["bald", "random"], controller="global_waypoint"
        ),
        scenario="circle",
        scenario_kwargs={"h": H},
        n_robots=2,
        n_iterations=2,
        n_trials=2,
        n_source=4,
        n_field=2,
        seed=3,
    )
    base.update(changes)
    return Study(**base)


def without_wall_time(ds: xr.Dataset) -> xr.Dataset:
    return ds.drop_vars("wall_time")


@pytest.fixture(scope="module")
def reference() -> xr.Dataset:
    return tiny().run(progress=False)


# ---- spec -----------------------------------------------------------------------------------
def test_trial_seed_is_the_spawned_child_whatever_the_number_of_trials():
    for n in (3, 10):
        child = np.random.SeedSequence(7).spawn(n)[2]
        assert np.array_equal(child.generate_state(4), trial_seed(7, 2).generate_state(4))


def test_config_round_trips_through_json():
    st = tiny(init="explicit", initial_positions=[[0.1, 0.2], [-0.3, 0.0]])
    cfg = json.loads(json.dumps(st.to_config()))
    again = Study.from_config(cfg)
    assert again == st and again.to_json() == st.to_json()
    assert again.arms == st.arms
    assert again.trial_hash() == st.trial_hash()
    # trials do not depend on n_trials or the name, so stored trials stay valid for both
    assert st.replace(n_trials=5, name="other").trial_hash() == st.trial_hash()
    assert st.replace(seed=4).trial_hash() != st.trial_hash()


def test_arm_product_labels_and_default_posterior():
    arms = Arm.product(acquisition=["bald", "variance"], controller="global_waypoint")
    assert [a.label for a in arms] == ["bald", "variance"]
    assert all(a.posterior == "smc" for a in arms)  # the exact surrogate's default
    two = Arm.product(acquisition=["bald", "random"], controller=["global_waypoint", "gossip"])
    assert [a.label for a in two] == [
        "bald/global_waypoint",
        "bald/gossip",
        "random/global_waypoint",
        "random/gossip",
    ]
    assert Arm("x", surrogate="cnwf").posterior == "mc_dropout"
    with pytest.raises(UserInputError, match="unknown arm field"):
        Arm.product(posterior="gaussian", acquisitions=["bald"])


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"n_robots": 0}, "n_robots"),
        ({"n_iterations": -1}, "n_iterations"),
        ({"n_trials": 0}, "n_trials"),
        ({"n_source": 0}, "n_source"),
        ({"n_sources": 6}, "n_sources"),
        ({"arms": []}, "at least one arm"),
        (
            {
                "arms": [
                    Arm("a", posterior="gaussian"),
                    Arm("a", posterior="gaussian", acquisition="random"),
                ]
            },
            "unique",
        ),
        ({"init": "spiral"}, "unknown init 'spiral'; known: uniform, cluster, line, explicit"),
        ({"init": "cluster", "init_config": {"radius": -1.0}}, "radius"),
        ({"init": "cluster", "init_config": {"centre": [3.0, 0.0]}}, "outside"),
        ({"init": "uniform", "init_config": {"radius": 0.2}}, "do not apply"),
        ({"initial_positions": [[0.0, 0.0]]}, r"shape \(n_robots, 2\)"),
        ({"initial_positions": [[0.0, 0.0], [1.5, 0.0]]}, "outside the domain"),
        ({"scenario": "disk"}, "unknown scenario 'disk'; known: circle"),
        ({"scenario_kwargs": {"h": H, "colour": 1}}, "bad scenario_kwargs"),
        (
            {"arms": [Arm("a", posterior="gaussian", acquisition="bal")]},
            "unknown acquisition 'bal'; known: bald",
        ),
        (
            {"arms": [Arm("a", posterior="gaussian", controller="teleport")]},
            "unknown controller 'teleport'",
        ),
        (
            {"arms": [Arm("a", surrogate="oracle", posterior="gaussian")]},
            "unknown surrogate 'oracle'",
        ),
        ({"arms": [Arm("a", posterior="laplace")]}, "unknown posterior 'laplace'"),
    ],
)
def test_validation_errors_are_clear_and_nothing_is_written(tmp_path, changes, message):
    out = tmp_path / "res.nc"
    with pytest.raises(UserInputError, match=message):
        tiny(**changes).run(out=out, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_bald_refuses_a_surrogate_without_forward_model(tmp_path):
    from infotaxis_bench.models.base import SURROGATES

    class FieldOnly:
        name = "field_only"
        has_forward_model = False
        learned = False
        mesh_hash = ""
        domain = None

    if "_test_field_only" not in SURROGATES:
        SURROGATES.register("_test_field_only")(lambda scenario, **kw: FieldOnly())
    st = tiny(
        arms=[Arm("a", surrogate="_test_field_only", posterior="gaussian", acquisition="bald")]
    )
    with pytest.raises(UserInputError, match="needs a forward model"):
        st.run(out=tmp_path / "res.nc", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_bad_executor_arguments():
    with pytest.raises(UserInputError, match="unknown executor 'threads'; known: serial"):
        tiny().run(executor="threads", progress=False)
    with pytest.raises(UserInputError, match="workers"):
        tiny().run(executor="processes", workers=0, progress=False)
    with pytest.raises(UserInputError, match="needs executor='dask'"):
        tiny().run(executor="serial", address="tcp://127.0.0.1:8786", progress=False)


# ---- initial configurations --------------------------------------------------------------------
def test_initial_configurations_lie_in_omega():
    st = tiny(n_robots=6, init="cluster", init_config={"centre": [0.5, 0.0], "radius": 0.15})
    ctx = build_context(st)
    rng = np.random.default_rng(0)
    x = initial_positions(st, ctx.domain, rng)
    assert x.shape == (6, 2)
    assert np.all(np.linalg.norm(x - [0.5, 0.0], axis=1) <= 0.15)
    assert np.all(ctx.domain.contains(x))
    line = tiny(n_robots=4, init="line", init_config={"start": [-0.6, 0.1], "end": [0.6, 0.1]})
    x = initial_positions(line, ctx.domain, rng)
    assert np.allclose(np.diff(x[:, 0]), 0.4) and np.allclose(x[:, 1], 0.1)
    x = initial_positions(tiny(n_robots=50), ctx.domain, rng)
    assert np.all(ctx.domain.contains(x))
    # uniform means uniform: over the unit disk r^2 ~ U(0, 1), the angle ~ U(0, 2 pi); in a
    # cluster (r / radius)^2 ~ U(0, 1) about its centre
    from scipy import stats

    x = initial_positions(tiny(n_robots=500), ctx.domain, rng)
    assert stats.kstest(np.sum(x**2, 1), "uniform").pvalue > 1e-3
    angle = np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi) / (2 * np.pi)
    assert stats.kstest(angle, "uniform").pvalue > 1e-3
    x = initial_positions(st.replace(n_robots=500), ctx.domain, rng)
    r2 = np.sum((x - [0.5, 0.0]) ** 2, 1) / 0.15**2
    assert stats.kstest(r2, "uniform").pvalue > 1e-3


# ---- results -----------------------------------------------------------------------------------
def test_result_schema(reference):
    ds = reference
    A, N, K1, R = 2, 2, 3, 2
    assert dict(ds.sizes) == {
        "arm": A,
        "trial": N,
        "iteration": K1,
        "robot": R,
        "xy": 2,
        "lag": K1,
        "source": 5,
        "point": 16,
        "node": ds.sizes["node"],
        "cell": ds.sizes["cell"],
        "vertex": 3,
    }
    for name, dims in ARM_VARIABLES.items():
        assert ds[name].dims == ("arm", "trial", *dims), name
    for name, dims in TRIAL_VARIABLES.items():
        assert ds[name].dims == ("trial", *dims), name
    assert ds["triangles"].dims == ("cell", "vertex")
    for c in ("acquisition", "posterior", "surrogate", "controller", "label"):
        assert ds[c].dims == ("arm",)
    assert list(ds["label"].values) == ["bald", "random"]
    assert ds["x"].dims == ("node",) and ds["y"].dims == ("node",)
    for key in ("study", "study_type", "config", "package_version", "seed", "scenario"):
        assert key in ds.attrs
    assert ds.attrs["study_type"] == "active_sensing"
    assert ds.attrs["error_metric"] == ERROR_METRIC
    assert Study.from_config(ds.attrs["config"]).to_json() == tiny().to_json()
    # values
    assert np.all(np.isfinite(ds["w2"])) and np.all(ds["w2"] >= 0)
    assert ds["w2_robot"].isnull().all() and ds["knowledge"].isnull().all()  # centralised arms
    assert ds["converged"].dtype == bool
    assert np.all(ds["wall_time"] > 0)
    assert np.all(np.isfinite(ds["utility"]))
    # common random numbers: the same instance and iteration-0 readings for every arm
    for name in ("position", "measurement"):
        first = ds[name].isel(iteration=0).values
        assert np.array_equal(first[0], first[1]), name
    # the trials differ from each other
    assert not np.allclose(ds["true_source"][0], ds["true_source"][1])


def test_arm_results_do_not_depend_on_the_other_arms(reference):
    alone = tiny(arms=[Arm("random", posterior="gaussian", acquisition="random")]).run(
        progress=False
    )
    xr.testing.assert_equal(  # attrs differ (the config names other arms)
        without_wall_time(alone).drop_vars(["arm"]).isel(arm=0),
        without_wall_time(reference).drop_vars(["arm"]).isel(arm=1),
    )


def test_fixed_number_of_sources():
    """`n_sources` fixes the count of every trial's true sources (the prior draws 1..5, so
    one trial at the right count proves little: three trials each, at two counts)."""
    for k in (1, 3):
        st = tiny(n_sources=k, n_trials=3, n_iterations=0, arms=[Arm("bald", posterior="gaussian")])
        ds = st.run(progress=False)
        assert np.isfinite(ds["source_xy"][..., 0]).sum("source").values.tolist() == [k] * 3
    assert ds["utility"].isnull().all()  # K = 0: no utility was computed


def _replayed_knowledge(pos: np.ndarray, r_c: float) -> list[np.ndarray]:
    """Per iteration k, the `(R, (k + 1) R)` readings each robot holds after round k, by the
    docstring's rule `D_i <- D_i u {d_i} u U_{|x_i - x_j| < r_c} (D_j u {d_j})` applied to the
    recorded positions `pos (K1, R, 2)` (column `k' R + j`: robot j's reading of iteration k')."""
    K1, R, _ = pos.shape
    held, out = np.zeros((R, 0), dtype=bool), []
    for k in range(K1):
        held = np.hstack([held, np.eye(R, dtype=bool)])  # each robot's own new reading
        d = np.linalg.norm(pos[k][:, None] - pos[k][None], axis=-1)
        A = (d < r_c) & ~np.eye(R, dtype=bool)
        held = held | np.array([held[A[i]].any(axis=0) for i in range(R)]).reshape(held.shape)
        out.append(held.copy())
    return out


def test_distributed_arm_records_per_robot_errors_and_knowledge():
    """The knowledge fractions are those of the gossip rule replayed on the recorded positions
    (lag 0 the final iteration), each robot's W2 is its own posterior's: robots holding the same
    readings share one, robots holding different readings do not."""
    st = tiny(
        n_robots=3,
        n_iterations=2,
        n_trials=1,
        arms=[
            Arm("central", posterior="gaussian", controller="gradient_ascent"),
            Arm("gossip", posterior="gaussian", controller="gossip"),
        ],
    )
    ds = st.run(progress=False)
    g = ds.isel(arm=1, trial=0)
    assert np.all(np.isfinite(g["w2_robot"])) and np.all(np.isfinite(g["knowledge"]))
    np.testing.assert_allclose(g["w2"], g["w2_robot"].mean("robot"))
    assert ds["w2_robot"].isel(arm=0).isnull().all()
    r_c = 0.35 * build_context(st).domain.diameter  # the gossip default
    held = _replayed_knowledge(g["position"].values, r_c)
    K1, R = len(held), st.n_robots
    want = np.stack([held[-1][:, k * R : (k + 1) * R].mean(1) for k in range(K1)], 1)[:, ::-1]
    knowledge = g["knowledge"].transpose("robot", "lag").values
    np.testing.assert_allclose(knowledge, want)
    assert not np.allclose(want, want[:, ::-1]), "a case where the lag order matters"
    assert 0 < want.min() < 1  # some readings have not reached everybody
    pairs = 0
    for k in range(K1):
        w = g["w2_robot"].isel(iteration=k).values
        for i in range(R):
            for j in range(i):
                same = np.array_equal(held[k][i], held[k][j])
                assert (w[i] == w[j]) == same, (k, i, j, w)
                pairs += not same
    assert pairs > 0  # some robots held different readings


def test_progress_bar_shows_trials_and_running_mean_per_arm(capsys):
    ds = tiny(n_trials=1, n_iterations=1).run(progress=True)
    err = capsys.readouterr().err
    assert "1/1" in err
    final = ds["w2"].isel(trial=0, iteration=-1).values
    assert final[0] != final[1]
    for label, w in zip(["bald", "random"], final, strict=True):
        assert f"{label}={w:.3g}" in err, (label, w, err)


def test_fantasised_batch_rule_runs_in_a_study():
    """Without an exclusion radius the plain greedy rule sends the team to the top nodes of the
    recorded utility; the fantasised rule starts there but places the others where the utility
    is left once the first readings are fantasised, not at the next-highest nodes."""
    st = tiny(
        n_robots=3,
        n_iterations=1,
        n_trials=2,
        arms=[
            Arm("bald", posterior="gaussian", controller_config={"exclusion_radius": 0.0}),
            Arm(
                "bald-fantasy",
                posterior="gaussian",
                controller_config={"batch": "fantasize", "exclusion_radius": 0.0},
            ),
        ],
    )
    a = st.run(progress=False)
    b = st.run(progress=False)
    xr.testing.assert_identical(without_wall_time(a), without_wall_time(b))  # deterministic
    assert np.all(np.isfinite(a["w2"].values))
    pts = np.column_stack([a["x"].values, a["y"].values])

    def sites(arm, trial):
        pos = a["position"].isel(arm=arm, trial=trial, iteration=1).values
        nodes = [int(np.argmin(np.sum((pts - p) ** 2, 1))) for p in pos]
        assert np.allclose(pts[nodes], pos)  # the waypoints are mesh nodes
        top = np.argsort(a["utility"].isel(arm=arm, trial=trial).values)[::-1][:3]
        return set(nodes), top

    for trial in range(2):
        greedy, top = sites(0, trial)
        assert greedy == set(top.tolist())
        fantasy, top = sites(1, trial)
        assert len(fantasy) == 3 and int(top[0]) in fantasy  # distinct sites, the best first
        assert fantasy != set(top.tolist()), trial


def test_a_failed_robot_records_no_measurement_and_does_not_move():
    st = tiny(
        n_robots=3,
        n_iterations=2,
        n_trials=1,
        arms=[
            Arm(
                "gossip",
                posterior="gaussian",
                controller="gossip",
                controller_config={"failed": (1,)},
            )
        ],
    )
    g = st.run(progress=False).isel(arm=0, trial=0)
    assert g["measurement"].sel(robot=1).isnull().all()
    assert np.all(np.isfinite(g["measurement"].sel(robot=[0, 2])))
    pos = g["position"].sel(robot=1).values
    np.testing.assert_array_equal(pos, np.broadcast_to(pos[0], pos.shape))


# ---- executors ---------------------------------------------------------------------------------
def test_processes_and_dask_give_the_serial_result(reference):
    procs = tiny().run(executor="processes", workers=2, progress=False)
    xr.testing.assert_identical(without_wall_time(procs), without_wall_time(reference))
    dask = tiny().run(executor="dask", workers=2, progress=False)
    xr.testing.assert_identical(without_wall_time(dask), without_wall_time(reference))


# ---- storage and resume ------------------------------------------------------------------------
class Killed(Exception):
    pass


def kill(trial, result):
    raise Killed


def test_resume_after_a_kill_gives_the_uninterrupted_dataset(tmp_path, reference):
    st = tiny(n_trials=3)
    full = tmp_path / "full.nc"
    st.run(out=full, progress=False)

    out = tmp_path / "resumed.nc"
    with pytest.raises(Killed):  # killed right after the first trial was stored
        st.run(out=out, progress=False, on_trial=kill)
    parts = out.with_name(out.name + ".parts")
    assert not out.exists() and sorted(p.name for p in parts.glob("trial-*")) == ["trial-00000.npz"]

    rerun = []
    st.run(out=out, progress=False, on_trial=lambda t, r: rerun.append(t))
    assert sorted(rerun) == [1, 2]  # the finished trial was not run again
    assert out.exists() and not parts.exists()
    with xr.open_dataset(full) as a, xr.open_dataset(out) as b:
        xr.testing.assert_identical(without_wall_time(a.load()), without_wall_time(b.load()))
        xr.testing.assert_equal(  # the first two trials are those of the 2-trial study
            without_wall_time(b.load()).isel(trial=[0, 1]).drop_vars("trial"),
            without_wall_time(reference).drop_vars("trial"),
        )


def test_a_pool_stores_trials_as_they_finish_and_resumes_serially(tmp_path, reference):
    out = tmp_path / "res.nc"
    with pytest.raises(Killed):
        tiny().run(executor="processes", workers=1, out=out, progress=False, on_trial=kill)
    parts = out.with_name(out.name + ".parts")
    assert len(list(parts.glob("trial-*.npz"))) == 1  # stored before the second one finished
    ds = tiny().run(out=out, progress=False)
    xr.testing.assert_identical(without_wall_time(ds), without_wall_time(reference))


def test_a_rerun_with_more_trials_reuses_the_stored_ones(tmp_path, reference):
    out = tmp_path / "res.nc"
    with pytest.raises(Killed):
        tiny(n_trials=1).run(out=out, progress=False, on_trial=kill)
    ran = []
    ds = tiny(n_trials=2).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == [1]
    xr.testing.assert_identical(without_wall_time(ds), without_wall_time(reference))


def test_parts_of_another_configuration_are_refused(tmp_path):
    out = tmp_path / "res.nc"
    with pytest.raises(Killed):
        tiny().run(out=out, progress=False, on_trial=kill)
    with pytest.raises(UserInputError, match="different study configuration"):
        tiny(seed=99).run(out=out, progress=False)
    assert not out.exists()


def test_a_finished_output_is_reused_and_another_study_refused(tmp_path):
    out = tmp_path / "res.nc"
    st = tiny(n_trials=1, n_iterations=1)
    first = st.run(out=out, progress=False)
    ran = []
    again = st.run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == []
    xr.testing.assert_identical(again, first)
    with pytest.raises(UserInputError, match="holds a different study"):
        st.replace(seed=5).run(out=out, progress=False)
    with pytest.raises(UserInputError, match=r"must end in \.nc"):
        st.run(out=tmp_path / "res.zarr", progress=False)


def test_a_finished_study_rerun_with_more_trials_runs_only_the_new_ones(tmp_path, reference):
    out = tmp_path / "res.nc"
    tiny(n_trials=1).run(out=out, progress=False)
    assert out.exists()
    ran = []
    ds = tiny(n_trials=2).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == [1]  # trial 0 came from the finished dataset
    xr.testing.assert_identical(without_wall_time(ds), without_wall_time(reference))
    with xr.open_dataset(out) as stored:  # and the output now holds both
        assert stored.sizes["trial"] == 2


def test_the_trial_hash_follows_the_checkpoint_content(tmp_path):
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"weights one")
    st = tiny(arms=[Arm("bald", surrogate="cnwf", surrogate_config={"checkpoint": str(ckpt)})])
    first = st.trial_hash()
    assert st.trial_hash() == first
    ckpt.write_bytes(b"weights two, re-trained")
    assert st.trial_hash() != first  # resumed parts of the old model are refused, not mixed
    assert tiny().trial_hash() == tiny().trial_hash()  # the exact reference has no file
    # a posterior calibration file is part of the trained model: refitting it changes the hash
    cal = Arm(
        "bald",
        surrogate="cnwf",
        surrogate_config={"checkpoint": str(ckpt)},
        posterior_config={"calibration": "auto"},
    )
    (tmp_path / "model.calibration.json").write_text('{"inflation": 2.0}')
    before = tiny(arms=[cal]).trial_hash()
    assert before != st.trial_hash()
    (tmp_path / "model.calibration.json").write_text('{"inflation": 3.0}')
    assert tiny(arms=[cal]).trial_hash() != before
    # ... also where the posterior applies it by default ('refined': calibration="auto")
    ref = Arm(
        "bald", surrogate="cnwf", posterior="refined", surrogate_config={"checkpoint": str(ckpt)}
    )
    before = tiny(arms=[ref]).trial_hash()
    (tmp_path / "model.calibration.json").write_text('{"inflation": 4.0}')
    assert tiny(arms=[ref]).trial_hash() != before


def test_an_output_of_another_package_version_is_refused(tmp_path, monkeypatch):
    import infotaxis_bench

    out = tmp_path / "res.nc"
    st = tiny(n_trials=1, n_iterations=1)
    st.run(out=out, progress=False)
    monkeypatch.setattr(infotaxis_bench, "__version__", "99.0")
    with pytest.raises(UserInputError, match="written by infotaxis_bench"):
        st.run(out=out, progress=False)
    with xr.open_dataset(out) as stored:  # untouched
        assert stored.attrs["package_version"] != "99.0"


# ---- study files and the CLI -------------------------------------------------------------------
STUDY_FILE = """
from infotaxis_bench.studies import Arm, Study

study = Study(
    name="cli",
    arms=[Arm("bald", posterior="gaussian")],
    scenario_kwargs={"h": 0.2},
    n_robots=2, n_iterations=1, n_trials=3, n_source=4, n_field=2,
)
"""


def test_load_study_file(tmp_path):
    p = tmp_path / "s.py"
    p.write_text(STUDY_FILE)
    st = load_study(p, trials=1, seed=9)
    assert (st.n_trials, st.seed, st.name) == (1, 9, "cli")
    p.write_text(
        "def make_study(trials=None):\n"
        + "\n".join("    " + line for line in STUDY_FILE.strip().splitlines())
        + "\n    return study\n"
    )
    assert load_study(p).name == "cli"
    assert (load_study(p, draws=(3, 2)).n_source, load_study(p, draws=(3, 2)).n_field) == (3, 2)
    on = load_study(p, surrogate="transformer")
    assert on.name == "cli-transformer"
    assert [(a.surrogate, a.posterior) for a in on.arms] == [("transformer", "mc_dropout")]
    with pytest.raises(UserInputError, match="trained on mesh"):  # shipped: default mesh only
        on.validate()


def test_cli_run(tmp_path, capsys):
    from infotaxis_bench.cli import main

    p = tmp_path / "s.py"
    p.write_text(STUDY_FILE)
    out = tmp_path / "r.nc"
    assert main(["run", str(p), "--trials", "1", "--quiet", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.sizes["trial"] == 1 and ds.attrs["study"] == "cli"


@pytest.mark.parametrize(
    "content, args, message",
    [
        (None, [], "does not exist"),
        ("x = 1\n", [], "defines neither"),
        ("study = 3\n", [], "expected a Study"),
        ("raise RuntimeError('boom')\n", [], "failed to load: RuntimeError: boom"),
        (STUDY_FILE, ["--trials", "0"], "--trials"),
        (STUDY_FILE, ["--draws", "8"], "--draws expects S,T"),
        (STUDY_FILE, ["--posterior", "smcc"], "unknown posterior 'smcc'; known: exact"),
        (STUDY_FILE, ["--posterior-config", "{}"], "need a posterior"),
        (STUDY_FILE, ["--posterior", "smc", "--posterior-config", "[1]"], "JSON object"),
        (STUDY_FILE.replace("n_robots=2", "n_robots=0"), [], "n_robots"),
    ],
)
def test_cli_run_bad_input_is_one_line_exit_2(tmp_path, capsys, content, args, message):
    from infotaxis_bench.cli import main

    p = tmp_path / "s.py"
    if content is not None:
        p.write_text(content)
    out = tmp_path / "r.nc"
    assert main(["run", str(p), *args, "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not out.exists()


def test_run_posterior_option_puts_every_arm_on_it_and_into_the_hash(tmp_path):
    p = tmp_path / "s.py"
    p.write_text(STUDY_FILE)
    base = load_study(p)
    smc = load_study(p, posterior="smc", posterior_config={"n_particles": 64})
    assert smc.name == f"{base.name}-smc"
    assert all(a.posterior == "smc" and a.posterior_config == {"n_particles": 64} for a in smc.arms)
    other = load_study(p, posterior="smc", posterior_config={"n_particles": 128})
    assert len({base.trial_hash(), smc.trial_hash(), other.trial_hash()}) == 3


def test_run_arms_option_runs_a_subset_with_the_whole_study_s_trials(tmp_path, reference, capsys):
    """`run --arms random` on the file of `tiny()` gives exactly the random arm of the whole
    study (seeds are per trial and per label); an unknown label is refused before running."""
    from infotaxis_bench.cli import main

    p = tmp_path / "s.py"  # the study of `reference` itself, as a file
    p.write_text(
        "import json\nfrom infotaxis_bench.studies import Study\n"
        f"study = Study.from_config(json.loads({tiny().to_json()!r}))\n"
    )
    st = load_study(p, arms=["random"])
    assert [a.label for a in st.arms] == ["random"] and st.name == "tiny-random"
    out = tmp_path / "r.nc"
    assert main(["run", str(p), "--arms", "random", "--quiet", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        assert [str(v) for v in ds["label"].values] == ["random"]
        whole = reference.sel(arm=[int(np.flatnonzero(reference["label"].values == "random")[0])])
        for var in ("w2", "position", "measurement", "source_estimate"):
            np.testing.assert_array_equal(ds[var].values, whole[var].values, err_msg=var)
    assert main(["run", str(p), "--arms", "rand", "--quiet", "--out", str(tmp_path / "x.nc")]) == 2
    assert "no arm labelled 'rand'; its arms are bald, random" in capsys.readouterr().err


def test_readme_study_example_is_valid():
    """The README's Python example defines a valid study (names resolve, shipped models load)."""
    import re
    from pathlib import Path

    text = (Path(__file__).parents[1] / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    from infotaxis_bench.acquisitions import ACQUISITIONS

    ns: dict = {"__name__": "readme_example"}  # not __main__: define, do not run
    try:
        exec(compile(block, "README.md", "exec"), ns)
        study = ns["study"]
        labels = [a.label for a in study.arms]
        assert labels == ["bald", "variance", "cnwf-dropout", "cnwf-vi", "spread"]
        study.validate()
    finally:  # the example's own acquisition leaves no trace in the registry
        if "spread" in ACQUISITIONS:
            ACQUISITIONS.unregister("spread")
