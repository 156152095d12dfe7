"""Report writer: result netCDF files -> a self-contained folder.

`write_report(paths, out)` reads one or more result files (active-sensing studies from
`infotaxis-bench run` / `demo`, or surrogate evaluations from `infotaxis-bench evaluate`),
checks them, and writes into `out/`:

* `report.md` — config, tables and the figures referenced as PNG files next to it;
* `report.html` — the same content with the figures inline (base64), one file to send;
* `config.json` — each input's study config (and attributes), keyed by file name;
* one PNG per figure.

Each file is written atomically (`paths.atomic_write`). The report is a function of the input
files alone: nothing is re-run, intervals use fixed seeds.

Size: one renderer (markdown and self-contained html) for every study type; the tables and figures it places live in their own modules.
"""

from __future__ import annotations

import base64
import html
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from .. import __version__
from ..errors import UserInputError
from ..paths import atomic_write
from ..studies.results import verify_checksum
from . import figures as F
from . import tables as T
from .tables import Entry, Table

ACTIVE = "active_sensing"
SURROGATE = "surrogate_evaluation"
STUDY_TYPES = (ACTIVE, SURROGATE)
# what a report needs from each study type (optional variables add sections)
REQUIRED = {
    ACTIVE: ("w2", "position", "source_estimate", "triangles"),
    SURROGATE: ("w2_sq",),
}
REQUIRED_DIMS = {ACTIVE: ("arm", "trial", "iteration"), SURROGATE: ("model",)}
NOT_RESULTS = (
    "{path} is not a results file: it has no 'study_type' attribute (a dataset from "
    "`infotaxis-bench generate`?); expected the output of `infotaxis-bench run`, `demo` or "
    "`evaluate`"
)


# ---- reading -------------------------------------------------------------------------------------
def open_results(path: str | Path) -> Entry:
    """Read and check one result file (its `data_checksum` too: an edited or damaged file is
    refused); a mistake of the caller raises `UserInputError`."""
    p = Path(path)
    if not p.exists():
        raise UserInputError(f"no such file: {p}")
    if p.is_dir():
        raise UserInputError(f"{p} is a directory; expected a results .nc file")
    try:
        ds = xr.load_dataset(p, engine="netcdf4")
    except Exception:  # netCDF4 raises OSError / ValueError / RuntimeError for foreign files
        raise UserInputError(
            f"{p} is not a netCDF file; expected a results .nc written by `infotaxis-bench "
            "run`, `demo` or `evaluate`"
        ) from None
    kind = ds.attrs.get("study_type")
    if kind is None:
        raise UserInputError(NOT_RESULTS.format(path=p))
    if kind not in STUDY_TYPES:
        raise UserInputError(f"{p} has study_type {kind!r}; reports know: {', '.join(STUDY_TYPES)}")
    missing = [v for v in REQUIRED[kind] if v not in ds.variables]
    missing += [f"dimension {d}" for d in REQUIRED_DIMS[kind] if d not in ds.dims]
    if kind == ACTIVE and not {"x", "y"} <= set(ds.variables):
        missing.append("node coordinates x, y")
    if missing:
        raise UserInputError(
            f"{p} is a {kind} file without {', '.join(missing)}; it cannot be reported "
            "(written by an older version, or truncated?)"
        )
    verify_checksum(ds, p)
    return Entry(name=p.stem, ds=ds, path=str(p))


def load_entries(paths: list[str | Path]) -> list[Entry]:
    """Open several result files; they must all be of one study type."""
    if not paths:
        raise UserInputError("no results files given")
    entries = [open_results(p) for p in paths]
    kinds = {e.ds.attrs["study_type"] for e in entries}
    if len(kinds) > 1:
        which = ", ".join(f"{e.path} is {e.ds.attrs['study_type']}" for e in entries)
        raise UserInputError(f"cannot compare results of different study types: {which}")
    seen: dict[str, int] = {}
    for e in entries:  # unique short names (two files may share a stem)
        k = seen.get(e.name, 0)
        seen[e.name] = k + 1
        if k:
            e.name = f"{e.name}-{k + 1}"
    return entries


# ---- report content ------------------------------------------------------------------------------
@dataclass
class Figure:
    name: str  # file name, e.g. "error_vs_iteration.png"
    caption: str
    png: bytes


@dataclass
class Report:
    """Ordered blocks: ("h", level, text) | ("p", text) | ("table", Table) | ("figure", Figure)
    | ("code", text)."""

    title: str
    blocks: list[tuple] = field(default_factory=list)
    tables: dict[str, Table] = field(default_factory=dict)
    figures: list[Figure] = field(default_factory=list)
    config: dict = field(default_factory=dict)
    summary: str = ""

    def h(self, text: str, level: int = 2) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        if text:
            self.blocks.append(("p", text))

    def table(self, t: Table | None, key: str | None = None) -> None:
        if t is None:
            return
        self.blocks.append(("table", t))
        self.tables[key or t.key] = t

    def figure(self, name: str, caption: str, fig) -> None:
        if fig is None:
            return
        f = Figure(name, caption, F.png_bytes(fig))
        self.figures.append(f)
        self.blocks.append(("figure", f))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))


def _attr(ds: xr.Dataset, key: str, default: str = "") -> str:
    v = ds.attrs.get(key, default)
    return str(v)


def _config_of(ds: xr.Dataset):
    raw = ds.attrs.get("config")
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except (TypeError, ValueError):
        return str(raw)


def _sources_table(entries: list[Entry]) -> Table:
    kind = entries[0].ds.attrs["study_type"]
    rows = []
    for e in entries:
        ds = e.ds
        if kind == ACTIVE:
            shape = (
                f"{ds.sizes['arm']} arms, {ds.sizes['trial']} trials, "
                f"{ds.sizes['iteration'] - 1} iterations, {ds.sizes.get('robot', '?')} robots"
            )
        else:
            models = ", ".join(str(v) for v in np.atleast_1d(ds["model"].values))
            ms = (
                ", ".join(str(int(v)) for v in np.atleast_1d(ds["m"].values))
                if "m" in ds.dims
                else "-"
            )
            shape = f"models {models}; {ds.sizes.get('test', '?')} test instances; m = {ms}"
        rows.append(
            [
                e.name,
                _attr(ds, "study", "-"),
                _attr(ds, "scenario", "-"),
                shape,
                _attr(ds, "seed", _attr(ds, "test_seed", "-")),
                _attr(ds, "package_version", "-"),
                _attr(ds, "git_commit", "-")[:12],
            ]
        )
    return Table(
        title="Inputs",
        columns=["file", "study", "scenario", "size", "seed", "package", "commit"],
        rows=rows,
        key="inputs",
    )


def _active_report(rep: Report, entries: list[Entry], trial: int | None) -> None:
    rep.summary = T.summary_paragraph(entries)
    rep.h("Summary")
    rep.p(rep.summary)
    rep.p(T.convergence_note(entries))
    rep.h("Source error per iteration")
    rep.table(T.w2_table(entries))
    rep.figure(
        "error_vs_iteration.png",
        "Mean W2 between the posterior-mean source and the true source per iteration; bands are "
        "95 % Student-t intervals over trials"
        + ("; one line style per file." if len(entries) > 1 else "."),
        F.error_curves(entries),
    )
    rep.table(T.arm_table(entries))
    for e in entries:
        ds = e.ds
        pre = "" if len(entries) == 1 else f"{e.name}-"
        if len(entries) > 1:
            rep.h(f"{e.name}", 2)
        if trial is None:
            t = F.pick_trial(ds)
            why = "the trial with the median final error of the best arm"
        else:
            if not 0 <= trial < ds.sizes["trial"]:
                raise UserInputError(
                    f"--trial {trial} is out of range for {e.path} ({ds.sizes['trial']} trials: 0.."
                    f"{ds.sizes['trial'] - 1})"
                )
            t, why = trial, "chosen with --trial"
        tid = int(ds["trial"].values[t])
        rep.h(f"One trial on the mesh (trial {tid})", 3)
        rep.figure(
            f"{pre}trial_map.png",
            f"Trial {tid} ({why}). Colour: each arm's final predicted source (posterior mean); "
            "white contours: the true (observed) field; black lines: robot paths, open circles "
            "start, squares end; red crosses: true source centres.",
            F.trial_map(e, t),
        )
        a = F.utility_arm(ds)
        if a is not None:
            domain = F.domain_of(ds)
            rep.figure(
                f"{pre}utility_map.png",
                f"The last computed utility of arm {T.arm_labels(ds)[a]} in trial {tid} over the "
                "domain, with the true field as contours and the information-gradient direction "
                "at the robots (red arrows; recovered P1 gradient of the stored utility).",
                F.utility_map(e, t, a, domain=domain),
            )
        if T.gossip_arms(ds):
            rep.h("Distributed runs", 3)
            rep.table(T.gossip_table(e), key=f"{pre}gossip")
            rep.figure(
                f"{pre}gossip_errors.png",
                "Each robot's W2 (thin lines, mean over trials), their mean with a 95 % band, "
                "and the centralised arm's W2 (dashed).",
                F.gossip_errors(e),
            )
            if "knowledge" in ds:
                rep.table(T.knowledge_table(e), key=f"{pre}knowledge")
                rep.figure(
                    f"{pre}knowledge_vs_lag.png",
                    "Fraction of the measurements taken `lag` iterations before the final one "
                    "that reached each robot by the final iteration (thin: robots; thick: mean "
                    "with a 95 % band).",
                    F.knowledge_vs_lag(e),
                )


def _surrogate_report(rep: Report, entries: list[Entry]) -> None:
    rep.h("Source reconstruction")
    rep.table(T.surrogate_w2_table(entries))
    rep.table(T.surrogate_ratio_table(entries))
    rep.figure(
        "error_histograms.png",
        "Per-instance W2 of each model on the held-out test instances, one panel per number of "
        "sensors m.",
        F.surrogate_histograms(entries),
    )
    rep.figure(
        "error_vs_m.png",
        "Mean W2 per model against the number of sensors, with 95 % bands.",
        F.surrogate_error_vs_m(entries),
    )
    rep.h("Forward model")
    rep.table(T.forward_error_table(entries))
    post = T.posterior_table(entries)
    if post is not None:
        rep.h("Posteriors")
        rep.table(post)


def shown_path(path: str | Path) -> str:
    """A file's path as a report names it: relative to the working folder when inside it (the
    command as it was typed from the project root), else absolute."""
    p = Path(path).resolve()
    try:
        return p.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return p.as_posix()


def build_report(
    entries: list[Entry],
    trial: int | None = None,
    title: str | None = None,
    notes: list[str] | None = None,
) -> Report:
    """The report content (tables, figures as PNG bytes) of checked entries; `notes` are
    paragraphs placed under the title. Its first line names the result files by their paths
    (`shown_path`), so the command that regenerates the report can be copied; the report
    folder is left out, so the report is the same wherever it is written."""
    kind = entries[0].ds.attrs["study_type"]
    names = ", ".join(dict.fromkeys(_attr(e.ds, "study", e.name) for e in entries))
    what = "Active-sensing study" if kind == ACTIVE else "Surrogate evaluation"
    rep = Report(title or f"{what}: {names}")
    shown = [shown_path(e.path) for e in entries]
    rep.p(
        f"Generated by infotaxis-bench {__version__} from "
        + ", ".join(f"`{s}`" for s in shown)
        + " alone (no re-running); regenerate with `infotaxis-bench report "
        + " ".join(shown)
        + " --out FOLDER`."
    )
    for note in notes or []:
        rep.p(note)
    rep.table(_sources_table(entries))
    if kind == ACTIVE:
        _active_report(rep, entries, trial)
    else:
        _surrogate_report(rep, entries)
    rep.h("Configuration")
    for e in entries:
        cfg = _config_of(e.ds)
        attrs = {
            k: (v.item() if hasattr(v, "item") else v)
            for k, v in e.ds.attrs.items()
            if k != "config"
        }
        rep.config[e.name] = {"attrs": attrs, "config": cfg}
        if len(entries) > 1:
            rep.p(f"**{e.name}**")
        rep.code(json.dumps(cfg if cfg is not None else attrs, indent=2, default=str))
    rep.p("The same, with all file attributes, is in `config.json`.")
    return rep


# ---- rendering -----------------------------------------------------------------------------------
def to_markdown(rep: Report) -> str:
    out = [f"# {rep.title}", ""]
    for b in rep.blocks:
        if b[0] == "h":
            out += ["#" * b[1] + " " + b[2], ""]
        elif b[0] == "p":
            out += [b[1], ""]
        elif b[0] == "table":
            t: Table = b[1]
            out += [f"**{t.title}**", "", t.to_markdown(), ""]
            if t.note:
                out += [f"*{t.note}*", ""]
        elif b[0] == "figure":
            f: Figure = b[1]
            out += [f"![{f.name}]({f.name})", "", f"*{f.caption}*", ""]
        elif b[0] == "code":
            out += ["```json", b[1], "```", ""]
    return "\n".join(out).rstrip() + "\n"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
table{border-collapse:collapse;margin:.5em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left}
td.num{text-align:right;font-variant-numeric:tabular-nums}
th{background:#f3f3f3}
figure{margin:1em 0}img{max-width:100%}
figcaption,.note{color:#555;font-size:.9em}
pre{background:#f6f6f6;padding:.8em;overflow-x:auto;font-size:.85em}
code{background:#f3f3f3;padding:0 .2em}
"""


def _inline(text: str) -> str:
    """Escape, then the two inline markups the report text uses: `code` and **bold**."""
    s = html.escape(text)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)


def to_html(rep: Report) -> str:
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(rep.title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(rep.title)}</h1>",
    ]
    for b in rep.blocks:
        if b[0] == "h":
            out.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
        elif b[0] == "p":
            out.append(f"<p>{_inline(b[1])}</p>")
        elif b[0] == "table":
            t: Table = b[1]
            out.append(f"<h4>{html.escape(t.title)}</h4>{t.to_html()}")
            if t.note:
                out.append(f'<p class="note">{_inline(t.note)}</p>')
        elif b[0] == "figure":
            f: Figure = b[1]
            data = base64.b64encode(f.png).decode("ascii")
            out.append(
                f'<figure><img alt="{html.escape(f.name)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{_inline(f.caption)}</figcaption></figure>"
            )
        elif b[0] == "code":
            out.append(f"<pre><code>{html.escape(b[1])}</code></pre>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


@dataclass
class ReportFiles:
    out: Path
    markdown: Path
    html: Path
    config: Path
    figures: list[Path]
    report: Report


def _write_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


MANIFEST = ".report-files"


def _prune_stale(out: Path, written: list[str]) -> None:
    """Remove files an earlier report wrote into `out` that this one did not (e.g. the map of
    an arm that is gone), then record what this report wrote. Only files listed in the
    folder's manifest are ever removed: a user's own files in the folder are left alone."""
    manifest = out / MANIFEST
    try:
        before = set(manifest.read_text().split())
    except OSError:
        before = set()
    for name in sorted(before - set(written)):
        if "/" not in name and name != MANIFEST:
            (out / name).unlink(missing_ok=True)
    _write_bytes(manifest, ("\n".join(sorted(written)) + "\n").encode())


def write_report(
    paths: list[str | Path] | list[Entry],
    out: str | Path,
    trial: int | None = None,
    title: str | None = None,
    notes: list[str] | None = None,
) -> ReportFiles:
    """Read result files (or checked entries), build the report and write it into `out/`."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out} exists and is not a folder")
    entries = paths if paths and isinstance(paths[0], Entry) else load_entries(list(paths))
    rep = build_report(entries, trial=trial, title=title, notes=notes)
    out.mkdir(parents=True, exist_ok=True)
    figs = []
    for f in rep.figures:
        _write_bytes(out / f.name, f.png)
        figs.append(out / f.name)
    cfg = json.dumps(rep.config, indent=2, default=str) + "\n"
    _write_bytes(out / "config.json", cfg.encode())
    _write_bytes(out / "report.md", to_markdown(rep).encode())
    _write_bytes(out / "report.html", to_html(rep).encode())
    _prune_stale(out, [p.name for p in figs] + ["config.json", "report.md", "report.html"])
    return ReportFiles(out, out / "report.md", out / "report.html", out / "config.json", figs, rep)
