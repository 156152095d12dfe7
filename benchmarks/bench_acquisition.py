"""Timing of the active-sensing pieces (issue 4 targets; not part of the test run).

1. One full-mesh BALD evaluation from given draws, S = 16 source x T = 8 field draws on the
   default circle mesh: ms per call for the `accurate`, `fast` and closed-form `exact`
   estimators (and `variance` for scale).
2. The joint batch rule (`acquisitions/joint.py`): the five greedy steps of one batch over the
   full mesh from S = 16 exact draws (T = 1, 16 noise draws, as in
   `studies/bald_vs_variance_smc.py`'s `bald-joint` arm), the compiled kernel against the numpy
   reference side by side (order alternating, median of the repeats), and their largest
   difference.
3. Gossip cost growth in robots (8, 32, 128): seconds per iteration of (a) the controller alone
   (share + move) and (b) the whole distributed iteration, every robot drawing from its own
   exact posterior (S = 16) and computing its own BALD field.

Run: `OPENBLAS_NUM_THREADS=1 python benchmarks/bench_acquisition.py [--quick]`. BLAS is pinned
to one thread (set below if unset): the per-robot linear algebra is small, and threaded BLAS on
a shared machine made it ~10x slower.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from infotaxis_bench.acquisitions import get_acquisition  # noqa: E402
from infotaxis_bench.controllers import get_controller  # noqa: E402
from infotaxis_bench.models.exact import ExactPhysicsModel  # noqa: E402
from infotaxis_bench.posteriors import PosteriorSamples, get_posterior  # noqa: E402
from infotaxis_bench.scenarios import get_scenario  # noqa: E402
from infotaxis_bench.sensing import Observations  # noqa: E402


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def _after_five_readings(scenario, model, T: int):
    """16 x `T` draws of the Gaussian reference after 5 readings at interior nodes of a
    seeded instance, and the generator that drew them (its later draws continue the stream)."""
    dom = scenario.domain
    rng = np.random.default_rng(0)
    inst = scenario.sample(rng)
    x = dom.points[rng.choice(np.flatnonzero(~dom.boundary), 5, replace=False)]
    obs = Observations(x, inst.sense(x, rng), scenario.sigma)
    return get_posterior("gaussian").sample(model, obs, 16, T, rng), rng


def bench_bald(scenario, model, repeats: int) -> list[tuple[str, float]]:
    """Draws: the exact posterior after 5 readings (S = 16), each field perturbed by T = 8
    forward-model draws (5 % relative noise), as a learned forward model would give."""
    ex, rng = _after_five_readings(scenario, model, 8)
    field = ex.field * (1 + 0.05 * rng.standard_normal(ex.field.shape))
    ps = PosteriorSamples(ex.source, field, ex.sigma)
    rows = []
    for label, acq, samples in [
        ("bald accurate", get_acquisition("bald", estimator="accurate"), ps),
        ("bald fast", get_acquisition("bald", estimator="fast"), ps),
        ("bald exact (closed form)", get_acquisition("bald", estimator="exact"), ex),
        ("variance", get_acquisition("variance"), ps),
    ]:
        rows.append((label, _median_ms(lambda a=acq, s=samples: a(s, rng), repeats)))
    return rows


def bench_joint(scenario, model, repeats: int) -> list[str]:
    from infotaxis_bench.acquisitions.joint import joint_information, noise_draws

    ex, rng = _after_five_readings(scenario, model, 1)
    eps = noise_draws(16, 5, 16, rng)

    def batch(kernels):
        picked, out = [], []
        for _ in range(5):
            u = joint_information(ex.field, ex.sigma, picked, eps, kernels=kernels)
            picked.append(int(np.argmax(u)))
            out.append(u)
        return picked, np.array(out)

    times = {"numba": [], "numpy": []}
    got = {k: batch(k) for k in times}  # warm-up (and the compilation, or its cache load)
    for i in range(repeats):
        for k in ("numba", "numpy") if i % 2 else ("numpy", "numba"):
            t = time.perf_counter()
            batch(k)
            times[k].append(time.perf_counter() - t)
    a, b = np.median(times["numpy"]), np.median(times["numba"])
    diff = np.abs(got["numba"][1] - got["numpy"][1]).max()
    return [
        f"| joint batch, 5 greedy steps, numpy reference | {1e3 * a:.0f} |",
        f"| joint batch, 5 greedy steps, compiled | {1e3 * b:.0f} ({a / b:.2f}x faster; same "
        f"sites: {got['numba'][0] == got['numpy'][0]}, largest difference {diff:.1e} nats) |",
    ]


def bench_gossip(scenario, model, teams, iterations: int) -> list[tuple[int, float, float]]:
    dom = scenario.domain
    post, acq = get_posterior("gaussian"), get_acquisition("bald")
    rows = []
    for R in teams:
        rng = np.random.default_rng(R)
        inst = scenario.sample(rng)
        x0 = dom.points[rng.choice(np.flatnonzero(~dom.boundary), R, replace=False)]
        ctrl = get_controller("gossip")
        state = ctrl.init(x0, dom, rng)
        t_ctrl, t_all = [], []
        for _ in range(iterations):
            t0 = time.perf_counter()
            state = ctrl.share(state, inst.sense(state.positions, rng), scenario.sigma, rng)
            t1 = time.perf_counter()
            U = np.stack([acq(post.sample(model, h, 16, 1, rng), rng) for h in state.histories])
            t2 = time.perf_counter()
            state = ctrl.move(state, U, dom, rng)
            t3 = time.perf_counter()
            t_ctrl.append((t1 - t0) + (t3 - t2))
            t_all.append(t3 - t0)
        rows.append((R, float(np.mean(t_ctrl)), float(np.mean(t_all))))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, teams 8 and 32 only")
    ap.add_argument("--joint-only", action="store_true", help="only the joint batch rule (2)")
    args = ap.parse_args()
    scenario = get_scenario("circle")
    t0 = time.perf_counter()
    model = ExactPhysicsModel(scenario)
    model.field_modes  # noqa: B018 - build the prior and the 36 x 65 hypothesis solves
    setup = time.perf_counter() - t0
    print(f"date {datetime.date.today()}  machine {platform.machine()}  nproc {os.cpu_count()}")
    print(f"circle mesh: {scenario.domain.n} nodes; exact model setup {setup:.2f} s")
    print("\n| evaluation (S=16, T=8, full mesh) | ms per call |\n|---|---|")
    if not args.joint_only:
        for label, ms in bench_bald(scenario, model, 3 if args.quick else 10):
            print(f"| {label} | {ms:.1f} |")
    for row in bench_joint(scenario, model, 3 if args.quick else 6):
        print(row)
    if args.joint_only:
        return
    teams = (8, 32) if args.quick else (8, 32, 128)
    print("\n| robots | controller s/iter (share+move) | full iteration s/iter |\n|---|---|---|")
    for R, tc, ta in bench_gossip(scenario, model, teams, 2 if args.quick else 3):
        print(f"| {R} | {tc:.4f} | {ta:.2f} |")


if __name__ == "__main__":
    main()
