"""Where does the CNWF's forward-model error come from? (coarse space vs learned flow)

For held-out circle instances and 20 sensors, compares the relative M-norm error of
(1) the shipped CNWF's G(f_true), (2) the exact Galerkin operator W (K/Pe + C(v_true)) W^T on
the CNWF's own learned basis W, (3) the best M-orthogonal projection of u onto span(W), and
reports the error of the learned velocity's mean against the true (unit) velocity.

Usage: python benchmarks/diag_forward_error.py [--n 20] [--checkpoint PATH]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.training.sampler import ObservationSampler

    sc = get_scenario("circle")
    dom = sc.domain
    opts = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    model = load_surrogate("cnwf", sc, **opts)
    model.eval()
    sampler = ObservationSampler(dom)
    rng = np.random.default_rng(args.seed)
    M = dom.space.M

    def rel(a, b):
        e = a - b
        return float(np.sqrt(e @ M @ e / (b @ M @ b)))

    rows = {
        "learned G(f_true)": [],
        "Galerkin, learned basis, true v": [],
        "projection onto basis": [],
        "|mean learned v - v|": [],
    }
    for _ in range(args.n):
        inst = sc.sample(rng)
        x, d, mask = sampler.sample(rng, inst.u[None], m=20)
        with torch.no_grad():
            t = (
                model.mesh.normalise(torch.tensor(x).float()),
                torch.tensor(d).float(),
                torch.tensor(mask),
            )
            ctx = model.context(*t)
            op = model.operator(ctx)
            u_l, _ = model.field_with_operator(op, torch.tensor(inst.f[None]).float())
            W = op.W[0, : model.P].double().numpy()
            v_cell = model.mesh.cell_velocity(op.stream)[0].numpy()
        A = (dom.space.K / sc.pe + dom.space.constant_advection(inst.flow.direction)).toarray()
        u_g = W.T @ np.linalg.solve(W @ A @ W.T, W @ (M @ inst.f))
        u_p = W.T @ np.linalg.solve(W @ M @ W.T, W @ (M @ inst.u))
        rows["learned G(f_true)"].append(rel(u_l[0].double().numpy(), inst.u))
        rows["Galerkin, learned basis, true v"].append(rel(u_g, inst.u))
        rows["projection onto basis"].append(rel(u_p, inst.u))
        rows["|mean learned v - v|"].append(
            float(np.linalg.norm(v_cell.mean(0) - np.array(inst.flow.direction)))
        )
    print("| quantity | mean | median |\n|---|---|---|")
    for k, v in rows.items():
        print(f"| {k} | {np.mean(v):.3f} | {np.median(v):.3f} |")


if __name__ == "__main__":
    main()
