"""`infotaxis-bench demo`: the main job — the paper's method next to the limit, in one study.

With no arguments: the circle scenario, 5 robots under the global waypoint controller, a
handful of trials, and two groups of arms on the same trials:

- the paper's CNWF-BALD (the shipped CNWF surrogate, MC-dropout posterior) and the same
  surrogate with random placement, if the CNWF is registered and its default checkpoint
  loads for the scenario's mesh;
- BALD, variance and random on the exact posterior (`exact@smc`: the scenario's true
  generative model inferred by sequential Monte Carlo; no training), which shows what the
  readings allow.

Writes `results.nc` and the report (`report.md`, `report.html`, PNG figures) into `--out`
(default `results/demo/`, a folder the repository does not commit, so a run in the checkout
leaves the committed run in `reports/demo/` alone; `--out reports/demo` refreshes that one)
and prints a summary naming the winner within each posterior and
how far the paper's method is from BALD on the exact posterior.

`run_demo(...)` is the same as a function with every size exposed, so the test suite runs it
end to end in a tiny configuration.

Size: one command (its study, its run, its summary and its CLI); the pieces are used nowhere else.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .options import SCENARIO_HELP

# Default size: its wall time on 2 cores is in README.md and reports/benchmarks.md.
DEFAULT_TRIALS = 6
DEFAULT_ITERATIONS = 6
DEFAULT_ROBOTS = 5
DEFAULT_OUT = "results/demo"  # not committed: the committed run is reports/demo/
# (S, T) posterior draws per update: a learned surrogate's MC-dropout draws cost ~0.05 s each
# (the study default of 16 x 8 would make the demo ~4x slower); the SMC's T is always 1
DRAWS = (8, 4)
LEARNED_ACQUISITIONS = ("bald", "random")  # the paper's method and its placement baseline
REFERENCE_ACQUISITIONS = ("bald", "variance", "random")
REFERENCE = ("exact", "smc")  # surrogate, posterior of the limit arms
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


def choose_surrogate(scenario: str, scenario_kwargs: dict) -> tuple[str | None, str | None, str]:
    """`(surrogate, posterior, note)`: CNWF with MC dropout if its shipped checkpoint loads for
    this scenario and mesh, else `(None, None, why)`: the demo then runs the exact-posterior
    arms only."""
    from ..models.base import SURROGATES
    from ..scenarios import get_scenario
    from ..studies.trial import load_surrogate_by_name

    try:
        import infotaxis_bench.models.cnwf  # noqa: F401  (registers "cnwf" when it is built)
    except ImportError:
        pass
    if "cnwf" not in SURROGATES:
        return None, None, "no CNWF surrogate is registered in this install"
    try:
        load_surrogate_by_name("cnwf", get_scenario(scenario, **scenario_kwargs))
    except Exception as exc:  # a missing or mismatched checkpoint: fall back, say why
        reason = " ".join(str(exc).split()).split("; ")[0] or type(exc).__name__
        reason = re.sub(r"(?:[A-Za-z]:)?[\\/]\S*[\\/]([^\\/\s()]+)", r"\1", reason)  # basenames
        return None, None, f"the shipped CNWF checkpoint did not load ({reason})"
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
    surrogate: str | None = "cnwf",
    posterior: str | None = "mc_dropout",
):
    """The demo's `Study`: `surrogate`+`posterior` with BALD and random (none if `surrogate`
    is None), and BALD, variance and random on `exact@smc`, under the global waypoint
    controller. Arm labels are `<surrogate>-<acquisition>` and `smc-<acquisition>`."""
    from ..studies import Arm, Study

    kwargs = {} if h is None else {"h": float(h)}
    arms = []
    if surrogate is not None:
        arms += [
            Arm(
                f"{surrogate}-{a}",
                surrogate=surrogate,
                posterior=posterior,
                acquisition=a,
                controller="global_waypoint",
            )
            for a in LEARNED_ACQUISITIONS
        ]
    ref_s, ref_p = REFERENCE
    arms += [
        Arm(
            f"{ref_p}-{a}",
            surrogate=ref_s,
            posterior=ref_p,
            acquisition=a,
            controller="global_waypoint",
        )
        for a in REFERENCE_ACQUISITIONS
    ]
    return Study(
        name="demo",
        arms=arms,
        scenario=scenario,
        scenario_kwargs=kwargs,
        n_robots=n_robots,
        n_iterations=iterations,
        n_trials=trials,
        seed=seed,
        n_source=DRAWS[0] if n_source is None else n_source,
        n_field=DRAWS[1] if n_field is None else n_field,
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


def _check_intact(path: Path) -> None:
    """Refuse a stored demo result that no longer matches its checksum (edited or damaged)."""
    import xarray as xr

    from ..studies.results import verify_checksum

    ds = xr.load_dataset(path, engine="netcdf4")
    verify_checksum(ds, path, fix="pass --rerun to run the demo again")


def _is_demo_config(config: str | None) -> bool:
    """Whether a stored config is a demo study's (`demo_study` names it "demo")."""
    import json

    try:
        return json.loads(config)["name"] == "demo"
    except (TypeError, ValueError, KeyError):
        return False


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

    `surrogate=None` picks CNWF (MC dropout) for the learned arms if its shipped checkpoint
    loads, else runs the exact-posterior arms only; `surrogate="none"` asks for those only;
    another name uses that surrogate with its default posterior. Results already in `out/`
    from the same configuration are reused unless `rerun`; results of another configuration
    are replaced (the demo's folder is its own), except that the same trials asked for with
    fewer trials are kept (docs/faults.md); a `results.nc` the demo did not write is refused.
    """
    from ..errors import UserInputError
    from ..reports import write_report
    from ..reports.tables import Entry

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out} exists and is not a folder")
    kwargs = {} if h is None else {"h": float(h)}
    if surrogate is None:
        surrogate, posterior, note = choose_surrogate(scenario, kwargs)
    elif surrogate == "none":
        surrogate, posterior, note = None, None, "no learned arms, as requested"
    else:
        from ..studies.arm import default_posterior

        posterior, note = default_posterior(surrogate), f"surrogate {surrogate!r} as requested"
    study = demo_study(
        trials, iterations, scenario, seed, h, n_robots, n_source, n_field, surrogate, posterior
    )
    results = out / RESULTS_NAME
    stored = _stored_config(results) if results.exists() else (None, None)
    if results.exists() and not _is_demo_config(stored[0]):
        raise UserInputError(
            f"{results} exists and was not written by the demo; choose another --out, or "
            "move that file away (the demo replaces only its own results)"
        )
    if stored[1] == study.trial_hash() and not rerun:  # its trials will be reused: intact?
        _check_intact(results)
    reused = stored == (study.to_json(), study.trial_hash()) and not rerun
    # the same trials under another trial count are kept (fewer) or extended (more) by the
    # runner; the demo's results of another configuration are replaced
    overwrite = results.exists() and (rerun or stored[1] != study.trial_hash())
    learned = "no learned arms" if surrogate is None else f"{surrogate} + {posterior}"
    if not quiet:
        print(
            f"demo: {scenario}, {n_robots} robots, global waypoint, {trials} trials x "
            f"{iterations} iterations; arms {', '.join(a.label for a in study.arms)} "
            f"({learned}: {note}); executor {executor}"
        )
    t0 = time.perf_counter()
    ds = study.run(
        executor=executor, workers=workers, out=results, progress=not quiet, overwrite=overwrite
    )
    seconds = time.perf_counter() - t0
    entry = Entry(name="demo", ds=ds, path=str(results))
    header = (
        f"Written by `infotaxis-bench demo` ({trials} trials x {iterations} iterations, seed "
        f"{seed}; learned arms: {learned} ({note}); reference arms: BALD, variance and random "
        f"on the exact posterior `exact@smc`). Running the same command again re-creates "
        f"`{RESULTS_NAME}` if it is not there."
    )
    files = write_report(
        [entry],
        out,
        title="Demo: the paper's CNWF-BALD next to the exact posterior",
        notes=[header],
    )
    summary = _summary(
        _verdicts(ds, surrogate, posterior),
        scenario,
        n_robots,
        trials,
        iterations,
        learned,
        note,
        seconds,
        reused,
        files.html,
    )
    return DemoResult(ds, files, summary, surrogate or "none", note, seconds, results, reused)


def _verdicts(ds, surrogate, posterior) -> str:
    """The winner within each posterior's arms, and the paper's method against BALD on the
    exact posterior, paired over the trials."""
    from ..reports.tables import Entry, final_errors, fmt_interval, paired_difference

    labels = [str(v) for v in ds["label"].values]
    groups = []
    if surrogate is not None:
        groups.append((f"{surrogate} + {posterior}", f"{surrogate}-"))
    groups.append(("the exact posterior (exact@smc)", f"{REFERENCE[1]}-"))
    parts, finals = [], {}
    for name, prefix in groups:
        arms = [i for i, lab in enumerate(labels) if lab.startswith(prefix)]
        rows = final_errors([Entry(name="demo", ds=ds.isel(arm=arms))])
        ok = sorted((r for r in rows if np.isfinite(r["final"][0])), key=lambda r: r["final"][0])
        finals.update({r["label"]: r for r in rows})
        if not ok:
            parts.append(f"On {name}: no arm has a finite final error.")
            continue
        win = ok[0]
        text = f"On {name}: winner {win['label']}, final W2 {fmt_interval(*win['final'])}"
        if len(ok) > 1:
            d = paired_difference(ok[1], win)
            if d is not None and np.isfinite(d[1]):
                text += f"; runner-up {ok[1]['label']} worse by {fmt_interval(*d)} paired" + (
                    "" if d[1] > 0 else " (the interval includes 0: not separated)"
                )
        parts.append(text + ".")
    ours, limit = f"{surrogate}-bald", f"{REFERENCE[1]}-bald"
    if surrogate is not None and ours in finals and limit in finals:
        a, b = finals[ours], finals[limit]
        if np.isfinite(a["final"][0]) and np.isfinite(b["final"][0]) and b["final"][0] > 0:
            parts.append(
                f"The paper's method ({ours}) ends at {a['final'][0] / b['final'][0]:.1f}x "
                f"the error of BALD on the exact posterior ({a['final'][0]:.3f} vs "
                f"{b['final'][0]:.3f})."
            )
    return " ".join(parts)


def _summary(
    core, scenario, n_robots, trials, iterations, learned, note, seconds, reused, html_path
) -> str:
    when = "reused from an earlier run" if reused else f"ran in {_duration(seconds)}"
    return (
        f"Demo ({scenario}, {n_robots} robots, global waypoint, {trials} trials x {iterations} "
        f"iterations; learned arms: {learned}, {note}) {when}. {core} Report: {html_path}"
    )


def _duration(s: float) -> str:
    m, sec = divmod(int(round(s)), 60)
    return f"{m} min {sec} s" if m else f"{s:.1f} s"


# ---- CLI -----------------------------------------------------------------------------------------
def add_parser(sub):
    p = sub.add_parser(
        "demo",
        help="run the paper's CNWF-BALD next to the exact posterior and write the report",
        description=(
            "Run the demo study (circle, 5 robots, global waypoint): the paper's CNWF-BALD and "
            "CNWF with random placement (if the shipped CNWF loads), and BALD, variance and "
            "random on the exact posterior exact@smc, on the same trials. Writes results.nc "
            "and a report into --out and prints the winner within each posterior and the "
            f"paper's method against the limit. The default size ({DEFAULT_TRIALS} trials x "
            f"{DEFAULT_ITERATIONS} iterations) takes about two minutes on 2 cores."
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
    p.add_argument("--scenario", default="circle", help=SCENARIO_HELP)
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
        help="surrogate of the learned arms (default: cnwf if its shipped checkpoint loads; "
        "'none': the exact-posterior arms only)",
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
