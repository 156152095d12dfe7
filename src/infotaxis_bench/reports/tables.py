"""The report tables under one name: the `Table` renderer, `Entry` and formats (`base.py`),
the tables by study type (`active.py`, `gossip.py`, `surrogate.py`) and the intervals they use
(`infotaxis_bench.stats`).

This module only gathers: every name here is defined in one of those modules, and none of them
imports this one. `writer.py` builds its reports from it, and it is the import path scripts
have used (`from infotaxis_bench.reports.tables import w2_table`).
"""

from ..stats import BOOTSTRAP_DRAWS, BOOTSTRAP_SEED, LEVEL, mean_interval, ratio_interval
from .active import (
    arm_table,
    convergence_note,
    final_errors,
    iterations_to_reach,
    paired_difference,
    summary_paragraph,
    target_error,
    w2_summary,
    w2_table,
)
from .base import NOT_REACHED, Entry, Table, arm_labels, curve_labels, fmt, fmt_interval
from .gossip import centralised_arm, gossip_arms, gossip_table, knowledge_table, team_interval
from .surrogate import (
    forward_error_table,
    posterior_table,
    surrogate_ratio_table,
    surrogate_w2_table,
)

__all__ = [
    "BOOTSTRAP_DRAWS",
    "BOOTSTRAP_SEED",
    "LEVEL",
    "NOT_REACHED",
    "Entry",
    "Table",
    "arm_labels",
    "arm_table",
    "centralised_arm",
    "convergence_note",
    "curve_labels",
    "final_errors",
    "fmt",
    "fmt_interval",
    "forward_error_table",
    "gossip_arms",
    "gossip_table",
    "iterations_to_reach",
    "knowledge_table",
    "mean_interval",
    "paired_difference",
    "posterior_table",
    "ratio_interval",
    "summary_paragraph",
    "surrogate_ratio_table",
    "surrogate_w2_table",
    "target_error",
    "team_interval",
    "w2_summary",
    "w2_table",
]
