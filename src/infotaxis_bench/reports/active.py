"""Tables of active-sensing studies: W2 per iteration, iterations to a target, final errors,
paired differences between arms, the distance driven and the distance to localise, and the
one-paragraph summary naming the winner."""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..stats import mean_interval
from .base import NOT_REACHED, Entry, Table, curve_labels, fmt, fmt_interval


def w2_summary(ds: xr.Dataset, arm: int):
    """Mean, lo, hi, n of W2 over trials per iteration for one arm, each `(iterations,)`."""
    w = ds["w2"].isel(arm=arm).transpose("iteration", "trial").values
    return mean_interval(w, axis=1, nonnegative=True)


def w2_table(entries: list[Entry]) -> Table:
    """Mean W2 per arm (column) per iteration (row) with 95 % t intervals over trials."""
    curves = curve_labels(entries)
    iters = sorted({int(i) for e in entries for i in e.ds["iteration"].values})
    rows = []
    summaries = {}
    for e, a, lab in curves:
        m, lo, hi, _ = w2_summary(e.ds, a)
        summaries[lab] = {
            int(it): (m[j], lo[j], hi[j]) for j, it in enumerate(e.ds["iteration"].values)
        }
    for it in iters:
        row = [str(it)]
        for _, _, lab in curves:
            row.append(fmt_interval(*summaries[lab][it]) if it in summaries[lab] else "")
        rows.append(row)
    ntr = ", ".join(f"{e.name}: {e.ds.sizes['trial']}" for e in entries)
    return Table(
        title="Mean W2 per iteration",
        columns=["iteration"] + [lab for _, _, lab in curves],
        rows=rows,
        note=(
            "Exact W2 between the posterior-mean source and the true source, mean over trials "
            f"with a 95 % Student-t interval in brackets, lower end clipped at 0 (trials: {ntr}). "
            "Iteration 0 is after "
            "the initial measurements."
        ),
        key="w2",
    )


def target_error(entries: list[Entry]) -> tuple[float, str] | None:
    """The best arm's mean W2 after one iteration (lowest over all arms) and that arm's label."""
    best = None
    for e, a, lab in curve_labels(entries):
        its = [int(i) for i in e.ds["iteration"].values]
        if 1 not in its:
            continue
        m = w2_summary(e.ds, a)[0][its.index(1)]
        if np.isfinite(m) and (best is None or m < best[0]):
            best = (float(m), lab)
    return best


def iterations_to_reach(
    mean_curve: np.ndarray, iterations: np.ndarray, target: float
) -> int | None:
    """First iteration whose mean error is at or below `target`, or None."""
    hit = np.flatnonzero(np.asarray(mean_curve) <= target * (1 + 1e-12))
    return int(np.asarray(iterations)[hit[0]]) if len(hit) else None


def has_travel(ds: xr.Dataset) -> bool:
    """Whether a results file records the distance driven (files written before it do not)."""
    return "travel" in ds


def team_distance(ds: xr.Dataset, arm: int) -> np.ndarray:
    """Cumulative team distance `(trial, iteration)`: the sum over robots of the distance each
    drove up to and including that iteration (0 at iteration 0)."""
    t = ds["travel"].isel(arm=arm).transpose("trial", "iteration", "robot").values
    return np.cumsum(np.nansum(t, axis=2), axis=1)


def distance_to_localise(ds: xr.Dataset, arm: int, target: float) -> tuple[np.ndarray, int]:
    """Per trial, the team distance driven until W2 first falls to `target` or below
    (`(trial,)`, inf for a censored trial: W2 never got there), and how many trials got there."""
    w = ds["w2"].isel(arm=arm).transpose("trial", "iteration").values
    dist = team_distance(ds, arm)
    hit = w <= target * (1 + 1e-12)
    first = np.argmax(hit, axis=1)
    reached = hit.any(axis=1)
    out = np.where(reached, dist[np.arange(len(w)), first], np.inf)
    return out, int(reached.sum())


def _median_censored(d: np.ndarray) -> float:
    """The median with censored trials (inf) counted as longer than any other: finite when
    more than half the trials got there."""
    d = np.sort(np.asarray(d, dtype=float))
    m = len(d)
    if m == 0:
        return np.nan
    v = d[(m - 1) // 2] if m % 2 else 0.5 * (d[m // 2 - 1] + d[m // 2])
    return float(v)


def final_errors(entries: list[Entry]) -> list[dict]:
    """Per arm: label, final-iteration mean/interval, and the one-iteration mean."""
    out = []
    for e, a, lab in curve_labels(entries):
        m, lo, hi, n = w2_summary(e.ds, a)
        its = [int(i) for i in e.ds["iteration"].values]
        out.append(
            {
                "label": lab,
                "entry": e,
                "arm": a,
                "final": (float(m[-1]), float(lo[-1]), float(hi[-1])),
                "n": int(n[-1]),
                "initial": float(m[0]),
                "one": float(m[its.index(1)]) if 1 in its else np.nan,
                "mean": m,
                "iterations": np.asarray(its),
                "final_iteration": its[-1],
                "final_per_trial": e.ds["w2"].isel(arm=a, iteration=-1).values.astype(float),
            }
        )
    return out


def paired_difference(r: dict, ref: dict) -> tuple[float, float, float] | None:
    """Mean and 95 % t interval of `final W2(r) - final W2(ref)` over the trials both arms ran
    (arms of one file share each trial's instance and start, so the pairing removes the
    trial-to-trial spread); None for arms of different files."""
    if r["entry"] is not ref["entry"]:
        return None
    d = r["final_per_trial"] - ref["final_per_trial"]
    m, lo, hi, _ = mean_interval(d, axis=0)
    return float(m), float(lo), float(hi)


def _wall_time_per_trial(ds: xr.Dataset, arm: int) -> float:
    if "wall_time" not in ds:
        return np.nan
    wt = ds["wall_time"]
    if "arm" in wt.dims:
        wt = wt.isel(arm=arm)
    if "iteration" in wt.dims:
        wt = wt.sum("iteration", skipna=True)
    if "robot" in wt.dims:
        wt = wt.max("robot", skipna=True)
    return float(wt.mean(skipna=True))


def arm_table(entries: list[Entry]) -> Table:
    """Per arm: components, final error, iterations needed to reach the target, time."""
    target = target_error(entries)
    travel = any(has_travel(e.ds) for e in entries)
    rows = []
    finals = final_errors(entries)
    ranked = sorted((r for r in finals if np.isfinite(r["final"][0])), key=lambda r: r["final"][0])
    for r in finals:
        e, a = r["entry"], r["arm"]
        best = next((b for b in ranked if b["entry"] is e), None)
        if best is None or best is r:
            diff = "(best)" if best is r else "n/a"
        else:
            d = paired_difference(r, best)
            diff = fmt_interval(*d)
        comp = []
        for c in ("acquisition", "posterior", "surrogate", "controller"):
            comp.append(str(e.ds[c].values[a]) if c in e.ds.coords or c in e.ds else "")
        if target is None:
            reach = "n/a (no iteration 1)"
        else:
            k = iterations_to_reach(r["mean"], r["iterations"], target[0])
            reach = NOT_REACHED if k is None else str(k)
        row = [
            r["label"],
            *comp,
            fmt(r["initial"]),
            fmt(r["one"]),
            fmt_interval(*r["final"]),
            diff,
            reach,
        ]
        if travel:
            row += _distance_cells(e.ds, a, target)
        rows.append([*row, fmt(_wall_time_per_trial(e.ds, a))])
    tgt = (
        "" if target is None else f" ({fmt(target[0])}, reached by {target[1]} after one iteration)"
    )
    return Table(
        title="Arms",
        columns=[
            "arm",
            "acquisition",
            "posterior",
            "surrogate",
            "controller",
            "W2 at 0",
            "W2 at 1",
            "final W2 [95 % CI]",
            "minus best, paired [95 % CI]",
            "iterations to reach target",
            *(["team distance / trial", "distance to localise (reached)"] if travel else []),
            "wall time / trial (s)",
        ],
        rows=rows,
        note=(
            "'minus best, paired': the arm's final W2 minus that of the file's best arm, trial "
            "by trial (the arms of a trial share its instance and start), mean with a 95 % t "
            "interval; an interval above 0 means the best arm is better beyond trial noise. "
            "Target: the best arm's mean W2 after one iteration" + tgt + "; 'iterations to "
            "reach target' is the first iteration whose mean W2 is at or below it, "
            f"'{NOT_REACHED}' when no iteration does." + (TRAVEL_NOTE if travel else "")
        ),
        key="arms",
    )


TRAVEL_NOTE = (
    " 'team distance / trial': the distance all robots drove over a trial, along their paths "
    "inside the domain, mean with a 95 % t interval. 'distance to localise': the median over "
    "trials of the team distance driven until W2 first fell to the target or below, with the "
    "trials that never got there (censored) counted as longer than any other, and in brackets "
    "how many trials got there; the median is 'not reached' when half or more did not."
)


def _distance_cells(ds: xr.Dataset, arm: int, target) -> list[str]:
    if not has_travel(ds):
        return ["n/a", "n/a"]
    total = team_distance(ds, arm)[:, -1]
    cells = [fmt_interval(*mean_interval(total, axis=0, nonnegative=True)[:3])]
    if target is None:
        return [*cells, "n/a"]
    d, reached = distance_to_localise(ds, arm, target[0])
    med = _median_censored(d)
    text = NOT_REACHED if not np.isfinite(med) else fmt(med)
    return [*cells, f"{text} ({reached}/{len(d)})"]


def convergence_note(entries: list[Entry]) -> str:
    parts = []
    for e in entries:
        if "converged" not in e.ds:
            continue
        c = e.ds["converged"].values
        c = c[~np.isnan(c.astype(float))] if c.dtype.kind == "f" else c
        total, bad = c.size, int(np.sum(~c.astype(bool)))
        what = (
            "all solves converged"
            if bad == 0
            else f"{bad} of {total} steps had a non-converged solve"
        )
        parts.append(f"{e.name}: {what}" if len(entries) > 1 else what)
    return ("Newton convergence: " + "; ".join(parts) + ".") if parts else ""


def summary_paragraph(entries: list[Entry], surrogate: bool = True) -> str:
    """One paragraph naming the arm with the lowest mean final W2, with numbers (and the
    surrogates used, unless `surrogate=False`)."""
    rows = final_errors(entries)
    if not rows:
        return "No arms."
    ok = [r for r in rows if np.isfinite(r["final"][0])]
    if not ok:
        return "No arm has a finite final error."
    ok.sort(key=lambda r: r["final"][0])
    win = ok[0]
    e0 = entries[0].ds
    surr = (
        sorted({str(v) for e in entries for v in np.atleast_1d(e.ds["surrogate"].values)})
        if "surrogate" in e0.coords or "surrogate" in e0
        else []
    )
    ntrial = sorted({int(e.ds.sizes["trial"]) for e in entries})
    k = win["final_iteration"]
    each = "; ".join(f"{r['label']} {fmt_interval(*r['final'])}" for r in ok)
    text = (
        f"Winner: {win['label']}, with the lowest mean final W2 after {k} iteration(s) over "
        f"{'/'.join(map(str, ntrial))} trial(s). Mean final W2 per arm [95 % interval]: {each}."
    )
    if len(ok) > 1:
        run = ok[1]
        d = paired_difference(run, win)
        if d is not None and np.isfinite(d[1]):
            sep = d[1] > 0
            text += (
                f" Paired over the same trials, the runner-up {run['label']} is worse by "
                f"{fmt_interval(*d)}: "
                + (
                    "the difference is beyond trial noise."
                    if sep
                    else "the interval includes 0, so more trials are needed to separate them."
                )
            )
        elif not np.isfinite(win["final"][1]):
            text += " With one trial there is no interval: run more trials to compare the arms."
        else:
            sep = win["final"][2] < run["final"][1]
            text += (
                f" The winner's interval {'lies below' if sep else 'overlaps'} the runner-up's "
                f"({run['label']})" + ("." if sep else "; more trials are needed to separate them.")
            )
    target = target_error(entries)
    if target is not None:
        slow = []
        for r in ok:
            if r["label"] == target[1]:
                continue
            kk = iterations_to_reach(r["mean"], r["iterations"], target[0])
            slow.append(f"{r['label']} {'never reaches it' if kk is None else f'needs {kk}'}")
        if slow:
            text += (
                f" Against {target[1]}'s one-iteration error ({fmt(target[0])}): "
                + ", ".join(slow)
                + "."
            )
    if surr and surrogate:
        text += f" Surrogate: {', '.join(surr)}."
    return text
