"""Surrogate accuracy against the baseline and the exact reference (the Table I target).

Runs `infotaxis_bench.evaluation.evaluate` for the shipped CNWF, the shipped transformer and
the exact-physics reference on the same held-out instances and sensor sets, writes the numbers
to `--out` (default `runs/accuracy-SCENARIO.nc`, not committed) and the markdown table beside
it (`OUT.md`), or to `--md` (a committed report, e.g. `reports/accuracy/SCENARIO.md`, is
rewritten only when named).

Usage: python benchmarks/bench_accuracy.py --scenario circle [--n-test 100] [--m 5,10,20,50,100]
       [--models cnwf,cnwf_prev=cnwf,transformer,exact --checkpoint cnwf_prev=PATH]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--n-test", type=int, default=100)
    ap.add_argument("--m", default="5,10,20,50,100")
    ap.add_argument("--models", default="cnwf,transformer,exact")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--draws", default=None, help="S,T: also score the posteriors (evaluate --draws)"
    )
    ap.add_argument("--heldout", type=int, default=50)
    ap.add_argument(
        "--append",
        default=None,
        help="a netCDF of an earlier run of this script on the same test set (scenario, seed, "
        "n-test, m): its models are added to the table (evaluation is deterministic per "
        "instance and sensor set, so both runs score identical inputs)",
    )
    ap.add_argument(
        "--first",
        type=int,
        default=0,
        help="score only test instances FIRST.. of the n-test (a multiple of 25); with --extend",
    )
    ap.add_argument(
        "--extend",
        default=None,
        help="a netCDF of an earlier run holding instances 0..FIRST-1 of the same models: the "
        "new instances are added to it (the result is the full n-test run, draw for draw)",
    )
    ap.add_argument(
        "--stored",
        default=None,
        help="a netCDF of an earlier run of this script (with --first) to use instead of "
        "evaluating: only joins it to --extend, --parts and --append",
    )
    ap.add_argument(
        "--parts",
        nargs="*",
        default=[],
        help="netCDFs of runs with --first (without --extend) on the instances after this run's: "
        "joined after it in order, so parts of one test set can run side by side",
    )
    ap.add_argument(
        "--baseline",
        default=None,
        help="the model label the ratio table divides by (default: the first transformer)",
    )
    ap.add_argument("--out", default=None, help="netCDF path (default runs/accuracy-SCENARIO.nc)")
    ap.add_argument(
        "--md",
        default=None,
        help="markdown path (default: beside the netCDF, OUT.md; a report under reports/ is "
        "written only when named here, so a quick run never replaces a committed table)",
    )
    ap.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="LABEL=PATH",
        help="checkpoint of a model entry (e.g. --models cnwf,cnwf_prev=cnwf --checkpoint cnwf_prev=old.pt)",
    )
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from infotaxis_bench.evaluation import evaluate, summary_table
    from infotaxis_bench.paths import atomic_write

    t = time.perf_counter()
    note = ""
    if args.stored:  # join stored parts only: nothing is evaluated
        import xarray as xr

        ds = xr.load_dataset(args.stored)
        note = f" Instances {args.first}.. from the stored part `{args.stored}`."
    else:
        ds = evaluate(
            args.scenario,
            tuple(args.models.split(",")),
            args.n_test,
            tuple(int(v) for v in args.m.split(",")),
            checkpoints=dict(item.split("=", 1) for item in args.checkpoint),
            progress=True,
            draws=tuple(int(v) for v in args.draws.split(",")) if args.draws else None,
            n_heldout=args.heldout,
            first=args.first,
        )
    wall = time.perf_counter() - t
    if args.extend:
        ds, more = _extend(ds, args.extend, args.first)
        note += more
    elif args.first:  # a part, to be joined: --extend PART_BEFORE --parts THIS_FILE
        note = f" Instances {args.first}..{args.n_test - 1} only (a part of the test set)."
    for part in args.parts:
        ds, more = _join(ds, part)
        note += more
    if args.append:
        import xarray as xr

        from infotaxis_bench.evaluation import mismatched_test_sets

        prev = xr.load_dataset(args.append)
        why = mismatched_test_sets(prev, ds)
        if why:
            raise SystemExit(f"--append: the earlier run has {why}")
        clash = set(map(str, prev["model"].values)) & set(map(str, ds["model"].values))
        if clash:
            raise SystemExit(f"--append: models {sorted(clash)} are in both runs")
        attrs = dict(ds.attrs)
        for key in ("checkpoints", "posteriors"):
            attrs[key] = json.dumps(
                {**json.loads(prev.attrs.get(key, "{}")), **json.loads(ds.attrs.get(key, "{}"))}
            )
        # labels as Python strings: numpy's fixed-width ones would be cut to the shorter width
        labels = [str(v) for v in prev["model"].values] + [str(v) for v in ds["model"].values]
        ds = xr.concat([prev.drop_vars("n_sources"), ds.drop_vars("n_sources")], dim="model")
        ds = ds.assign_coords(model=np.array(labels, dtype=object))
        ds["n_sources"] = prev["n_sources"]
        ds.attrs = attrs
        note += f" Models {', '.join(map(str, prev['model'].values))} from the earlier run `{args.append}` on the same instances and sensor sets."
    if args.baseline:
        if args.baseline not in [str(v) for v in ds["model"].values]:
            raise SystemExit(f"--baseline {args.baseline!r} is not one of the models")
        ds.attrs["baseline"] = args.baseline
    Path("runs").mkdir(exist_ok=True)
    out_nc = args.out or f"runs/accuracy-{args.scenario}.nc"
    atomic_write(out_nc, lambda tmp: ds.to_netcdf(tmp))
    text = "\n".join(
        [
            f"# Surrogate accuracy: {args.scenario}",
            "",
            f"Command: `python benchmarks/bench_accuracy.py --scenario {args.scenario} --n-test {args.n_test} "
            f"--m {args.m} --models {args.models}"
            + (f" --draws {args.draws}" if args.draws else "")
            + (f" --first {args.first}" if args.first else "")
            + (f" --extend {args.extend}" if args.extend else "")
            + (f" --parts {' '.join(args.parts)}" if args.parts else "")
            + (f" --stored {args.stored}" if args.stored else "")
            + "".join(f" --checkpoint {c}" for c in args.checkpoint)
            + f"`; {platform.node()} ({platform.processor() or platform.machine()}), "
            f"torch threads {args.threads}, {time.strftime('%Y-%m-%d')}, {wall / 60:.1f} min.{note}",
            "",
            summary_table(ds),
            "",
        ]
    )
    md = Path(args.md) if args.md else Path(out_nc).with_suffix(".md")
    md.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(md, lambda tmp: Path(tmp).write_text(text))
    print(text)


def _extend(ds, path: str, first: int):
    """Instances 0..first-1 of `ds`'s models from the earlier run at `path`, then `ds`."""
    import xarray as xr

    from infotaxis_bench.evaluation import other_coverage

    prev = xr.load_dataset(path)
    for key in ("scenario", "test_seed", "mesh_hash"):
        if prev.attrs[key] != ds.attrs[key]:
            raise SystemExit(f"--extend: {key} differs ({prev.attrs[key]} vs {ds.attrs[key]})")
    if other_coverage(prev, ds):
        raise SystemExit(f"--extend: the earlier run: {other_coverage(prev, ds)}")
    if list(prev["test"].values) != list(range(first)):
        raise SystemExit(f"--extend: the earlier run must hold instances 0..{first - 1}")
    if list(prev["m"].values) != list(ds["m"].values):
        raise SystemExit("--extend: the earlier run has other sensor counts")
    labels = [str(v) for v in ds["model"].values]
    missing = set(labels) - set(map(str, prev["model"].values))
    if missing:
        raise SystemExit(f"--extend: models {sorted(missing)} are not in the earlier run")
    prev = prev.sel(model=labels)[list(ds.data_vars)]
    out = xr.concat([prev, ds], dim="test", data_vars="all")
    out = out.assign_coords(model=np.array(labels, dtype=object))
    out.attrs = {**ds.attrs, "extends": path}
    cfg = json.loads(out.attrs["config"])
    cfg["first"] = 0
    out.attrs["config"] = json.dumps(cfg)
    return out, f" Instances 0..{first - 1} from the earlier run `{path}` (the same seeds)."


def _join(ds, path: str):
    """`ds` followed by the later instances of the same models in the part at `path`."""
    import xarray as xr

    from infotaxis_bench.evaluation import other_coverage

    part = xr.load_dataset(path)
    for key in ("scenario", "test_seed", "mesh_hash"):
        if part.attrs[key] != ds.attrs[key]:
            raise SystemExit(
                f"--parts {path}: {key} differs ({part.attrs[key]} vs {ds.attrs[key]})"
            )
    if other_coverage(part, ds):
        raise SystemExit(f"--parts {path}: {other_coverage(part, ds)}")
    nxt = int(ds["test"].values[-1]) + 1
    if int(part["test"].values[0]) != nxt or list(part["m"].values) != list(ds["m"].values):
        raise SystemExit(f"--parts {path}: must hold instances from {nxt} on, same sensor counts")
    labels = [str(v) for v in ds["model"].values]
    if sorted(labels) != sorted(map(str, part["model"].values)):
        raise SystemExit(f"--parts {path}: other models")
    out = xr.concat([ds, part.sel(model=labels)[list(ds.data_vars)]], dim="test", data_vars="all")
    out = out.assign_coords(model=np.array(labels, dtype=object))
    out.attrs = ds.attrs
    last = int(part["test"].values[-1])
    cfg = json.loads(out.attrs["config"])
    cfg["n_test"] = last + 1
    out.attrs["config"] = json.dumps(cfg)
    return out, f" Instances {nxt}..{last} from the part `{path}` (the same seeds)."


if __name__ == "__main__":
    main()
