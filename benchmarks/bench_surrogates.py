"""Surrogate costs on the default circle mesh, measured side by side in one run.

1. OT training loss for a batch of 16: shared-kernel Sinkhorn on the full mesh, the same with
   the true source's support truncated (per-sample kernels), and the pooled-support loss the
   trainer uses; each against exact `emd2` W2^2 (relative error).
2. Posterior draws (encode + source + solve + fine field), one torch thread: one draw, a
   64-draw MC-dropout posterior (S=8, T=8) batched with shared (default) and independent
   masks, and 64 draws unbatched, for the CNWF and the transformer; with --checkpoint-dir also
   the CNWF's `refined` posterior.
3. One training step (forward + backward, batch 16) of each model.

Usage: python benchmarks/bench_surrogates.py [--threads 1] [--checkpoint-dir DIR]
Prints a markdown table; copy it to reports/benchmarks.md with the machine and date.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch


def timeit(fn, repeat: int = 5) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


class TruncatedSinkhorn:
    """Reference variant: per-sample kernels on the true source's truncated support."""

    def __init__(self, points, eps=0.01, iters=50, tol=1e-4):
        p = torch.as_tensor(points).double()
        self.K = torch.exp(-(torch.cdist(p, p) ** 2) / eps)
        self.eps, self.iters, self.tol = eps, iters, tol

    @torch.no_grad()
    def __call__(self, a, b):
        srt, idx = torch.sort(b, 1, descending=True)
        keep = (torch.cumsum(srt, 1) - srt) < (1 - self.tol)
        m = int(keep.sum(1).max())
        idx, w = idx[:, :m], srt[:, :m] * keep[:, :m]
        w = w / w.sum(1, keepdim=True)
        Kab = self.K[:, idx].permute(1, 0, 2)
        v = torch.ones_like(w)
        for _ in range(self.iters):
            u = a / torch.bmm(Kab, v[..., None])[..., 0].clamp_min(1e-300)
            v = w / torch.bmm(u[:, None, :], Kab)[:, 0].clamp_min(1e-300)
        return m


def gather_advection(mesh, W, stream):
    """Reference: the coarse advective operator by gathering W at the triangles (the first
    implementation), to time against the sparse cell-gradient form in `FineMesh`."""
    v = mesh.cell_velocity(stream)
    vg = torch.einsum("Bcd,cbd->Bcb", v, mesh.grad)
    Wc = W[:, :, mesh.tri]
    left = Wc.sum(-1) * (mesh.area / 3.0)
    right = torch.einsum("Bpcb,Bcb->Bpc", Wc, vg)
    return left @ right.transpose(1, 2)


class CellGradientAdvection:
    """Reference: the session-2 form, W C W^T = (W summed over each cell's vertices * |c|/3)
    @ (W's cell gradients . v)^T, from three fixed sparse (c, n) matrices."""

    def __init__(self, mesh) -> None:
        import scipy.sparse

        from infotaxis_bench.models.fine import _sparse

        tri, nc = mesh.tri.numpy(), mesh.tri.shape[0]
        rows, cols = np.repeat(np.arange(nc), 3), tri.ravel()
        area, grad = mesh.area.numpy(), mesh.grad.numpy()
        mat = lambda vals: _sparse(  # noqa: E731
            scipy.sparse.coo_matrix((vals, (rows, cols)), shape=(nc, mesh.n)), mesh.area.dtype
        )
        self.mesh = mesh
        self.sum_t = mat(np.repeat(area / 3.0, 3))
        self.gx_t, self.gy_t = mat(grad[:, :, 0].ravel()), mat(grad[:, :, 1].ravel())

    def __call__(self, W, stream):
        m = self.mesh
        v = m.cell_velocity(stream)
        left = m._spmm(self.sum_t, W)
        right = m._spmm(self.gx_t, W) * v[:, None, :, 0] + m._spmm(self.gy_t, W) * v[:, None, :, 1]
        return left @ right.transpose(1, 2)


def operator_rows(model) -> list[str]:
    """Coarse-operator products for 64 draws (P + 1 = 33): CSR (used) vs COO sparse for
    W K W^T; for W C(v) W^T the block-diagonal fine-matrix form (used) against the two earlier
    forms, side by side."""
    import copy

    mesh = model.mesh
    g = torch.Generator().manual_seed(0)
    W = torch.softmax(torch.randn(64, mesh.n, 33, generator=g), -1).transpose(1, 2).contiguous()
    psi = torch.randn(64, mesh.n, generator=g)
    coo = copy.deepcopy(mesh)
    for name in ("K_sparse", "M_sparse"):
        setattr(coo, name, getattr(mesh, name).to_sparse_coo().coalesce())
    cellgrad = CellGradientAdvection(mesh)
    used = mesh.advection_coarse(W, psi)
    err = max(
        float((gather_advection(mesh, W, psi) - used).abs().max()),
        float((cellgrad(W, psi) - used).abs().max()),
    )
    rows = []
    for label, fn in (
        ("W K W^T, CSR (used)", lambda: mesh.stiffness_coarse(W)),
        ("W K W^T, COO", lambda: coo.stiffness_coarse(W)),
        ("W C(v) W^T, block-diagonal fine C(v), CSR (used)", lambda: mesh.advection_coarse(W, psi)),
        ("W C(v) W^T, sparse cell gradients (session 2)", lambda: cellgrad(W, psi)),
        ("W C(v) W^T, gather at triangles (session 1)", lambda: gather_advection(mesh, W, psi)),
    ):
        rows.append(f"| coarse operator, 64 draws: {label} | {1e3 * timeit(fn, 3):.0f} ms | |")
    rows[-1] = rows[-1][:-3] + f"| max abs difference to the used form {err:.1e} |"
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--checkpoint-dir", default=None, help="use trained checkpoints (cnwf-circle.pt, ...)"
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from infotaxis_bench.metrics import w2_squared
    from infotaxis_bench.models.checkpoint import build_model, load_checkpoint
    from infotaxis_bench.models.ot import SinkhornLoss
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.sensing import Observations
    from infotaxis_bench.training.losses import loss_terms
    from infotaxis_bench.training.sampler import ObservationSampler

    sc = get_scenario("circle")
    dom = sc.domain
    rng = np.random.default_rng(0)
    insts = [sc.sample(rng) for _ in range(32)]
    A = torch.tensor(np.stack([i.f * dom.weights for i in insts[:16]]))
    B = torch.tensor(np.stack([i.f * dom.weights for i in insts[16:]]))
    exact = np.array(
        [
            w2_squared(insts[k].f, insts[16 + k].f, dom.points, dom.weights, support_tol=1e-9)
            for k in range(16)
        ]
    )
    rows = [
        f"mesh: circle, {dom.n} nodes; torch threads {args.threads}",
        "",
        "| item | time | note |",
        "|---|---|---|",
    ]
    full = SinkhornLoss(dom.points, dom.weights, n_support=None)
    pooled = SinkhornLoss(dom.points, dom.weights)
    trunc = TruncatedSinkhorn(dom.points)
    for name, loss in (
        ("full mesh, shared kernel", full),
        (f"pooled support ({pooled.k} points)", pooled),
    ):
        t = timeit(lambda: loss(A.float(), B.float()), 3)
        err = np.abs(loss(A.float(), B.float()).detach().numpy() - exact) / exact
        rows.append(
            f"| OT loss, batch 16, {name} | {1e3 * t:.0f} ms | rel. error vs emd2: median {np.median(err):.2f}, max {err.max():.2f} |"
        )
    m = trunc(A, B)
    t = timeit(lambda: trunc(A, B), 3)
    rows.append(
        f"| OT loss, batch 16, truncated true support (per-sample kernels, {m} nodes max) | {1e3 * t:.0f} ms | (a, b) iterations only |"
    )

    sampler = ObservationSampler(dom)
    x, cells, bary = sampler.points(rng, 20)
    obs = Observations(x, np.einsum("kv,kv->k", bary, insts[0].u[dom.triangles[cells]]))
    post = get_posterior("mc_dropout")
    post_indep = get_posterior("mc_dropout", masks="independent")
    for name in ("cnwf", "transformer"):
        if args.checkpoint_dir:
            path = Path(args.checkpoint_dir) / f"{name}-circle.pt"
            model, _ = load_checkpoint(path, sc)
        else:
            model = build_model(name, sc)
        if name == "cnwf":
            rows += operator_rows(model)
        t1 = timeit(lambda: post.sample(model, obs, 1, 1, np.random.default_rng(0)))
        t64 = timeit(lambda: post.sample(model, obs, 8, 8, np.random.default_rng(0)))
        t64i = timeit(lambda: post_indep.sample(model, obs, 8, 8, np.random.default_rng(0)))
        t64u = timeit(
            lambda: [post.sample(model, obs, 1, 1, np.random.default_rng(k)) for k in range(64)], 1
        )
        rows.append(
            f"| {name}: one posterior draw (S=1, T=1) | {1e3 * t1:.0f} ms | encode + source + solve + fine field |"
        )
        rows.append(
            f"| {name}: 64-draw posterior (S=8, T=8), batched, shared masks (default) | {1e3 * t64:.0f} ms | {1e3 * t64 / 64:.1f} ms per draw |"
        )
        rows.append(
            f"| {name}: 64-draw posterior (S=8, T=8), batched, independent masks | {1e3 * t64i:.0f} ms | {1e3 * t64i / 64:.1f} ms per draw |"
        )
        rows.append(
            f"| {name}: 64 draws unbatched (64 calls S=1, T=1) | {1e3 * t64u:.0f} ms | {1e3 * t64u / 64:.1f} ms per draw |"
        )
        if name == "cnwf" and args.checkpoint_dir:  # the refinement uses the calibration file
            ref = get_posterior("refined")
            t64r = timeit(lambda: ref.sample(model, obs, 8, 8, np.random.default_rng(0)), 3)
            t32r = timeit(lambda: ref.sample(model, obs, 8, 4, np.random.default_rng(0)), 3)
            rows.append(
                f"| {name}: refined posterior (50 steps), S=8, T=8 / S=8, T=4 | {1e3 * t64r:.0f} / {1e3 * t32r:.0f} ms | MC dropout + the MAP refinement of the 8 source draws |"
            )
        idx = np.arange(16)
        xs, ds, ms = sampler.sample(rng, np.stack([i.u for i in insts[:16]]))
        tens = (
            model.mesh.normalise(torch.tensor(xs, dtype=torch.float32)),
            torch.tensor(ds, dtype=torch.float32),
            torch.tensor(ms),
            torch.tensor(np.stack([i.f for i in insts[:16]]), dtype=torch.float32),
            torch.tensor(np.stack([i.u for i in insts[:16]]), dtype=torch.float32),
        )
        model.train()

        def step():
            fe, fw, ot, _, _ = loss_terms(model, pooled, *tens, 1.0)
            (fe + fw + 2 * ot).mean().backward()

        del idx
        rows.append(
            f"| {name}: training step, batch 16 (fwd + bwd) | {1e3 * timeit(step, 3):.0f} ms | |"
        )
    print("\n".join(rows))


if __name__ == "__main__":
    main()
