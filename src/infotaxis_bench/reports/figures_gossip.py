"""Figures of distributed (gossip) studies: per-robot errors against the centralised arm and
the knowledge fraction by lag."""

from __future__ import annotations

import numpy as np
import seaborn as sns
from matplotlib.figure import Figure

from .active import w2_summary
from .base import Entry, arm_labels
from .gossip import centralised_arm, gossip_arms, team_interval
from .plotting import (
    _figure,
)


# ---- distributed runs ----------------------------------------------------------------------------
def gossip_errors(entry: Entry) -> Figure:
    """Per-robot W2 (mean over trials) of each gossip arm against the centralised arm's W2."""
    ds = entry.ds
    arms = gossip_arms(ds)
    labels = arm_labels(ds)
    fig, axes = _figure(1, len(arms), size=(5.6, 4.0))
    its = ds["iteration"].values.astype(int)
    for ax, a in zip(axes.ravel(), arms, strict=False):
        w = ds["w2_robot"].isel(arm=a).transpose("iteration", "trial", "robot").values
        with np.errstate(all="ignore"):
            per_robot = np.nanmean(w, axis=1)
        colors = sns.color_palette("crest", w.shape[2])
        for r in range(w.shape[2]):
            ax.plot(
                its,
                per_robot[:, r],
                color=colors[r],
                lw=0.9,
                alpha=0.8,
                label="each robot" if r == 0 else None,
            )
        m, lo, hi, _ = team_interval(w)
        ax.plot(its, m, color="tab:blue", lw=2.2, label=f"{labels[a]} (mean over robots)")
        ax.fill_between(its, lo, hi, color="tab:blue", alpha=0.15, lw=0)
        c = centralised_arm(ds, a)
        if c is not None:
            cm, clo, chi, _ = w2_summary(ds, c)
            name = labels[c] if "central" in labels[c] else f"{labels[c]} (centralised)"
            ax.plot(its, cm, color="black", lw=2.2, ls="--", label=name)
            ax.fill_between(its, clo, chi, color="black", alpha=0.12, lw=0)
        ax.set_xlabel("iteration")
        ax.set_ylabel("W2 of each robot's estimate")
        ax.set_xticks(its)
        ax.set_title(f"{labels[a]}: per-robot error vs centralised", fontsize=10)
        ax.legend(fontsize=8)
    return fig


def knowledge_vs_lag(entry: Entry) -> Figure:
    """Fraction of each past iteration's measurements that reached each robot by the end."""
    ds = entry.ds
    arms = gossip_arms(ds)
    labels = arm_labels(ds)
    lags = ds["lag"].values.astype(int)
    fig, axes = _figure(size=(5.6, 4.0))
    ax = axes[0, 0]
    pal = sns.color_palette("colorblind", len(arms))
    for col, a in zip(pal, arms, strict=True):
        k = ds["knowledge"].isel(arm=a).transpose("lag", "trial", "robot").values
        with np.errstate(all="ignore"):
            per_robot = np.nanmean(k, axis=1)
        for r in range(k.shape[2]):
            ax.plot(-lags, per_robot[:, r], color=col, lw=0.7, alpha=0.35)
        m, lo, hi, _ = team_interval(k)
        lo, hi = np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)
        ax.plot(-lags, m, color=col, lw=2.2, marker="o", label=f"{labels[a]} (mean; thin: robots)")
        ax.fill_between(-lags, lo, hi, color=col, alpha=0.15, lw=0)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("measurement iteration relative to the final one (-lag)")
    ax.set_ylabel("fraction of those measurements known")
    ax.set_xticks(-lags)
    ax.set_title("Information spread through the team at the final iteration", fontsize=10)
    ax.legend(fontsize=8)
    return fig
