"""`cnwf@smc`: what leaving out the CNWF's nonlinear flux costs, the fitted discrepancy, and the
cost of an update next to the CNWF's MC-dropout posterior.

For `--n` test instances (seed 2026, uniform sensor sets as `evaluate` draws them) and each m:

* `nonlinear / sigma`: max over sensors of |G(f_true)(x_i) - f_true . y_i| / sigma, the full
  CNWF solve (Newton, nonlinear flux on, dropout off) against the linear map `cnwf@smc` samples
  through, for the true source (median and max over instances);
* `tau`: the discrepancy `tau="fit"` uses at that m (`posteriors/smc_learned.py`);
* times per call, one thread, the two posteriors interleaved on the same readings (the order
  alternates): `cnwf@smc` with 16 draws against `cnwf@mc_dropout` with 64 x 1 draws; the median
  ratio is the figure (side by side in one process).

Usage: python benchmarks/smc_learned.py --checkpoint models/cnwf-circle/cnwf-circle-v3.pt [--n 10] [--m 20,100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--m", default="20,100")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from infotaxis_bench.data import generate
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.posteriors.smc_learned import adjoints, fit_tau
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.training.sampler import ObservationSampler
    from infotaxis_bench.validation import sensor_set

    sc = get_scenario(args.scenario)
    model = load_surrogate("cnwf", sc, checkpoint=args.checkpoint)
    test = generate(args.scenario, args.n, 2026, 1, False)
    F, U = test["f"].values, test["u"].values
    sampler = ObservationSampler(sc.domain, sigma=sc.sigma)
    print(
        "| m | nonlinear / sigma, median (max) | tau (fit) | cnwf@smc s | mc_dropout s "
        "| ratio (median) |\n|---|---|---|---|---|---|"
    )
    for m in (int(v) for v in args.m.split(",")):
        tau = fit_tau(model, sc, m)
        nl, t_smc, t_mc = [], [], []
        for i in range(args.n):
            obs = sensor_set(sampler, U[i], m, (2026, i, m))
            Y, _, _ = adjoints(model, obs)
            with torch.no_grad():
                model.eval()
                ctx = model.context(*model.tensors([obs]))
                f = torch.as_tensor(F[i][None], dtype=model.mesh.points.dtype)
                u, _ = model.field_from_context(ctx, f)
                model.train()
            H = sc.domain.interpolation_matrix(obs.x)
            full = H @ u[0].double().numpy()
            nl.append(np.abs(full - F[i] @ Y).max() / sc.sigma)
            runs = [("smc", 16, 1), ("mc_dropout", 64, 1)]
            for name, S, T in runs if i % 2 == 0 else runs[::-1]:
                post = get_posterior(name)
                t = time.perf_counter()
                post.sample(model, obs, S, T, np.random.default_rng(i))
                (t_smc if name == "smc" else t_mc).append(time.perf_counter() - t)
        r = np.median(np.array(t_smc) / np.array(t_mc))
        print(
            f"| {m} | {np.median(nl):.3f} ({np.max(nl):.3f}) | {tau:.4f} | "
            f"{np.median(t_smc):.2f} | {np.median(t_mc):.3f} | {r:.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
