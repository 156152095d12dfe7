"""A closed loop's team iteration, timed by its parts, for BALD on `exact@smc` and CNWF-BALD
side by side in one process.

The iteration of `studies/trial.py` (centralised, global waypoint, 5 robots): the utility
field from the last posterior (BALD over every mesh node), the controller's move, the
readings, the posterior update, its mean and the exact W2 of that estimate. The arms are
those of `studies/bald_vs_variance_smc.py` (BALD, S = 16 exact draws) and
`studies/cnwf_bald.py` (the shipped CNWF with MC dropout, S x T = 16 x 8), on the same
trials (the studies' seed), their order alternating per trial. Iteration 0 (the first
posterior, from scratch) is reported apart from iterations 1-8.

Each part is timed by wrapping the arm's posterior, acquisition and controller and the
trial's W2 (`studies.trial._w2`); `rest` is the iteration's wall time less those (readings,
sharing, bookkeeping). Per arm: the median over trials of each part's mean per iteration;
then the paired ratio of the whole iteration, exact over CNWF, per trial.

Usage: python benchmarks/bench_iteration.py [--trials 8]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

PARTS = ("acquisition", "controller", "posterior", "w2", "rest")


class _Timed:
    """`obj` with the calls of `method` (its `__call__` for None) timed into `log`."""

    def __init__(self, obj, method, log: list):
        self._obj, self._method, self._log = obj, method, log

    def __getattr__(self, name):
        attr = getattr(self._obj, name)
        if name != self._method:
            return attr

        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return attr(*a, **k)
            finally:
                self._log.append(time.perf_counter() - t)

        return timed

    def __call__(self, *a, **k):
        t = time.perf_counter()
        try:
            return self._obj(*a, **k)
        finally:
            self._log.append(time.perf_counter() - t)


def _context(path: str, arm: str):
    from infotaxis_bench.studies.loader import load_study
    from infotaxis_bench.studies.trial import build_context

    return build_context(load_study(path, arms=[arm]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=8)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from infotaxis_bench.studies import trial as tr

    studies = {
        "BALD on exact@smc": ("studies/bald_vs_variance_smc.py", "bald"),
        "CNWF-BALD": ("studies/cnwf_bald.py", "cnwf-bald"),
    }
    ctxs = {k: _context(*v) for k, v in studies.items()}
    logs = {k: {p: [] for p in PARTS} for k in ctxs}
    first = {k: [] for k in ctxs}
    total = {k: [] for k in ctxs}
    w2_fn = tr._w2
    names = list(ctxs)
    for t in range(args.trials):
        for key in names[t % 2 :] + names[: t % 2]:
            ctx = ctxs[key]
            parts = ctx.arms[0]
            calls = {p: [] for p in PARTS[:-1]}
            timed = tr.ArmParts(
                parts.arm,
                parts.surrogate,
                _Timed(parts.posterior, "sample", calls["posterior"]),
                _Timed(parts.acquisition, None, calls["acquisition"]),
                _Timed(parts.controller, "move", calls["controller"]),
            )

            def w2(*a, _log=calls["w2"]):
                s = time.perf_counter()
                try:
                    return w2_fn(*a)
                finally:
                    _log.append(time.perf_counter() - s)

            tr._w2 = w2
            try:
                ss = tr.trial_seed(ctx.study.seed, t)
                rng = np.random.default_rng(ss)
                inst = ctx.scenario.sample(rng, n_sources=ctx.study.n_sources)
                x0 = tr.initial_positions(ctx.study, ctx.domain, rng)
                d0 = inst.sense(x0, rng)
                out = tr.run_arm(ctx, timed, inst, x0, d0,
                                 np.random.default_rng(tr.arm_seed(ss, parts.arm.label)))  # fmt: skip
            finally:
                tr._w2 = w2_fn
            wall = out["wall_time"]
            K = len(wall) - 1
            first[key].append(wall[0])
            total[key].append(wall[1:].mean())
            per = {
                "acquisition": np.sum(calls["acquisition"]) / K,
                "controller": np.sum(calls["controller"]) / K,
                "posterior": np.sum(calls["posterior"][1:]) / K,
                "w2": np.sum(calls["w2"][1:]) / K,
            }
            per["rest"] = wall[1:].mean() - sum(per.values())
            for p in PARTS:
                logs[key][p].append(per[p])
        print(
            f"<!-- trial {t}: "
            + ", ".join(f"{k} {total[k][-1]:.3f} s" for k in names)
            + " per iteration -->",
            flush=True,
        )
    print(
        f"\n# bench_iteration: {platform.node()} ({platform.machine()}), "
        f"{time.strftime('%Y-%m-%d')}, `python benchmarks/bench_iteration.py --trials "
        f"{args.trials}` (one thread)\n"
    )
    print("| arm | team iteration 1-8, median | " + " | ".join(PARTS) + " | iteration 0 |")
    print("|---|---|" + "---|" * (len(PARTS) + 1))
    for k in names:
        cells = [f"{np.median(logs[k][p]):.3f} s" for p in PARTS]
        print(f"| {k} | {np.median(total[k]):.3f} s | " + " | ".join(cells) +
              f" | {np.median(first[k]):.3f} s |")  # fmt: skip
    r = np.array(total[names[0]]) / np.array(total[names[1]])
    print(
        f"\n{names[0]} / {names[1]}, whole iteration, per trial: median {np.median(r):.2f}x "
        f"[{r.min():.2f}, {r.max():.2f}] over {len(r)} trials"
    )


if __name__ == "__main__":
    if not Path("studies").is_dir():
        raise SystemExit("run from the repository root (it reads studies/*.py)")
    main()
