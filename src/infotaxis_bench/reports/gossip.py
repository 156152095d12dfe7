"""Tables of distributed (gossip) studies: per-robot errors against the centralised arm, and
the knowledge fractions by lag."""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..stats import mean_interval
from .active import w2_summary
from .base import Entry, Table, arm_labels, fmt, fmt_interval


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
