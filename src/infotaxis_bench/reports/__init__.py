"""Reports: tables and seaborn figures from stored result files, written as markdown + html.

`write_report(["results.nc"], "reports/name")` is what `infotaxis-bench report` calls.
"""

from .tables import Entry, Table, mean_interval, summary_paragraph
from .writer import (
    ACTIVE,
    STUDY_TYPES,
    SURROGATE,
    Report,
    ReportFiles,
    build_report,
    load_entries,
    open_results,
    to_html,
    to_markdown,
    write_report,
)

__all__ = [
    "ACTIVE",
    "STUDY_TYPES",
    "SURROGATE",
    "Entry",
    "Report",
    "ReportFiles",
    "Table",
    "build_report",
    "load_entries",
    "mean_interval",
    "open_results",
    "summary_paragraph",
    "to_html",
    "to_markdown",
    "write_report",
]
