"""How strong a trained CNWF's nonlinear flux may be under each bound: the sharp cap (from the
unnormalised coarse operator) against the scale-free one (`flux_bound = "scaled"`, from the
Jacobi-scaled operator), on the same weights and readings.

For the first `--n` Table-I test instances at `--m` readings: the flux strength of each bound
(the sharp gamma, and the per-edge gamma_e of the scaled one: median and the range over
edges), the share of edges whose tanh is saturated (|tanh| > 0.9) at the coarse solution,
Newton's convergence and iterations, and how much the forward field G(f) moves when the
trained flux is given the scaled strength (relative M-norm change). The weights were trained
with the sharp cap, so the last column says what the cap held back, not what a model trained
with the scaled cap would do (that is a training ablation).

Usage: python benchmarks/flux_cap.py --checkpoint src/infotaxis_bench/models/default/cnwf-circle.pt
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--n", type=int, default=25)
    ap.add_argument("--m", type=int, default=100)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from infotaxis_bench.data import generate
    from infotaxis_bench.evaluation import TEST_SEED
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.models.newton import edge_avg, edge_diff, edges, newton
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.training.losses import rel_m_error
    from infotaxis_bench.training.sampler import ObservationSampler
    from infotaxis_bench.validation import sensor_set

    sc = get_scenario(args.scenario)
    test = generate(args.scenario, args.n, TEST_SEED, 1, False)
    U, F = test["u"].values, test["f"].values
    sampler = ObservationSampler(sc.domain, sigma=sc.sigma)
    obs = [sensor_set(sampler, U[i], args.m, (TEST_SEED, i, args.m)) for i in range(args.n)]
    rows = {}
    fields = {}
    for bound in ("sharp", "scaled"):
        model = load_surrogate("cnwf", sc, checkpoint=args.checkpoint)
        model.eval()
        model.flux_bound = bound
        with torch.no_grad():
            ctx = model.context(*model.tensors(obs))
            op = model.operator(ctx)
            f = torch.as_tensor(F, dtype=op.L.dtype)
            b = model.load(op, f)
            u, conv, its, _ = newton(op.L, op.alpha, op.beta, op.c, op.gamma, b)
            i, j = edges(model.P + 1)
            uf = torch.cat([u, torch.zeros_like(u[:, :1])], 1)
            z = op.alpha * edge_avg(uf, i, j) + op.beta * edge_diff(uf, i, j) + op.c
            sat = float((torch.tanh(z).abs() > 0.9).double().mean())
            fields[bound] = torch.einsum("bp,bpn->bn", u, op.W[:, : model.P])
        g = op.gamma.double()
        rows[bound] = (g, sat, bool(conv.all()), float(its.double().mean()))
    print(f"{args.scenario}, {args.n} test instances, m = {args.m}, {args.checkpoint}\n")
    print(
        "| bound | flux strength: median [min, max] | saturated tanh | Newton converged | iterations |"
    )
    print("|---|---|---|---|---|")
    for bound, (g, sat, ok, its) in rows.items():
        q = np.quantile(g.numpy(), [0.5, 0.0, 1.0])
        print(
            f"| {bound} | {q[0]:.2e} [{q[1]:.2e}, {q[2]:.2e}] | {100 * sat:.0f} % | {ok} | {its:.1f} |"
        )
    mesh = load_surrogate("cnwf", sc, checkpoint=args.checkpoint).mesh
    change = rel_m_error(mesh, fields["scaled"].float(), fields["sharp"].float()).sqrt()
    print(f"\nG(f) with the scaled strength against the sharp: relative change median "
          f"{float(change.median()):.2e}, max {float(change.max()):.2e}")  # fmt: skip


if __name__ == "__main__":
    main()
