"""Surrogate accuracy against the baseline and the exact reference (issue 3's Table I target).

Runs `infotaxis_bench.evaluation.evaluate` for the shipped CNWF, the shipped transformer and
the exact-physics reference on the same held-out instances and sensor sets, writes the numbers
to `runs/accuracy-SCENARIO.nc` (not committed) and the markdown table to
`reports/accuracy/SCENARIO.md`.

Usage: python benchmarks/bench_accuracy.py --scenario circle [--n-test 100] [--m 5,10,20,50,100]
       [--models cnwf,cnwf_prev=cnwf,transformer,exact --checkpoint cnwf_prev=PATH]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--n-test", type=int, default=100)
    ap.add_argument("--m", default="5,10,20,50,100")
    ap.add_argument("--models", default="cnwf,transformer,exact")
    ap.add_argument("--threads", type=int, default=1)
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
    ds = evaluate(
        args.scenario,
        tuple(args.models.split(",")),
        args.n_test,
        tuple(int(v) for v in args.m.split(",")),
        checkpoints=dict(item.split("=", 1) for item in args.checkpoint),
        progress=True,
    )
    wall = time.perf_counter() - t
    Path("runs").mkdir(exist_ok=True)
    atomic_write(f"runs/accuracy-{args.scenario}.nc", lambda tmp: ds.to_netcdf(tmp))
    text = "\n".join(
        [
            f"# Surrogate accuracy: {args.scenario}",
            "",
            f"Command: `python benchmarks/bench_accuracy.py --scenario {args.scenario} --n-test {args.n_test} "
            f"--m {args.m} --models {args.models}"
            + "".join(f" --checkpoint {c}" for c in args.checkpoint)
            + f"`; {platform.node()} ({platform.processor() or platform.machine()}), "
            f"torch threads {args.threads}, {time.strftime('%Y-%m-%d')}, {wall / 60:.1f} min.",
            "",
            summary_table(ds),
            "",
        ]
    )
    out = Path("reports/accuracy")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / f"{args.scenario}.md", lambda tmp: Path(tmp).write_text(text))
    print(text)


if __name__ == "__main__":
    main()
