"""Diagnostics of a learned surrogate's inner workings, on held-out instances.

For each model (a shipped one by name, or a checkpoint) and each sensor count m, over `--n`
fresh instances of the scenario (seed `--seed`, never used in training) with uniform sensor
sets, it reports the mean (and median where it says so) of:

* `sf rank@1e-2`, `sf rank@1e-3`: the same count on the scale-free (correlation) form
  D^{-1/2} W M W^T D^{-1/2}: linear dependence only, not the functions' sizes;
* `mass ratio`: largest over smallest coarse-function mass (median): how adaptive the basis is;
* `rank@1e-2`, `rank@1e-3`: effective rank of the coarse mass matrix W M W^T (eigenvalues
  above 1e-2 / 1e-3 of the largest) of the CNWF's P interior coarse functions;
* `proj f`, `proj u`: relative M-norm error of the best (M-orthogonal) projection of the true
  source and the true field onto span(W) — what the coarse space can represent at all;
* `flux share`: ||gamma delta0^T tanh(z)||_2 / ||W M f||_2 at the solution for the true source
  — how much the learned nonlinear flux moves, relative to the load;
* `diffusion`: ||delta0^T diag(a) delta0||_2 / ||eta K_hat||_2 — the learned diffusion against
  the fixed one;
* `peak ratio`: max f_hat / max f_true of the deterministic source estimate (median);
* `fwd (learned v)`: ||G(f_true) - u||_M / ||u||_M, the learned forward model given the true
  source (its velocity inferred from the readings);
* `fwd (true v)`: the same coarse space with the exact Galerkin operator of the true velocity,
  W (K/Pe + C(v_true)) W^T — the forward error the basis would allow with the right flow;
* `Newton its`, `converged`: Newton iterations and the share of converged solves of G(f_hat);
* `field err`: ||u_hat - u||_M / ||u||_M of the model's field estimate (both model types).

Rows of the transformer baseline (no coarse space) show only the last two quantities.

Usage:
  python benchmarks/diag_cnwf.py --scenario circle --models cnwf,transformer --m 20,100 --n 40
  python benchmarks/diag_cnwf.py --models v3=runs/cnwf-circle-v3/best.pt,cnwf
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def load(spec: str, scenario):
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.models.checkpoint import load_checkpoint
    from infotaxis_bench.models.learned import LearnedSurrogate

    label, _, path = spec.partition("=")
    if path:
        model, _ = load_checkpoint(path, scenario)
        return label, model
    model = load_surrogate(label, scenario)
    assert isinstance(model, LearnedSurrogate)
    return label, model


def rel(M, a, b) -> float:
    e = a - b
    return float(np.sqrt(e @ (M @ e) / (b @ (M @ b))))


def projection_error(M, W, v) -> float:
    G = W @ (M @ W.T)
    c = np.linalg.lstsq(G, W @ (M @ v), rcond=None)[0]
    return rel(M, W.T @ c, v)


@torch.no_grad()
def diagnose(model, scenario, m: int, n: int, seed: int) -> dict:
    from infotaxis_bench.models.newton import incidence, newton
    from infotaxis_bench.training.losses import effective_rank
    from infotaxis_bench.training.sampler import ObservationSampler

    dom = scenario.domain
    M, K = dom.space.M, dom.space.K
    rng = np.random.default_rng([seed, m])
    sampler = ObservationSampler(dom)
    model.eval()
    cnwf = hasattr(model, "operator")
    rows: dict[str, list] = {}

    def put(k, v):
        rows.setdefault(k, []).append(v)

    for _ in range(n):
        inst = scenario.sample(rng)
        x, d, mask = sampler.sample(rng, inst.u[None], m=m)
        t = (
            model.mesh.normalise(torch.tensor(x).float()),
            torch.tensor(d).float(),
            torch.tensor(mask),
        )
        ctx = model.context(*t)
        f_hat = model.source(ctx)
        f_true = torch.tensor(inst.f[None]).float()
        put("peak ratio", float(f_hat.max() / f_true.max()))
        if not cnwf:
            u_hat, _ = model.field_from_context(ctx, f_hat)
            put("field err", rel(M, u_hat[0].double().numpy(), inst.u))
            continue
        op = model.operator(ctx)
        P = model.P
        W = op.W[0, :P].double().numpy()
        for tol, name in ((1e-2, "rank@1e-2"), (1e-3, "rank@1e-3")):
            put(name, float(effective_rank(model.mesh, op.W[:, :P], tol)[0]))
            put(f"sf {name}", float(effective_rank(model.mesh, op.W[:, :P], tol, True)[0]))
        mu = torch.einsum("pn,n->p", op.W[0, :P].double(), model.mesh.weights.double())
        put("mass ratio", float(mu.max() / mu.min().clamp_min(1e-300)))
        put("proj f", projection_error(M, W, inst.f))
        put("proj u", projection_error(M, W, inst.u))
        # the learned forward model given the true source, and its nonlinear flux share
        b = model.load(op, f_true)
        u_c, conv, its, _ = newton(op.L, op.alpha, op.beta, op.c, op.gamma, b, model.newton_options)
        d0, avg = incidence(P + 1)
        d0, avg = d0.to(u_c), avg.to(u_c)
        uf = torch.cat([u_c, torch.zeros_like(u_c[:, :1])], 1)
        z = op.alpha * (uf @ avg.T) + op.beta * (uf @ d0.T) + op.c
        nl = (op.gamma[:, None] * torch.tanh(z)) @ d0
        put("flux share", float(nl[0, :P].norm() / b[0].norm()))
        D = torch.einsum("ep,be,eq->bpq", d0, op.a_diff, d0)[0, :P, :P]
        put(
            "diffusion",
            float(
                torch.linalg.matrix_norm(D, 2)
                / torch.linalg.matrix_norm(model.eta * op.K_hat[0, :P, :P], 2)
            ),
        )
        u_l = torch.einsum("bp,bpn->bn", u_c, op.W[:, :P])[0].double().numpy()
        put("fwd (learned v)", rel(M, u_l, inst.u))
        A = (K / scenario.pe + dom.space.advection(inst.flow.velocity)).toarray()
        u_g = W.T @ np.linalg.solve(W @ A @ W.T, W @ (M @ inst.f))
        put("fwd (true v)", rel(M, u_g, inst.u))
        # Newton on the model's own source estimate
        b_hat = model.load(op, f_hat)
        u_h, conv_h, its_h, _ = newton(
            op.L, op.alpha, op.beta, op.c, op.gamma, b_hat, model.newton_options
        )
        put("Newton its", float(its_h[0]))
        put("converged", float(conv_h[0]))
        u_hat = torch.einsum("bp,bpn->bn", u_h, op.W[:, :P])[0].double().numpy()
        put("field err", rel(M, u_hat, inst.u))
    return rows


COLS = (
    "rank@1e-2",
    "rank@1e-3",
    "sf rank@1e-2",
    "sf rank@1e-3",
    "mass ratio",
    "proj f",
    "proj u",
    "flux share",
    "diffusion",
    "peak ratio",
    "fwd (learned v)",
    "fwd (true v)",
    "Newton its",
    "converged",
    "field err",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="circle")
    ap.add_argument(
        "--models", default="cnwf,transformer", help="NAME or LABEL=CHECKPOINT, comma-separated"
    )
    ap.add_argument("--m", default="20,100")
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from infotaxis_bench.scenarios import get_scenario

    sc = get_scenario(args.scenario)
    ms = [int(v) for v in args.m.split(",")]
    print(f"{args.scenario}, {args.n} instances (seed {args.seed}) per m, uniform sensor sets\n")
    print("| model | m | " + " | ".join(COLS) + " |")
    print("|---|---|" + "---|" * len(COLS))
    for spec in args.models.split(","):
        label, model = load(spec, sc)
        for m in ms:
            rows = diagnose(model, sc, m, args.n, args.seed)
            cells = []
            for c in COLS:
                if c not in rows:
                    cells.append("–")
                elif c == "mass ratio":
                    cells.append(f"{np.median(rows[c]):.0f}")
                elif c == "peak ratio":
                    cells.append(f"{np.median(rows[c]):.2f}")
                elif "rank" in c or c == "Newton its":
                    cells.append(f"{np.mean(rows[c]):.1f}")
                elif c in ("flux share", "diffusion"):
                    cells.append(f"{np.mean(rows[c]):.2g}")
                else:
                    cells.append(f"{np.mean(rows[c]):.3f}")
            print(f"| {label} | {m} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
