"""The projection floor of a coarse space: how close any source built from n_c coarse
functions can come to the true source, in the W2^2 that Table I reports.

The CNWF's source reaches its physics only through the coarse loads W M f, so whatever the
field loss teaches the source head, it sees the source through P = n_c functions. For each of
the first `--n` Table-I test instances (test seed 2026) this script takes the best
non-negative combination of the functions, f_P = W^T c with c >= 0 minimising
||W^T c - f||^2 in the lumped mass norm (non-negative least squares), and reports the exact
W2^2 between f_P and f (the metric of `infotaxis-bench evaluate`).

Two bases:
- `init`: the attention head's initial basis for a given n_c, the soft Voronoi partition of
  the weighted k-means centres with the head's initial widths (no readings involved);
- `trained` (`--checkpoint LABEL=PATH`, any n_c): the basis a trained CNWF builds from each
  instance's own readings (the evaluate sensor set at `--m`), with its scale-free effective
  rank (the correlation form's eigenvalues above 1e-3 of the largest).

Writes OUT.csv (basis, n_c, instance, w2_sq; `--resume` keeps what is there) and prints a
markdown table: mean W2^2 with its 95 % interval per basis and n_c.

Usage:
  python benchmarks/coarse_floor.py --nc 16,32,64,128,256,512 --n 100 \\
      --checkpoint v3=src/infotaxis_bench/models/default/cnwf-circle.pt --out reports/accuracy/coarse-floor
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

FIELDS = ["basis", "n_c", "instance", "w2_sq", "rank"]


def init_basis(dom, P: int) -> np.ndarray:
    """The attention head's initial partition of unity on interior nodes `(P, n)` (Dirichlet
    nodes carry the pinned boundary function, which holds no source)."""
    from infotaxis_bench.models.cnwf import kmeans_centres

    span = dom.points.max(0) - dom.points.min(0)
    centre, scale = 0.5 * (dom.points.max(0) + dom.points.min(0)), np.max(span) / 2
    x = (dom.points - centre) / scale
    interior = ~np.asarray(dom.boundary)
    w = np.asarray(dom.weights)
    c = kmeans_centres(x[interior], w[interior], P)
    width = 0.5 * np.sqrt(float(w[interior].sum()) / scale**2 / P)
    logits = -((x[:, None, :] - c[None]) ** 2).sum(-1) / (2 * width**2)  # (n, P)
    logits -= logits.max(1, keepdims=True)
    W = np.exp(logits)
    W /= W.sum(1, keepdims=True)
    return (W * interior[:, None]).T


def projection(W: np.ndarray, f: np.ndarray, w: np.ndarray) -> np.ndarray:
    """argmin_{c >= 0} ||W^T c - f||^2 in the lumped mass norm, as a nodal field `(n,)`."""
    from scipy.optimize import nnls

    r = np.sqrt(w)
    c, _ = nnls(W.T * r[:, None], f * r, maxiter=50 * W.shape[0])
    return W.T @ c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--nc", default="16,32,64,128,256", help="n_c of the initial bases")
    ap.add_argument("--checkpoint", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--m", type=int, default=100, help="readings of a trained basis")
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    args = ap.parse_args()

    import torch

    from infotaxis_bench.data import generate
    from infotaxis_bench.evaluation import TEST_SEED, W2_SUPPORT_TOL
    from infotaxis_bench.metrics import w2_squared
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.stats import mean_interval
    from infotaxis_bench.training.losses import effective_rank
    from infotaxis_bench.training.sampler import ObservationSampler
    from infotaxis_bench.validation import sensor_set

    sc = get_scenario(args.scenario)
    dom = sc.domain
    test = generate(args.scenario, args.n, TEST_SEED, 1, False)
    F, U = test["f"].values, test["u"].values
    out = Path(args.out).with_suffix(".csv")
    rows = []
    if args.resume and out.exists():
        with open(out) as fh:
            rows = [r for r in csv.DictReader(fh) if int(r["instance"]) < args.n]
    done = {(r["basis"], int(r["n_c"])) for r in rows}
    w = np.asarray(dom.weights)

    def add(basis, P, i, W, rank=""):
        fp = projection(W, F[i], w)
        v = w2_squared(fp, F[i], dom.points, w, support_tol=W2_SUPPORT_TOL)
        rows.append({"basis": basis, "n_c": P, "instance": i, "w2_sq": v, "rank": rank})

    for P in (int(p) for p in args.nc.split(",")):
        if ("init", P) in done:
            continue
        W = init_basis(dom, P)
        for i in range(args.n):
            add("init", P, i, W)
        print(f"init n_c={P}: {np.mean([r['w2_sq'] for r in rows[-args.n :]]):.4f}", flush=True)
    sampler = ObservationSampler(dom, sigma=sc.sigma)
    for spec in args.checkpoint:
        label, _, path = spec.partition("=")
        model = load_surrogate("cnwf", sc, checkpoint=path)
        model.eval()
        if (label, model.P) in done:
            continue
        obs = [sensor_set(sampler, U[i], args.m, (TEST_SEED, i, args.m)) for i in range(args.n)]
        with torch.no_grad():
            for s in range(0, args.n, 25):
                ctx = model.context(*model.tensors(obs[s : s + 25]))
                Wb = model.basis(ctx)[:, : model.P]
                ranks = effective_rank(model.mesh, Wb, scale_free=True)
                for k in range(len(Wb)):
                    add(label, model.P, s + k, Wb[k].double().numpy(), int(ranks[k]))
        print(f"{label} n_c={model.P}: {np.mean([r['w2_sq'] for r in rows[-args.n :]]):.4f}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        wr = csv.DictWriter(fh, FIELDS)
        wr.writeheader()
        wr.writerows(rows)
    tmp.replace(out)
    lines = ["| basis | n_c | floor W2² [95 % interval] | scale-free rank |", "|---|---|---|---|"]
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["basis"], int(r["n_c"])), []).append(r)
    for (basis, P), rs in sorted(groups.items(), key=lambda kv: (kv[0][0] != "init", kv[0][1])):
        v = np.array([float(r["w2_sq"]) for r in rs])
        mean, lo, hi, _ = mean_interval(v, nonnegative=True)
        rk = [float(r["rank"]) for r in rs if str(r["rank"]) not in ("", "nan")]
        rank = f"{np.mean(rk):.1f}" if rk else "–"
        lines.append(f"| {basis} | {P} | {mean:.4f} [{lo:.4f}, {hi:.4f}] | {rank} |")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
