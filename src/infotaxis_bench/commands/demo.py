"""`infotaxis-bench demo`: the main job — a small but real BALD vs variance vs random study.

With no arguments: the circle scenario, 5 robots under the global waypoint controller, BALD vs
variance vs random, a handful of trials; the shipped CNWF surrogate (MC-dropout posterior) if
it is registered and its default checkpoint loads for the scenario's mesh, else the
exact-physics reference posterior (which needs no training). Writes `results.nc` and the
report (`report.md`, `report.html`, PNG figures) into `--out` (default `reports/demo/`) and
prints a one-paragraph summary naming the winner.

`run_demo(...)` is the same as a function with every size exposed, so the test suite runs it
end to end in a tiny configuration.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

# Default size: 3 min 38 s measured on 2 shared cores with the exact reference (see README).
DEFAULT_TRIALS = 12
DEFAULT_ITERATIONS = 6
DEFAULT_ROBOTS = 5
DEFAULT_OUT = "reports/demo"
LEARNED_DRAWS = (8, 4)  # (S, T) posterior draws per robot update with a learned surrogate
ACQUISITIONS = ("bald", "variance", "random")
RESULTS_NAME = "results.nc"


@dataclass
class DemoResult:
    """What `run_demo` produced: the results dataset, the report files, the summary."""

    dataset: object
    report: object
    summary: str
    surrogate: str
    surrogate_note: str
    seconds: float
    results_path: Path
    reused: bool


def choose_surrogate(scenario: str, scenario_kwargs: dict) -> tuple[str, str, str]:
    """`(surrogate, posterior, note)`: CNWF with MC dropout if its shipped checkpoint loads for
    this scenario and mesh, else the exact reference posterior (the note says why)."""
    from ..models.base import SURROGATES
    from ..scenarios import get_scenario
    from ..studies.trial import load_surrogate_by_name

    try:
        import infotaxis_bench.models.cnwf  # noqa: F401  (registers "cnwf" when it is built)
    except ImportError:
        pass
    if "cnwf" not in SURROGATES:
        return "exact", "exact", "no CNWF surrogate is registered in this install"
    try:
        load_surrogate_by_name("cnwf", get_scenario(scenario, **scenario_kwargs))
    except Exception as exc:  # a missing or mismatched checkpoint: fall back, say why
        reason = " ".join(str(exc).split()).split("; ")[0] or type(exc).__name__
        reason = re.sub(r"(?:[A-Za-z]:)?[\\/]\S*[\\/]([^\\/\s()]+)", r"\1", reason)  # basenames
        return "exact", "exact", f"the shipped CNWF checkpoint did not load ({reason})"
    return "cnwf", "mc_dropout", "the shipped CNWF checkpoint"


def demo_study(
    trials: int = DEFAULT_TRIALS,
    iterations: int = DEFAULT_ITERATIONS,
    scenario: str = "circle",
    seed: int = 0,
    h: float | None = None,
    n_robots: int = DEFAULT_ROBOTS,
    n_source: int | None = None,
    n_field: int | None = None,
    surrogate: str = "exact",
    posterior: str = "exact",
):
    """The demo's `Study`: BALD vs variance vs random under the global waypoint controller."""
    from ..studies import Arm, Study

    kwargs = {} if h is None else {"h": float(h)}
    extra = {}
    if n_source is not None:
        extra["n_source"] = n_source
    if n_field is not None:
        extra["n_field"] = n_field
    arms = Arm.product(
        acquisition=list(ACQUISITIONS),
        surrogate=surrogate,
        posterior=posterior,
        controller="global_waypoint",
    )
    return Study(
        name="demo",
        arms=arms,
        scenario=scenario,
        scenario_kwargs=kwargs,
        n_robots=n_robots,
        n_iterations=iterations,
        n_trials=trials,
        seed=seed,
        **extra,
    )


def _stored_config(path: Path) -> tuple[str | None, str | None]:
    """`(config, config_hash)` of a stored demo result (the hash covers the package version
    and the checkpoint content, so results of an older model are recomputed, not reused)."""
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.attrs.get("config"), ds.attrs.get("config_hash")
    except Exception:  # unreadable: it is replaced
        return None, None


def run_demo(
    trials: int = DEFAULT_TRIALS,
    iterations: int = DEFAULT_ITERATIONS,
    scenario: str = "circle",
    executor: str = "processes",
    workers: int | None = None,
    out: str | Path = DEFAULT_OUT,
    seed: int = 0,
    h: float | None = None,
    n_robots: int = DEFAULT_ROBOTS,
    n_source: int | None = None,
    n_field: int | None = None,
    surrogate: str | None = None,
    rerun: bool = False,
    quiet: bool = False,
) -> DemoResult:
    """Run the demo study, write `out/results.nc` and the report into `out/`.

    `surrogate=None` picks CNWF if its shipped checkpoint loads, else "exact". Results already
    in `out/` from the same configuration are reused unless `rerun`; results of another
    configuration are replaced (the demo's folder is its own).
    """
    from ..errors import UserInputError
    from ..reports import write_report
    from ..reports.tables import Entry, summary_paragraph

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out} exists and is not a folder")
    kwargs = {} if h is None else {"h": float(h)}
    if surrogate is None:
        surrogate, posterior, note = choose_surrogate(scenario, kwargs)
    else:
        from ..studies.spec import default_posterior

        posterior, note = default_posterior(surrogate), f"surrogate {surrogate!r} as requested"
    if surrogate != "exact":
        # learned posteriors cost ~0.4 s for 8 x 4 draws on one core (reports/benchmarks.md);
        # the study default of 16 x 8 would make the demo ~5x slower
        n_source = LEARNED_DRAWS[0] if n_source is None else n_source
        n_field = LEARNED_DRAWS[1] if n_field is None else n_field
    study = demo_study(
        trials, iterations, scenario, seed, h, n_robots, n_source, n_field, surrogate, posterior
    )
    results = out / RESULTS_NAME
    stored = _stored_config(results) if results.exists() else (None, None)
    reused = stored == (study.to_json(), study.trial_hash()) and not rerun
    overwrite = results.exists() and not reused
    if not quiet:
        what = (
            "the exact reference posterior"
            if surrogate == "exact"
            else f"{surrogate} + {posterior}"
        )
        print(
            f"demo: {scenario}, {n_robots} robots, global waypoint, "
            f"{' vs '.join(ACQUISITIONS)}, {trials} trials x {iterations} iterations, "
            f"{what} ({note}); executor {executor}"
        )
    t0 = time.perf_counter()
    ds = study.run(
        executor=executor, workers=workers, out=results, progress=not quiet, overwrite=overwrite
    )
    seconds = time.perf_counter() - t0
    entry = Entry(name="demo", ds=ds, path=str(results))
    header = (
        f"Written by `infotaxis-bench demo` ({trials} trials x {iterations} iterations, seed "
        f"{seed}, {surrogate} surrogate: {note}). Running the same command again re-creates "
        f"`{RESULTS_NAME}` if it is not there."
    )
    files = write_report([entry], out, title="Demo: BALD vs variance vs random", notes=[header])
    summary = _summary(
        summary_paragraph([entry], surrogate=False),
        scenario,
        n_robots,
        trials,
        iterations,
        surrogate,
        posterior,
        note,
        seconds,
        reused,
        files.html,
    )
    return DemoResult(ds, files, summary, surrogate, note, seconds, results, reused)


def _summary(
    core,
    scenario,
    n_robots,
    trials,
    iterations,
    surrogate,
    posterior,
    note,
    seconds,
    reused,
    html_path,
) -> str:
    used = (
        "the exact-physics reference posterior"
        if surrogate == "exact"
        else f"the {surrogate} surrogate with the {posterior} posterior"
    )
    when = "reused from an earlier run" if reused else f"ran in {_duration(seconds)}"
    return (
        f"Demo ({scenario}, {n_robots} robots, global waypoint, {trials} trials x {iterations} "
        f"iterations, {used}: {note}) {when}. {core} Report: {html_path}"
    )


def _duration(s: float) -> str:
    m, sec = divmod(int(round(s)), 60)
    return f"{m} min {sec} s" if m else f"{s:.1f} s"


# ---- CLI -----------------------------------------------------------------------------------------
def add_parser(sub):
    p = sub.add_parser(
        "demo",
        help="run a small BALD vs variance vs random study and write its report",
        description=(
            "Run the demo study (circle, 5 robots, global waypoint, BALD vs variance vs random; "
            "the shipped CNWF surrogate if it loads, else the exact reference posterior), write "
            "results.nc and a report into --out and print a summary naming the winner. The "
            f"default size ({DEFAULT_TRIALS} trials x {DEFAULT_ITERATIONS} iterations) takes a "
            "few minutes on 2 cores."
        ),
    )
    p.add_argument(
        "--trials",
        type=int,
        default=DEFAULT_TRIALS,
        help=f"number of trials (default {DEFAULT_TRIALS})",
    )
    p.add_argument(
        "--iterations",
        type=int,
        default=DEFAULT_ITERATIONS,
        help=f"move-measure iterations after the initial one (default {DEFAULT_ITERATIONS})",
    )
    p.add_argument(
        "--robots", type=int, default=DEFAULT_ROBOTS, help=f"team size (default {DEFAULT_ROBOTS})"
    )
    p.add_argument(
        "--scenario", default="circle", help="scenario name: circle, hallway (default circle)"
    )
    p.add_argument(
        "--executor",
        choices=("serial", "processes", "dask"),
        default="processes",
        help="where trials run (default processes: one worker per core)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes for processes/dask (default: all cores)",
    )
    p.add_argument(
        "--surrogate",
        default=None,
        help="surrogate name (default: cnwf if its shipped checkpoint loads, else exact)",
    )
    p.add_argument("--h", type=float, default=None, help="mesh size (default: the scenario's)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument(
        "--seed", type=int, default=0, help="random seed; results are a function of it (default 0)"
    )
    p.add_argument(
        "--rerun",
        action="store_true",
        help="run again even if --out holds results of the same configuration",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars, no summary")
    return p


def run(args) -> int:
    from ..errors import UserInputError

    for name, lo in (("trials", 1), ("iterations", 0), ("robots", 1), ("workers", 1)):
        v = getattr(args, name)
        if v is not None and v < lo:
            raise UserInputError(f"--{name} must be an integer >= {lo}, got {v}")
    if args.seed < 0:
        raise UserInputError(f"--seed must be a non-negative integer, got {args.seed}")
    res = run_demo(
        trials=args.trials,
        iterations=args.iterations,
        scenario=args.scenario,
        executor=args.executor,
        workers=args.workers,
        out=args.out,
        seed=args.seed,
        h=args.h,
        n_robots=args.robots,
        surrogate=args.surrogate,
        rerun=args.rerun,
        quiet=args.quiet,
    )
    if not args.quiet:
        print()
        print(res.summary)
    return 0
