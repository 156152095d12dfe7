"""A user's floor plan (`examples/lab/lab.toml`) at growing node counts: what each step costs.

For each mesh size `h`, in a fresh cache folder and one thread: meshing (gmsh, checks and
the admissible region), P1 assembly (stiffness, mass, the advection matrix of one nodal
velocity), one Taylor-Hood Stokes solve (all outlets open), one advection-diffusion LU, one
SMC update from the prior (15 readings: the response tables of 3 flows, the LUs and the
sampler), a continuing update with 3 more readings, and one BALD field on its 32 draws.

Usage: python benchmarks/bench_own_geometry.py [--h 0.2,0.1,0.065,0.046] [--particles 256]
Prints markdown rows for `reports/benchmarks.md`.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

LAB = Path(__file__).parents[1] / "examples" / "lab" / "lab.toml"


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", default="0.2,0.1,0.065,0.046")
    ap.add_argument("--particles", type=int, default=256)
    args = ap.parse_args()
    os.environ["INFOTAXIS_BENCH_CACHE"] = tempfile.mkdtemp(prefix="itb-bench-own-")
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from infotaxis_bench.acquisitions import get_acquisition
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.physics import P1Space, stokes_velocity
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.scenarios.user import UserScenario
    from infotaxis_bench.sensing import Observations

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(
        "| h | nodes | mesh (s) | P1 assembly (s) | Stokes (s) | A-D LU (s) | SMC from prior, "
        "15 readings (s) | SMC +3 readings (s) | BALD field (s) | peak RSS (GB) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for h in (float(v) for v in args.h.split(",")):
        sc, t_mesh = timed(lambda h=h: UserScenario(LAB, h=h))
        dom = sc.domain
        v0 = np.random.default_rng(0).standard_normal((dom.n, 2))

        def assemble(dom=dom, v0=v0):
            s = P1Space(dom.points, dom.triangles)
            return s.K, s.M, s.advection(v0)

        _, t_asm = timed(assemble)
        mask = np.ones(sc.n_outlets, dtype=bool)
        v, t_stokes = timed(
            lambda sc=sc: stokes_velocity(sc.domain, sc.inlet_names, sc.outlet_names)
        )
        _, t_lu = timed(lambda sc=sc, v=v: sc.solver.factorize(v))
        rng = np.random.default_rng(1)
        inst = sc.sample(rng, n_sources=2)
        sc.flow(mask)  # the remaining flows are solved inside the SMC timing
        x = sc.admissible_region.sample((18,), rng)
        d = inst.sense(x, rng)
        exact = load_surrogate("exact", sc)
        post = get_posterior("smc", n_particles=args.particles)
        obs15 = Observations(x[:15], d[:15], sc.sigma)
        s, t_smc = timed(lambda: post.sample(exact, obs15, 32, 1, np.random.default_rng(2)))
        obs18 = Observations(x, d, sc.sigma)
        s, t_more = timed(lambda: post.sample(exact, obs18, 32, 1, np.random.default_rng(3)))
        bald = get_acquisition("bald")
        _, t_bald = timed(lambda s=s: bald.utility(s, np.random.default_rng(4)))
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(
            f"| {h:g} | {dom.n} | {t_mesh:.2f} | {t_asm:.3f} | {t_stokes:.2f} | {t_lu:.3f} | "
            f"{t_smc:.2f} | {t_more:.2f} | {t_bald:.3f} | {rss:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
