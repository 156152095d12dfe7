"""One command timed under two source trees of the package, alternately, in one run: the
before-and-after ratio of a change to compiled code, which one process cannot hold in both
versions (numba caches a kernel per source file).

Each repetition runs the command once with `PYTHONPATH=<tree>/src` for the base tree, then
for the new tree (the order alternating per repetition), one after the other on the same
core, and records the wall time. With `--same PATH`, the command writes PATH and the two
trees' files must hold the same numbers (netCDF variables, to a relative 1e-9): a speed-up
that changes results is reported as such (the runs' own timings, `TIMINGS`, are left out).

Usage:
    git archive HEAD | tar -x -C /tmp/base   # the tree before the change
    python benchmarks/ab_trees.py --base /tmp/base --new . --reps 2 --core 0 \\
        --same /tmp/ab/out.nc -- infotaxis-bench run studies/bald_vs_variance_smc.py \\
        --trials 4 --out /tmp/ab/out.nc --overwrite --quiet
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np


def _run(tree: Path, cmd: list[str], core: int | None) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"), OMP_NUM_THREADS="1",
               NUMBA_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")  # fmt: skip
    full = (["taskset", "-c", str(core)] if core is not None else []) + cmd
    t = time.perf_counter()
    subprocess.run(full, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


#: variables that measure the run itself, not its results
TIMINGS = ("wall_time",)


def _same(a: Path, b: Path) -> str:
    import xarray as xr

    with xr.open_dataset(a) as da, xr.open_dataset(b) as db:
        worst = 0.0
        for name, v in da.data_vars.items():
            if name in TIMINGS or not np.issubdtype(v.dtype, np.number):
                continue
            x, y = np.asarray(v, dtype=float), np.asarray(db[name], dtype=float)
            if x.shape != y.shape:
                return f"variable {name}: shapes differ {x.shape} / {y.shape}"
            both = np.isfinite(x) & np.isfinite(y)
            if not np.array_equal(np.isfinite(x), np.isfinite(y)):
                return f"variable {name}: missing values differ"
            d = np.abs(x[both] - y[both]) / np.maximum(np.abs(x[both]), 1e-300)
            worst = max(worst, float(d.max(initial=0.0)))
    return "the same numbers" if worst <= 1e-9 else f"results differ (max relative {worst:.2e})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="the tree before the change")
    ap.add_argument("--new", type=Path, default=Path("."), help="the tree after it")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--core", type=int, default=None, help="pin every run to this core")
    ap.add_argument("--same", type=Path, default=None, help="an output file both must agree on")
    ap.add_argument("--warm", action="store_true", help="one untimed run of each tree first")
    ap.add_argument("cmd", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        ap.error("give the command after --")
    trees = {"base": args.base.resolve(), "new": args.new.resolve()}
    for name, tree in trees.items():
        if not (tree / "src" / "infotaxis_bench").is_dir():
            ap.error(f"--{name} {tree}: no src/infotaxis_bench there")
    if args.warm:  # the kernels' compilation, once per tree
        for tree in trees.values():
            _run(tree, cmd, args.core)
    times = {k: [] for k in trees}
    kept = {}
    for rep in range(args.reps):
        order = ["base", "new"] if rep % 2 == 0 else ["new", "base"]
        for name in order:
            times[name].append(_run(trees[name], cmd, args.core))
            if args.same is not None:
                kept[name] = args.same.with_suffix(f".{name}{args.same.suffix}")
                shutil.copyfile(args.same, kept[name])
            print(f"<!-- rep {rep}: {name} {times[name][-1]:.1f} s -->", flush=True)
    b, n = np.array(times["base"]), np.array(times["new"])
    r = b / n
    print(f"\n# ab_trees: {platform.node()} ({platform.machine()}), {time.strftime('%Y-%m-%d')}")
    print(f"`{' '.join(cmd)}`, {args.reps} repetitions, core {args.core}\n")
    print("| tree | wall time per run, median [min, max] |\n|---|---|")
    for name, t in (("base", b), ("new", n)):
        print(f"| {name} ({trees[name]}) | {np.median(t):.1f} s [{t.min():.1f}, {t.max():.1f}] |")
    print(
        f"\nbase / new, paired per repetition: median {np.median(r):.2f}x [{r.min():.2f}, {r.max():.2f}]"
    )
    if args.same is not None:
        print(f"outputs (`{args.same}`): {_same(kept['base'], kept['new'])}")


if __name__ == "__main__":
    main()
