"""Summary tables of result datasets: means with 95 % intervals, iterations to a target, ratios.

Everything here is a pure function of stored results (`xarray.Dataset`s as written by
`infotaxis-bench run`, `demo` or `evaluate`); nothing is re-run. Intervals are two-sided
Student-t intervals of the mean over trials (or test instances) unless a table says otherwise;
ratios of means get a percentile bootstrap interval with a fixed seed, so a report is a
deterministic function of its input files.
"""

from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy import stats

LEVEL = 0.95
NOT_REACHED = "not reached"
BOOTSTRAP_SEED = 0
BOOTSTRAP_DRAWS = 2000


# ---- a table that renders to markdown and html ---------------------------------------------------
@dataclass
class Table:
    """A titled table of strings; `note` is a sentence printed under it."""

    title: str
    columns: list[str]
    rows: list[list[str]]
    note: str = ""
    key: str = ""  # short identifier (used by tests and for anchors)

    def to_markdown(self) -> str:
        def cell(s: str) -> str:
            return str(s).replace("|", "\\|").replace("\n", " ")

        lines = [
            "| " + " | ".join(cell(c) for c in self.columns) + " |",
            "|" + "|".join("---:" if r else "---" for r in self.numeric_columns()) + "|",
        ]
        lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in self.rows]
        return "\n".join(lines)

    def numeric_columns(self) -> list[bool]:
        """Columns whose cells are all numbers (or empty / n/a): right-aligned."""
        num = re.compile(r"^(|n/a.*|\(best\)|not reached|[-+]?\d[\d.eE+-]*( \[.*\])?)$")
        return [
            i > 0 and all(num.match(str(row[i]).strip()) for row in self.rows)
            for i in range(len(self.columns))
        ]

    def to_html(self) -> str:
        right = self.numeric_columns()

        def td(i: int, c) -> str:
            style = ' class="num"' if right[i] else ""
            return f"<td{style}>{html.escape(str(c))}</td>"

        head = "".join(f"<th>{html.escape(str(c))}</th>" for c in self.columns)
        body = "".join(
            "<tr>" + "".join(td(i, c) for i, c in enumerate(row)) + "</tr>" for row in self.rows
        )
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


@dataclass
class Entry:
    """One input file of a report: its short name and its dataset."""

    name: str
    ds: xr.Dataset
    path: str = ""
    meta: dict = field(default_factory=dict)


# ---- statistics ----------------------------------------------------------------------------------
def mean_interval(
    values: np.ndarray, axis: int = -1, level: float = LEVEL, nonnegative: bool = False
):
    """Mean, lower and upper bound of a Student-t interval, and the count, along `axis`.

    NaNs are ignored (padded or failed trials). With fewer than two finite values the bounds
    are NaN (no interval can be stated). `nonnegative=True` (errors, distances, fractions)
    clips the lower bound at 0, where the quantity's range ends.
    """
    v = np.asarray(values, dtype=float)
    n = np.sum(np.isfinite(v), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(np.isfinite(v), v, 0.0).sum(axis=axis)
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(v), v - np.expand_dims(mean, axis), 0.0)
        var = np.where(n > 1, (dev**2).sum(axis=axis) / np.maximum(n - 1, 1), np.nan)
        half = stats.t.ppf(0.5 + level / 2, np.maximum(n - 1, 1)) * np.sqrt(var / np.maximum(n, 1))
    half = np.where(n > 1, half, np.nan)
    lo = mean - half
    if nonnegative:
        lo = np.where(np.isnan(lo), lo, np.maximum(lo, 0.0))
    return mean, lo, mean + half, n


def ratio_interval(
    num: np.ndarray, den: np.ndarray, level: float = LEVEL, seed: int = BOOTSTRAP_SEED
) -> tuple[float, float, float]:
    """Ratio of means `mean(num) / mean(den)` of paired samples, with a percentile bootstrap
    interval (`scipy.stats.bootstrap`, `paired=True`: resampling is over pairs, since the
    same test instances or trials were scored by both sides).

    Pairs with a NaN on either side are dropped.
    """
    num, den = np.asarray(num, float), np.asarray(den, float)
    ok = np.isfinite(num) & np.isfinite(den)
    num, den = num[ok], den[ok]
    if len(num) == 0 or den.mean() == 0:
        return np.nan, np.nan, np.nan
    r = float(num.mean() / den.mean())
    if len(num) < 2:
        return r, np.nan, np.nan

    def ratio(a, b, axis=-1):
        with np.errstate(invalid="ignore", divide="ignore"):
            return a.mean(axis=axis) / b.mean(axis=axis)

    res = stats.bootstrap(
        (num, den),
        ratio,
        paired=True,
        vectorized=True,
        n_resamples=BOOTSTRAP_DRAWS,
        confidence_level=level,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return r, float(ci.low), float(ci.high)


def fmt(x: float) -> str:
    """Three significant digits; 'n/a' for NaN."""
    x = float(x)
    if not np.isfinite(x):
        return "n/a"
    return f"{x:.3g}"


def fmt_interval(mean: float, lo: float, hi: float) -> str:
    if not np.isfinite(lo) or not np.isfinite(hi):
        return fmt(mean)
    return f"{fmt(mean)} [{fmt(lo)}, {fmt(hi)}]"


# ---- active-sensing results ----------------------------------------------------------------------
def arm_labels(ds: xr.Dataset) -> list[str]:
    """Human-readable arm names: the `label` coordinate, else the `arm` coordinate."""
    src = ds["label"] if "label" in ds.coords or "label" in ds else ds["arm"]
    return [str(v) for v in np.atleast_1d(src.values)]


def curve_labels(entries: list[Entry]) -> list[tuple[Entry, int, str]]:
    """(entry, arm index, label) for every arm of every entry; labels carry the file name
    when several files are compared."""
    out = []
    for e in entries:
        for i, lab in enumerate(arm_labels(e.ds)):
            out.append((e, i, lab if len(entries) == 1 else f"{e.name}: {lab}"))
    return out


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
        rows.append(
            [
                r["label"],
                *comp,
                fmt(r["initial"]),
                fmt(r["one"]),
                fmt_interval(*r["final"]),
                diff,
                reach,
                fmt(_wall_time_per_trial(e.ds, a)),
            ]
        )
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
            "wall time / trial (s)",
        ],
        rows=rows,
        note=(
            "'minus best, paired': the arm's final W2 minus that of the file's best arm, trial "
            "by trial (the arms of a trial share its instance and start), mean with a 95 % t "
            "interval; an interval above 0 means the best arm is better beyond trial noise. "
            "Target: the best arm's mean W2 after one iteration" + tgt + "; 'iterations to "
            "reach target' is the first iteration whose mean W2 is at or below it, "
            f"'{NOT_REACHED}' when no iteration does."
        ),
        key="arms",
    )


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


# ---- gossip --------------------------------------------------------------------------------------
def gossip_arms(ds: xr.Dataset) -> list[int]:
    """Arms with per-robot errors (distributed runs)."""
    if "w2_robot" not in ds:
        return []
    w = ds["w2_robot"].transpose("arm", ...).values
    return [a for a in range(ds.sizes["arm"]) if np.any(np.isfinite(w[a]))]


def centralised_arm(ds: xr.Dataset, gossip_arm: int) -> int | None:
    """The centralised arm to compare a gossip arm with: same acquisition if there is one."""
    g = set(gossip_arms(ds))
    cands = [a for a in range(ds.sizes["arm"]) if a not in g]
    if not cands:
        return None
    if "acquisition" in ds.coords or "acquisition" in ds:
        acq = ds["acquisition"].values
        same = [a for a in cands if acq[a] == acq[gossip_arm]]
        if same:
            return same[0]
    return cands[0]


def team_interval(values: np.ndarray):
    """Mean and 95 % t interval over trials of the team mean: `values (x, trial, robot)` are
    averaged over robots within each trial first (robots of one trial are not independent)."""
    with np.errstate(all="ignore"):
        per_trial = np.nanmean(values, axis=2)
    return mean_interval(per_trial, axis=1, nonnegative=True)


def gossip_table(e: Entry) -> Table | None:
    ds = e.ds
    arms = gossip_arms(ds)
    if not arms:
        return None
    labels = arm_labels(ds)
    cols = ["iteration"]
    series = []
    for a in arms:
        w = ds["w2_robot"].isel(arm=a).transpose("iteration", "trial", "robot").values
        robot_mean = np.nanmean(w, axis=1)  # (iteration, robot), over trials
        m, lo, hi, _ = team_interval(w)
        series.append((m, lo, hi, np.nanmin(robot_mean, 1), np.nanmax(robot_mean, 1)))
        cols += [f"{labels[a]}: per-robot W2 [95 % CI]", f"{labels[a]}: robot range"]
        c = centralised_arm(ds, a)
        if c is not None:
            cm, clo, chi, _ = w2_summary(ds, c)
            series.append((cm, clo, chi))
            cols.append(labels[c] if "central" in labels[c] else f"{labels[c]} (centralised)")
    rows = []
    for j, it in enumerate(ds["iteration"].values):
        row = [str(int(it))]
        for s in series:
            row.append(fmt_interval(s[0][j], s[1][j], s[2][j]))
            if len(s) == 5:
                row.append(f"{fmt(s[3][j])} – {fmt(s[4][j])}")
        rows.append(row)
    return Table(
        title="Distributed runs: per-robot error against the centralised error",
        columns=cols,
        rows=rows,
        note=(
            "Per-robot W2: each robot's own posterior-mean source against the truth, averaged "
            "over the team, then mean over trials with a 95 % t interval over trials; robot "
            "range: lowest and highest per-robot mean over trials."
        ),
        key="gossip",
    )


def knowledge_table(e: Entry) -> Table | None:
    ds = e.ds
    arms = gossip_arms(ds)
    if not arms or "knowledge" not in ds:
        return None
    labels = arm_labels(ds)
    lags = [int(v) for v in ds["lag"].values]
    cols = ["lag"] + [f"{labels[a]}: fraction reached [95 % CI]" for a in arms]
    stats_ = []
    for a in arms:
        k = ds["knowledge"].isel(arm=a).transpose("lag", "trial", "robot").values
        m, lo, hi, n = team_interval(k)
        stats_.append((m, np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0), n))
    rows = [
        [str(lag)] + [fmt_interval(s[0][j], s[1][j], s[2][j]) for s in stats_]
        for j, lag in enumerate(lags)
    ]
    return Table(
        title="Knowledge fraction at the final iteration",
        columns=cols,
        rows=rows,
        note=(
            "Fraction of the measurements taken `lag` iterations before the final one that had "
            "reached a robot by the final iteration: team average per trial, then mean over "
            "trials with a 95 % t interval (clipped to [0, 1])."
        ),
        key="knowledge",
    )


# ---- surrogate evaluations -----------------------------------------------------------------------
def _models(ds: xr.Dataset) -> list[str]:
    return [str(v) for v in np.atleast_1d(ds["model"].values)]


def _m_values(ds: xr.Dataset) -> list:
    return (
        [v.item() if hasattr(v, "item") else v for v in np.atleast_1d(ds["m"].values)]
        if "m" in ds.dims
        else [None]
    )


def _select(ds: xr.Dataset, var: str, model: int, m_index: int | None) -> np.ndarray:
    da = ds[var].isel(model=model)
    if m_index is not None and "m" in da.dims:
        da = da.isel(m=m_index)
    return np.ravel(da.values)


def surrogate_w2_table(entries: list[Entry]) -> Table:
    """Table-I style: W2^2 and W2 (mean, 95 % interval) per model at each sensor count m."""
    rows = []
    for e in entries:
        ds = e.ds
        for mi, m in enumerate(_m_values(ds)):
            for k, name in enumerate(_models(ds)):
                row = [] if len(entries) == 1 else [e.name]
                row += [name, "" if m is None else str(m)]
                for var in ("w2_sq", "w2"):
                    if var in ds:
                        v = _select(ds, var, k, None if m is None else mi)
                        mean, lo, hi, n = mean_interval(v, axis=0, nonnegative=True)
                        row.append(fmt_interval(mean, lo, hi))
                    else:
                        row.append("n/a")
                mm = None if m is None else mi
                row.append(str(int(np.sum(np.isfinite(_select(ds, "w2_sq", k, mm))))))
                if "converged" in ds:
                    c = _select(ds, "converged", k, mm).astype(float)
                    row.append(f"{100 * np.nanmean(c):.0f} %")
                else:
                    row.append("n/a")
                rows.append(row)
    cols = (["file"] if len(entries) > 1 else []) + [
        "model",
        "sensors m",
        "W2² [95 % CI]",
        "W2 [95 % CI]",
        "test instances",
        "Newton converged",
    ]
    return Table(
        title="Source reconstruction (paper Table I style)",
        columns=cols,
        rows=rows,
        note=(
            "Exact Wasserstein-2 between the predicted and the true source over held-out test "
            "instances; W2² is the squared distance (the paper's Table I unit is ambiguous, both "
            "are shown). Mean with a 95 % Student-t interval, lower end clipped at 0."
        ),
        key="table1",
    )


def _find_model(names: list[str], want: str) -> int | None:
    for i, n in enumerate(names):
        if n.lower() == want or n.lower().startswith(want):
            return i
    return None


def surrogate_ratio_table(entries: list[Entry]) -> Table | None:
    """CNWF / transformer ratio of mean W2² and mean W2 per m (paired bootstrap interval)."""
    rows = []
    for e in entries:
        ds = e.ds
        names = _models(ds)
        c, t = _find_model(names, "cnwf"), _find_model(names, "transformer")
        if c is None or t is None:
            continue
        for mi, m in enumerate(_m_values(ds)):
            row = [] if len(entries) == 1 else [e.name]
            row.append("" if m is None else str(m))
            for var in ("w2_sq", "w2"):
                if var not in ds:
                    row.append("n/a")
                    continue
                mm = None if m is None else mi
                row.append(
                    fmt_interval(*ratio_interval(_select(ds, var, c, mm), _select(ds, var, t, mm)))
                )
            rows.append(row)
    if not rows:
        return None
    cols = (["file"] if len(entries) > 1 else []) + [
        "sensors m",
        "W2² ratio CNWF/transformer",
        "W2 ratio CNWF/transformer",
    ]
    return Table(
        title="CNWF / transformer",
        columns=cols,
        rows=rows,
        note=(
            "Ratio of mean errors over the same test instances; interval: percentile bootstrap "
            f"over instances ({BOOTSTRAP_DRAWS} draws, seed {BOOTSTRAP_SEED}). "
            "Below 1 favours CNWF."
        ),
        key="ratio",
    )


def forward_error_table(entries: list[Entry]) -> Table | None:
    """Relative field errors: of G(f_hat) (the full pipeline) and of G(f_true) (forward model)."""
    if not any(v in e.ds for e in entries for v in ("field_error", "forward_error")):
        return None
    rows = []
    for e in entries:
        ds = e.ds
        for mi, m in enumerate(_m_values(ds)):
            for k, name in enumerate(_models(ds)):
                row = [] if len(entries) == 1 else [e.name]
                row += [name, "" if m is None else str(m)]
                for var in ("field_error", "forward_error"):
                    if var in ds:
                        v = _select(ds, var, k, None if m is None else mi)
                        row.append(fmt_interval(*mean_interval(v, axis=0, nonnegative=True)[:3]))
                    else:
                        row.append("n/a")
                rows.append(row)
    cols = (["file"] if len(entries) > 1 else []) + [
        "model",
        "sensors m",
        "field error of G(f̂) [95 % CI]",
        "forward error of G(f_true) [95 % CI]",
    ]
    return Table(
        title="Forward-model error",
        columns=cols,
        rows=rows,
        note=(
            "Relative error of the predicted field against the true field: with the predicted "
            "source G(f̂), and with the true source G(f_true) (the forward model alone; n/a for "
            "a model without one)."
        ),
        key="forward",
    )


def posterior_table(entries: list[Entry]) -> Table | None:
    """Posterior scores (`evaluate --draws`): W2 of draws and mean, spread, calibration, log
    score and 90 % coverage per model and m."""
    if not any("log_score" in e.ds for e in entries):
        return None
    rows = []
    for e in entries:
        ds = e.ds
        if "log_score" not in ds:
            continue
        names = json.loads(ds.attrs.get("posteriors", "{}") or "{}")
        for mi, m in enumerate(_m_values(ds)):
            for k, name in enumerate(_models(ds)):
                mm = None if m is None else mi
                row = [] if len(entries) == 1 else [e.name]
                row += [f"{name} ({names.get(name, '?')})", "" if m is None else str(m)]
                for var in ("post_w2_sq", "post_mean_w2_sq", "spread_w2_sq"):
                    v = _select(ds, var, k, mm)
                    row.append(fmt_interval(*mean_interval(v, axis=0, nonnegative=True)[:3]))
                ratio = np.nanmean(_select(ds, "post_mean_w2_sq", k, mm)) / np.nanmean(
                    _select(ds, "spread_w2_sq", k, mm)
                )
                row.append(f"{ratio:.3g}")
                for var in ("log_score", "coverage90"):
                    row.append(fmt_interval(*mean_interval(_select(ds, var, k, mm), axis=0)[:3]))
                rows.append(row)
    cols = (["file"] if len(entries) > 1 else []) + [
        "model (posterior)",
        "sensors m",
        "E W2²(f_s, f) [95 % CI]",
        "W2²(mean, f)",
        "spread E W2²(f_s, mean)",
        "mean / spread",
        "log score (nats/reading)",
        "90 % coverage",
    ]
    return Table(
        title="Posteriors",
        columns=cols,
        rows=rows,
        note=(
            "Posterior draws scored against the truth: W2² of each source draw and of the draws' "
            "mean to the true source, and the draws' own spread about their mean. For a "
            "calibrated posterior mean/spread is near 1 (much larger: over-confident). Log "
            "score and coverage are for held-out noisy readings at random points under the "
            "sampled predictive (higher log score is better; coverage 0.90 when calibrated)."
        ),
        key="posterior",
    )
