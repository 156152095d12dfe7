"""What every report table builds on: the `Table` renderer (markdown and html), the report's
input `Entry`, number formats and arm labels. The tables themselves live by study type:
`active.py` (active-sensing studies), `gossip.py` (distributed studies), `surrogate.py`
(surrogate evaluations); statistics in `infotaxis_bench.stats`; `tables.py` gathers them.

Everything is a pure function of stored results (`xarray.Dataset`s as written by
`infotaxis-bench run`, `demo` or `evaluate`); nothing is re-run. Intervals are two-sided
Student-t intervals of the mean over trials (or test instances) unless a table says otherwise;
ratios of means get a percentile bootstrap interval with a fixed seed, so a report is a
deterministic function of its input files.
"""

from __future__ import annotations

import html
import re
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

NOT_REACHED = "not reached"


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
