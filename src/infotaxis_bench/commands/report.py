"""`infotaxis-bench report`: tables and figures from stored result files, nothing re-run."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Write a self-contained report folder from one or more result files: report.md (figures as
PNG files next to it), report.html (figures inline, one file to send), config.json and the
PNGs. Active-sensing results (from `run` or `demo`) get the W2-per-iteration table, the
iterations each arm needs to reach the best arm's one-iteration error, error curves, a trial
map, the utility with information-gradient arrows and, for gossip runs, per-robot errors and
knowledge fractions. Surrogate evaluations (from `evaluate`) get the Table-I style W2 table,
the CNWF/transformer ratio, forward-model errors and error histograms. Several files are
compared side by side; they must be of one study type.
"""


def add_parser(sub):
    p = sub.add_parser(
        "report",
        help="write a markdown + html report with figures from result .nc files",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("results", nargs="+", metavar="RESULTS.nc", help="result file(s) to report")
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default: reports/<name of the first file>)",
    )
    p.add_argument(
        "--trial",
        type=int,
        default=None,
        help="trial index for the map figures (default: the median-error trial of the best arm)",
    )
    p.add_argument("--title", default=None, help="report title (default: from the study name)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    return p


def run(args) -> int:
    from pathlib import Path

    from ..reports import load_entries, write_report

    entries = load_entries(args.results)  # read once and checked (their checksums too)
    for e in entries:
        _check_errors_finite(e.ds, e.path)
    out = Path(args.out) if args.out else Path("reports") / Path(args.results[0]).stem
    files = write_report(entries, out, trial=args.trial, title=args.title)
    if not args.quiet:
        print(files.report.summary or files.report.title)
        print(f"wrote {files.markdown} and {files.html} ({len(files.figures)} figures)")
    return 0


def _check_errors_finite(ds, path) -> None:
    """Refuse an active-sensing result with no finite final W2 in any arm (nothing to rank:
    the report would fail on an all-NaN slice)."""
    import numpy as np

    from ..errors import UserInputError

    if ds.attrs.get("study_type") != "active_sensing":
        return
    w2 = ds["w2"]
    if "iteration" not in w2.dims or w2.sizes["iteration"] == 0:
        return
    final = np.asarray(w2.isel(iteration=-1).values, dtype=float)
    if not np.isfinite(final).any():
        every = np.isfinite(np.asarray(w2.values, dtype=float)).any()
        which = "every final-iteration W2" if every else "every W2 value"
        raise UserInputError(
            f"{path}: {which} is NaN (no trial of any arm has a finite final error), so "
            "there is nothing to rank or report; re-run the study (--overwrite)"
        )
