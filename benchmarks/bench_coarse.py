"""What a CNWF of n_c coarse functions costs, on the default circle mesh, one torch thread.

For each n_c: the median time of one training step (the trainer's loss parts, forward and
backward, batch 16, the recipe's weights) and of one batched forward solve G(f) for 64 reading
sets (what a 64-draw posterior costs in its solve), with the coarse graph's edge count. The
coarse graph is complete, so its edge count grows as n_c^2 / 2; the dense coarse matrices
(Jacobian, eigenvalues for the flux cap, LU) as n_c^2 and n_c^3.

Before/after ratios of a change come from `benchmarks/ab_trees.py` running this script under
both trees, e.g.:

    python benchmarks/ab_trees.py --base /tmp/base --new . --reps 3 --core 1 -- \\
        python benchmarks/bench_coarse.py --nc 128 --steps 3

With `--checkpoints LABEL=PATH,...` it times instead the shipped posterior of trained CNWFs
(MC dropout, 8 source x 8 field draws, 20 readings), the checkpoints alternating in one
process, so the ratio between them holds on a loaded machine.

Usage: python benchmarks/bench_coarse.py [--nc 32,64,128,256] [--steps 3]
       python benchmarks/bench_coarse.py --checkpoints a=A.pt,b=B.pt [--steps 5]
Prints a markdown table; record it in reports/benchmarks.md with the machine and date.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_surrogates import timeit as median_time  # noqa: E402  (warm-up, then the median)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--nc", default="32,64,128,256", help="coarse sizes, comma-separated")
    ap.add_argument("--steps", type=int, default=3, help="timed repetitions per size")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--checkpoints", default=None, help="LABEL=PATH,...: time their posteriors")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.checkpoints:
        return posterior_times(args)
    from infotaxis_bench.models.checkpoint import build_model
    from infotaxis_bench.models.learned import SurrogateConfig
    from infotaxis_bench.models.ot import SinkhornLoss
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.training.losses import loss_terms
    from infotaxis_bench.training.sampler import ObservationSampler

    sc = get_scenario("circle")
    dom = sc.domain
    rng = np.random.default_rng(0)
    insts = [sc.sample(rng) for _ in range(16)]
    ot = SinkhornLoss(dom.points, dom.weights)
    xs, ds, ms = ObservationSampler(dom).sample(rng, np.stack([i.u for i in insts]))
    f = torch.tensor(np.stack([i.f for i in insts]), dtype=torch.float32)
    u = torch.tensor(np.stack([i.u for i in insts]), dtype=torch.float32)
    v = torch.tensor(np.stack([i.velocity for i in insts]), dtype=torch.float32)
    rows = [
        f"mesh: circle, {dom.n} nodes; torch threads {args.threads}; batch 16",
        "",
        "| n_c | coarse edges | training step | forward solve, 64 sets |",
        "|---|---|---|---|",
    ]
    for P in (int(p) for p in args.nc.split(",")):
        torch.manual_seed(0)
        cfg = SurrogateConfig(
            arch=2, dropout_masks="shared", extra={"n_coarse": P, "eta": 1.0 / sc.pe}
        )
        model = build_model("cnwf", sc, cfg)
        x = model.mesh.normalise(torch.tensor(xs, dtype=torch.float32))
        d, mask = torch.tensor(ds, dtype=torch.float32), torch.tensor(ms)
        model.train()

        def step():
            fe, fw, o, _, vel = loss_terms(model, ot, x, d, mask, f, u, 1.0, v_true=v)
            model.zero_grad(set_to_none=True)
            (fe + fw + 2.0 * o + vel).mean().backward()

        t_step = median_time(step, args.steps)
        model.eval()
        x4, d4, m4, f4 = (t.repeat(4, *([1] * (t.dim() - 1))) for t in (x, d, mask, f))

        @torch.no_grad()
        def forward():
            model.field_from_context(model.context(x4, d4, m4), f4)

        t_fwd = median_time(forward, args.steps)
        rows.append(f"| {P} | {P * (P + 1) // 2:,} | {t_step:.3f} s | {t_fwd:.3f} s |")
        print(rows[-1], flush=True)
    print("\n".join(rows))


def posterior_times(args) -> None:
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.sensing import Observations
    from infotaxis_bench.training.sampler import ObservationSampler

    sc = get_scenario("circle")
    dom = sc.domain
    rng = np.random.default_rng(0)
    inst = sc.sample(rng)
    x, cells, bary = ObservationSampler(dom).points(rng, 20)
    obs = Observations(x, np.einsum("kv,kv->k", bary, inst.u[dom.triangles[cells]]))
    post = get_posterior("mc_dropout")
    models = {}
    for item in args.checkpoints.split(","):
        label, _, path = item.partition("=")
        models[label] = load_surrogate("cnwf", sc, checkpoint=path)
    times: dict = {k: [] for k in models}
    for rep in range(args.steps + 1):
        for label, model in models.items():
            t = time.perf_counter()
            post.sample(model, obs, 8, 8, np.random.default_rng(rep))
            if rep:  # the first round warms up
                times[label].append(time.perf_counter() - t)
    rows = ["| model | n_c | posterior, 8 x 8 draws (median) |", "|---|---|---|"]
    for label, model in models.items():
        rows.append(f"| {label} | {model.P} | {np.median(times[label]):.3f} s |")
    first = next(iter(models))
    for label in list(models)[1:]:
        r = np.array(times[label]) / np.array(times[first])
        rows.append(f"\n{label} / {first}, paired per round: median {np.median(r):.2f}x")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
