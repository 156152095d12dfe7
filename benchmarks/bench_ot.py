"""The training OT loss against the exact W2²: entropic regularisation, kernel (scaling) form
vs log-domain Sinkhorn.

Draws 2n source instances of a scenario, pairs instance i with instance n + i, and compares
the debiased entropic loss `SinkhornLoss` (pooled on its 384 support points, 50 iterations,
as in training) with the exact W2² (`metrics.w2_squared`, POT emd2 on the full mesh), for
each `--eps` (default: the fixed 0.01 used before 2026-12-17 and the trainer's default for
the domain, `training.train.default_ot_eps`), once with the kernel form and once with
`log_domain=True`; prints the ratio S/emd2, the relative errors, the share of exactly-zero
kernel entries and the time per pair (one torch thread).

    python benchmarks/bench_ot.py --scenario hallway --n 24 [--eps 0.01,0.03,0.09]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from infotaxis_bench.metrics import node_measure, w2_squared
from infotaxis_bench.models.ot import SinkhornLoss
from infotaxis_bench.scenarios import get_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="hallway")
    ap.add_argument("--n", type=int, default=24, help="pairs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eps", default="", help="comma list (default: 0.01 and the domain's)")
    args = ap.parse_args()
    from infotaxis_bench.training.train import default_ot_eps

    torch.set_num_threads(1)
    sc = get_scenario(args.scenario)
    dom = sc.domain
    rng = np.random.default_rng(args.seed)
    F = np.array([sc.sample(rng).f for _ in range(2 * args.n)])
    A = torch.as_tensor(np.array([node_measure(f, dom.weights) for f in F]))
    W = np.array([w2_squared(F[i], F[args.n + i], dom.points, dom.weights) for i in range(args.n)])
    print(
        f"{args.scenario}, {args.n} pairs (seed {args.seed}); exact W2² median {np.median(W):.3f}"
    )
    default = default_ot_eps(dom.points)
    eps_list = [float(v) for v in args.eps.split(",")] if args.eps else sorted({0.01, default})
    print(
        "| eps | form | S/emd2 median | min | max | mean abs rel. error | kernel zeros "
        "| ms per pair |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for eps in eps_list:
        name = f"{eps:g}" + (" (training default)" if eps == default else "")
        for log in (False, True):  # the kernel form first: its kernel gives the zeros' share
            loss = SinkhornLoss(dom.points, dom.weights, eps=eps, log_domain=log)
            if not log:
                zeros = float((loss.K == 0).double().mean())
            t = time.perf_counter()
            S = loss(A[: args.n], A[args.n :]).detach().numpy()
            ms = 1e3 * (time.perf_counter() - t) / args.n
            r = S / W
            print(
                f"| {name} | {'log domain' if log else 'kernel'} | {np.median(r):.3f} | "
                f"{r.min():.3f} | {r.max():.3f} | {np.mean(np.abs(r - 1)):.3f} | {zeros:.0%} | "
                f"{ms:.1f} |"
            )


if __name__ == "__main__":
    main()
