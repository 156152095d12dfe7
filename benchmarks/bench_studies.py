"""Study throughput: trials per minute, serial vs a dask LocalCluster of 1 and 2 workers.

    python benchmarks/bench_studies.py [--trials 16] [--h 0.1] [--iterations 3] [--robots 5]

One small study (circle, BALD / variance / random under the global waypoint policy, the exact
reference posterior) is run with every executor in the same process, interleaved, on whatever
the machine gives us (the load average is printed). For dask two numbers are given:

* "incl. start": `Study.run(executor="dask", workers=W)`, cluster start and teardown included
  (what `infotaxis-bench run --executor dask` costs);
* "running cluster": `Study.run(executor="dask", address=...)` on a LocalCluster started
  beforehand and warmed with one trial (steady-state throughput).

It also checks that every executor returns the serial dataset (wall time aside). The last
column is the time spent inside a trial (the dataset's `wall_time` summed over arms and
iterations), so scheduling overhead and slower workers can be told apart.
"""

from __future__ import annotations

import os

# as `infotaxis-bench run` does: one BLAS thread, so serial and workers compute alike
for _k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import xarray as xr  # noqa: E402

from infotaxis_bench.studies import Arm, Study  # noqa: E402


def small_study(trials: int, h: float, iterations: int, robots: int) -> Study:
    return Study(
        name="bench_studies",
        arms=Arm.product(acquisition=["bald", "variance", "random"], controller="global_waypoint"),
        scenario="circle",
        scenario_kwargs={"h": h},
        n_robots=robots,
        n_iterations=iterations,
        n_trials=trials,
        seed=0,
        n_source=16,
        n_field=8,
    )


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--h", type=float, default=0.1)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--robots", type=int, default=5)
    args = ap.parse_args()
    from dask.distributed import LocalCluster

    study = small_study(args.trials, args.h, args.iterations, args.robots)
    study.validate()  # mesh built and cached before anything is timed
    small_study(1, args.h, args.iterations, args.robots).run(progress=False)  # warm caches

    rows = []
    reference, t = timed(lambda: study.run(progress=False))
    rows.append(("serial", "", t, reference))
    n_nodes = reference.sizes["node"]
    for workers in (1, 2):
        ds, t = timed(lambda w=workers: study.run(executor="dask", workers=w, progress=False))
        xr.testing.assert_identical(ds.drop_vars("wall_time"), reference.drop_vars("wall_time"))
        rows.append((f"dask, {workers} worker{'s' * (workers > 1)}", "incl. start", t, ds))
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        try:
            warm = small_study(workers, args.h, args.iterations, args.robots)
            warm.run(executor="dask", address=cluster.scheduler_address, progress=False)
            ds, t = timed(
                lambda c=cluster: study.run(
                    executor="dask", address=c.scheduler_address, progress=False
                )
            )
        finally:
            cluster.close()
        xr.testing.assert_identical(ds.drop_vars("wall_time"), reference.drop_vars("wall_time"))
        rows.append((f"dask, {workers} worker{'s' * (workers > 1)}", "running cluster", t, ds))

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"study: circle h={args.h} ({n_nodes} nodes), {args.robots} robots, "
        f"{args.iterations} iterations, 3 arms (bald/variance/random, global waypoint, "
        f"exact posterior, S=16, T=8), {args.trials} trials"
    )
    serial = rows[0][2]
    print("\n| executor | timing | wall (s) | trials/min | vs serial | in-trial s/trial |")
    print("|---|---|---|---|---|---|")
    for name, what, t, ds in rows:
        per_trial = float(ds["wall_time"].sum(("arm", "iteration")).mean())
        print(
            f"| {name} | {what} | {t:.1f} | {60 * args.trials / t:.1f} | {serial / t:.2f}x "
            f"| {per_trial:.2f} |"
        )


if __name__ == "__main__":
    main()
