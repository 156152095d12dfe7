"""Generation speed: our basix/numpy P1 assembly and solve against scikit-fem, in one run.

    python benchmarks/bench_generate.py [--instances 200] [--repeats 5] [--no-cli]

For each scenario at its default mesh it times, with the same mesh and the same conventions
(load `M f`, nodal P1 velocity, `u = 0` on the boundary, degree-2 quadrature):

* assembly from scratch: the P1 space / scikit-fem `Basis` plus `K`, `M` and `C(v)`;
* per-instance assembly: the system matrix `A = K/Pe + C(v)` of one new flow, with the
  mesh-level objects already built (ours: `AdvectionDiffusion.matrix`; scikit-fem: `asm` of
  the advection form with the nodal velocity, plus `K/Pe`);
* the kernel alone: `C(v)` for a nodal velocity;
* the solve: ours `AdvectionDiffusion.solve(matrix=A)` (SuperLU, fill-reducing order
  precomputed from the pattern), scikit-fem `solve(*condense(A, M f, D=boundary))`;
* instances per second: `Scenario.sample` end to end (ours), and the same instances solved
  with scikit-fem (same sources and flows; per-instance assembly + solve).

It checks that both codes produce the same matrices and solutions to round-off, reports the
hallway's one-off cost (63 Stokes flows) and finally times the command
`infotaxis-bench generate --scenario circle --n 4096 --workers 2`.

Times are the minimum over `--repeats` runs of the mean over a loop, on whatever the machine
gives us (the load average is printed: other processes inflate absolute numbers, ratios
measured interleaved in one run are more stable). scikit-fem is a benchmark-only dependency
(`pip install -e ".[bench]"`).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def best_of(fn, repeats: int, inner: int = 1) -> float:
    """Minimum over `repeats` of the mean wall time (seconds) of `inner` calls of `fn`."""
    fn()  # warm caches / lazy attributes
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - t) / inner)
    return best


def skfem_system(points, triangles):
    """scikit-fem objects for the same P1 problem: basis, forms and a `build(v)` helper."""
    from skfem import Basis, BilinearForm, ElementTriP1, MeshTri
    from skfem.helpers import dot, grad

    @BilinearForm
    def laplace(u, v, w):
        return dot(grad(u), grad(v))

    @BilinearForm
    def mass(u, v, w):
        return u * v

    @BilinearForm
    def advection(u, v, w):  # C_ij = int phi_i (vel . grad phi_j): test v = phi_i
        return v * (w.vx * grad(u)[0] + w.vy * grad(u)[1])

    mesh = MeshTri(np.ascontiguousarray(points.T), np.ascontiguousarray(triangles.T))
    return mesh, (lambda: Basis(mesh, ElementTriP1(), intorder=2)), laplace, mass, advection


def bench_scenario(name: str, args) -> dict:
    from skfem import asm, condense, solve

    from infotaxis_bench.physics import P1Space
    from infotaxis_bench.scenarios import get_scenario

    sc = get_scenario(name)
    domain = sc.domain
    pts, tris = domain.points, domain.triangles
    row = {"scenario": name, "nodes": domain.n, "cells": len(tris)}
    if name == "hallway":  # one-off: the 63 Stokes flows (cold cache)
        t = time.perf_counter()
        sc.flow_hypotheses()
        row["flows_s"] = time.perf_counter() - t
    rng = np.random.default_rng(0)
    inst = sc.sample(rng)
    v = np.array(inst.velocity)
    pe = sc.pe
    D = np.flatnonzero(domain.boundary)

    mesh, make_basis, laplace, mass, advection = skfem_system(pts, tris)
    basis = make_basis()

    def sk_adv(vel):
        return asm(
            advection, basis, vx=basis.interpolate(vel[:, 0]), vy=basis.interpolate(vel[:, 1])
        )

    K_sk, M_sk = asm(laplace, basis), asm(mass, basis)

    # ---- assembly from scratch --------------------------------------------------------------
    def ours_scratch():
        s = P1Space(pts, tris)
        return s.stiffness(), s.mass(), s.advection(v)

    def sk_scratch():
        b = make_basis()
        vx, vy = b.interpolate(v[:, 0]), b.interpolate(v[:, 1])
        return asm(laplace, b), asm(mass, b), asm(advection, b, vx=vx, vy=vy)

    r = args.repeats
    row["scratch_ours"] = best_of(ours_scratch, r, 3)
    row["scratch_skfem"] = best_of(sk_scratch, r, 3)
    K, M, C = ours_scratch()
    Ks, Ms, Cs = sk_scratch()
    row["matrix_diff"] = max(abs(K - Ks).max(), abs(M - Ms).max(), abs(C - Cs).max())

    # ---- per-instance system assembly and the C(v) kernel -----------------------------------
    solver = sc.solver
    if inst.flow.direction is not None:
        d = inst.flow.direction
        row["system_ours"] = best_of(lambda: solver.matrix(direction=d), r, 20)
    else:
        row["system_ours"] = best_of(lambda: solver.matrix(v), r, 20)
    row["system_skfem"] = best_of(lambda: (K_sk / pe + sk_adv(v)).tocsr(), r, 20)
    row["kernel_ours"] = best_of(lambda: domain.space.advection(v), r, 20)
    row["kernel_skfem"] = best_of(lambda: sk_adv(v), r, 20)

    # ---- solve ------------------------------------------------------------------------------
    A = solver.matrix(v)
    A_sk = (K_sk / pe + sk_adv(v)).tocsr()
    row["solve_ours"] = best_of(lambda: solver.solve(inst.f, matrix=A), r, 10)
    row["solve_skfem"] = best_of(lambda: solve(*condense(A_sk, M_sk @ inst.f, D=D)), r, 10)
    u_sk = solve(*condense(A_sk, M_sk @ inst.f, D=D))
    row["solution_diff"] = float(np.abs(u_sk - inst.u).max() / np.abs(inst.u).max())

    # ---- instances per second ---------------------------------------------------------------
    n = args.instances
    best_ours, insts = np.inf, []
    for _ in range(max(1, r // 2)):
        g = np.random.default_rng(1)
        t = time.perf_counter()
        insts = [sc.sample(g) for _ in range(n)]
        best_ours = min(best_ours, time.perf_counter() - t)
    row["ips_ours"] = n / best_ours

    def sk_generate():
        worst = 0.0
        for i in insts:
            u = solve(*condense((K_sk / pe + sk_adv(i.velocity)).tocsr(), M_sk @ i.f, D=D))
            worst = max(worst, float(np.abs(u - i.u).max() / np.abs(i.u).max()))
        return worst

    best_sk = np.inf
    for _ in range(max(1, r // 2)):
        t = time.perf_counter()
        worst = sk_generate()
        best_sk = min(best_sk, time.perf_counter() - t)
    # scikit-fem does not sample sources: add our sampling cost to be fair to it
    t = time.perf_counter()
    g = np.random.default_rng(1)
    from infotaxis_bench.scenarios.sources import gaussian_sources, sample_source_params

    for _ in range(n):
        sc.sample_flow(g)
        xy, amp = sample_source_params(domain, g, sc.max_sources, sc.width, sc.amplitude_range)
        gaussian_sources(domain, xy, amp, sc.width)
    sampling = time.perf_counter() - t
    row["ips_skfem"] = n / (best_sk + sampling)
    row["sampling_ms"] = 1e3 * sampling / n
    row["generate_diff"] = worst
    assert row["matrix_diff"] < 1e-12, row
    assert row["solution_diff"] < 1e-10 and worst < 1e-10, row
    return row


def bench_cli(n: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "circle.nc"
        cmd = [
            "infotaxis-bench",
            "generate",
            "--scenario",
            "circle",
            "--n",
            str(n),
            "--workers",
            str(workers),
            "--out",
            str(out),
            "--quiet",
        ]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        size = out.stat().st_size
    return {
        "cmd": " ".join(cmd[:-3] + ["--out", "PATH.nc"]),
        "wall": wall,
        "cpu": cpu,
        "bytes": size,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="generation benchmark vs scikit-fem")
    ap.add_argument("--instances", type=int, default=200, help="instances per scenario timing")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cli-n", type=int, default=4096)
    ap.add_argument("--no-cli", action="store_true", help="skip the CLI timing")
    ap.add_argument(
        "--use-cache",
        action="store_true",
        help="use the user's mesh/flow cache (default: a fresh temporary one, so "
        "the hallway's one-off flow cost is measured)",
    )
    args = ap.parse_args(argv)
    if not args.use_cache:
        os.environ["INFOTAXIS_BENCH_CACHE"] = tempfile.mkdtemp(prefix="itb-bench-")

    import scipy
    import skfem

    import infotaxis_bench

    print(f"# bench_generate  {time.strftime('%Y-%m-%d %H:%M')}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"scikit-fem {skfem.__version__}, infotaxis_bench {infotaxis_bench.__version__}"
    )
    print(f"cpus: {os.cpu_count()}, load average before: {os.getloadavg()}")
    rows = [bench_scenario(name, args) for name in ("circle", "hallway")]

    print("\n| | circle | hallway |\n|---|---|---|")
    print(
        f"| mesh (nodes / cells) | {rows[0]['nodes']} / {rows[0]['cells']} | "
        f"{rows[1]['nodes']} / {rows[1]['cells']} |"
    )

    def line(label, key, unit=1e3, fmt="{:.2f}"):
        cells = []
        for r in rows:
            o, s = r[f"{key}_ours"], r[f"{key}_skfem"]
            cells.append(f"{fmt.format(o * unit)} vs {fmt.format(s * unit)} (x{s / o:.1f})")
        print(f"| {label} | " + " | ".join(cells) + " |")

    line("assembly from scratch, K + M + C(v), ms: ours vs skfem (speed-up)", "scratch")
    line("per-instance system A = K/Pe + C(v), ms", "system")
    line("advection kernel C(v), nodal v, ms", "kernel")
    line("solve (LU + back-substitution), ms", "solve")
    cells = [
        f"{r['ips_ours']:.0f} vs {r['ips_skfem']:.0f} (x{r['ips_ours'] / r['ips_skfem']:.1f})"
        for r in rows
    ]
    print("| instances / s, one process: ours vs skfem | " + " | ".join(cells) + " |")
    print(
        f"| source sampling (both), ms / instance | {rows[0]['sampling_ms']:.2f} | "
        f"{rows[1]['sampling_ms']:.2f} |"
    )
    print(
        f"| max rel. difference of matrices / solutions | {rows[0]['matrix_diff']:.1e} / "
        f"{max(rows[0]['solution_diff'], rows[0]['generate_diff']):.1e} | "
        f"{rows[1]['matrix_diff']:.1e} / "
        f"{max(rows[1]['solution_diff'], rows[1]['generate_diff']):.1e} |"
    )
    print(
        "\nhallway one-off: 63 Stokes flows (Taylor-Hood, cold cache) in "
        f"{rows[1]['flows_s']:.1f} s"
    )
    if not args.no_cli:
        c = bench_cli(args.cli_n, 2)
        print(
            f"\n`{c['cmd']}`: {c['wall']:.1f} s wall, {c['cpu']:.1f} s CPU (all processes), "
            f"{args.cli_n / c['wall']:.0f} instances/s, file {c['bytes'] / 1e6:.1f} MB"
        )
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
