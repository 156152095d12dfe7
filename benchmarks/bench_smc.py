"""`exact@smc`: speed, memory, particle and angle-grid convergence, calibration and SBC.

Parts (`--part`, comma list; default all):

* `speed`: one thread, default mesh. The once-per-process precomputation (LU of every
  tabulated flow, the lattice bumps), a posterior from scratch with 100 readings, an
  incremental update with 5 new readings on top of 100, a 64-draw nodal field, the
  tables' memory and the peak RSS.
* `interp`: the tabulated readings against the exact FEM solve (max error / sigma) at the
  default lattice and angle grid, over random instances and sensors.
* `particles`: W2^2 of the posterior mean at N and 2N particles (and the angle grid halved)
  on the same instances and sensor sets; the relative change is the convergence figure.
* `calibration`: coverage of the 90 % credible sets of n (highest-probability set) and of the
  flow (the circle's angle: the shortest arc holding 90 %; the hallway's outlet set: the
  highest-probability sets) over prior instances with m readings.
* `calibration_learned`: `cnwf@smc` against `exact@smc` on the same prior instances: the
  coverage of the count's 90 % set and of the source's centre of mass (central 90 % intervals
  of x and y), the posterior-mean W2², with the fitted discrepancy `tau`, independent per reading (`white`) or
  correlated between sensors (`correlated`); `--models` picks them.
* `sbc`: simulation-based calibration ranks (Talts et al. 2018) of n, the flow and a centre
  coordinate, chi-square p-values.
* `kernels`: the compiled sweeps and the separable lattice product (`kernels="numba"`, the
  default) against the numpy reference (`kernels="numpy"`: numpy sweeps, dense product) in one
  process, on the same readings and seeds, the two paths interleaved (the order alternates):
  the median ratios reference / compiled of the response table, the posterior from scratch
  with 100 readings, its sweeps alone (without the table) and the update +5 on 100.
* `moves`: birth/death jumps between counts (`jumps=True`) against the fixed-count populations
  on the same instances and sensor sets: mean p(true n), posterior-mean W2² and its paired
  ratio (per-instance rows saved with `--save`, so the settings can run in separate processes).
* `table`: the response table for 100 readings, side by side in one process on the same
  sensors and LU factors: the adjoint solves by SuperLU or compiled (`ResponseMap(solves=)`),
  the product's factors with their subnormal float tails (`_FLUSH = 0`, as before
  2026-12-17) or flushed, the separable product's spreading by scipy or compiled, and the
  dense product for reference; median seconds and ratios.
* `compile`: the kernels' one-time compilation, cold (an empty numba cache) and warm (the
  cache filled), each in a fresh process.
* `updates`: a closed loop's updates (+5 readings from 20 to 100), side by side in one
  process: every count swept and every flow's columns computed (the sampler before
  `freeze` and `on_demand`), the negligible counts frozen, and the defaults (frozen counts,
  columns on demand): update times, frozen counts, restarts, the paired posterior-mean W2²,
  p(true n) and the coverage of the count's and the flow's 90 % sets at 100 readings, and one
  more update, +5 on 100. `--updates ess0.5,ess0.3` compares tempering ESS targets instead,
  `--updates default,reweight` the weighted last stage (`reweight_ess`).
* `sweeps`: the compiled sweeps (`models/sweeps.py`) against the same kernels driven from
  numpy, side by side in one process: the posterior from scratch on 100 readings, a closed
  loop's +5 updates from 20 to 100, the posterior-mean source, and whether p(n) agrees.
* `columns`: the closed loop's compact table (a grown buffer carries only the flows its
  base's update read, the others' first columns in a prefix) against one that carries every
  flow, side by side in one process: update time, table bytes held at 100 readings, p(n).
* `versus`: `exact@smc` and `cnwf@smc` against the shipped CNWF's 64-draw MC-dropout
  posterior on the same readings in one process (the speed targets' own ratio): a closed
  loop's +5 updates from 20 to 100 readings, and the posterior from scratch on 100.

Usage: python benchmarks/bench_smc.py --scenario circle [--part speed,particles] [--n 20]
       [--smc ess=0.3] (SMCConfig fields for every part's sampler)
Results are printed as markdown rows for `reports/benchmarks.md`.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402


def _setup(scenario):
    from infotaxis_bench.metrics import cost_matrix
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.scenarios import get_scenario

    sc = get_scenario(scenario)
    return sc, load_surrogate("exact", sc), cost_matrix(sc.domain.points)


def _sensors(sc, inst, m, rng):
    from infotaxis_bench.sensing import Observations

    d = sc.domain
    x = rng.uniform(d.points.min(0), d.points.max(0), (8 * m + 50, 2))
    x = x[d.contains(x)][:m]
    return Observations(x, inst.sense(x, rng), sc.sigma)


def _flow_value(sc, inst):
    if sc.flow_param == "theta":
        return inst.flow.params["theta"]
    mask = inst.flow.params["open_outlets"]
    return float(sum(int(b) << i for i, b in enumerate(mask)) - 1)


def speed(sc, ex, args):
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.sensing import Observations

    post = get_posterior("smc")
    eng = post.engine(sc)
    t = time.perf_counter()
    for j in range(eng.responses.n_flows):
        eng.responses.factor(j)
    rm = eng.responses
    _ = rm._unit_bumps if rm.product == "dense" else rm._separable
    _ = eng.model.region._raster, eng.model.region.area
    pre = time.perf_counter() - t
    rows = [
        f"| precomputation (LU of {eng.responses.n_flows} flows, lattice, raster) | {pre:.2f} s |"
    ]
    scratch, inc, field, table, restarts = [], [], [], [], []
    for seed in range(args.n):
        rng = np.random.default_rng(seed)
        inst = sc.sample(rng)
        obs = _sensors(sc, inst, 105, rng)
        first = Observations(obs.x[:100], obs.d[:100], obs.sigma)
        t = time.perf_counter()
        eng.responses.table(first.x)
        table.append(time.perf_counter() - t)
        t = time.perf_counter()
        post.sample(ex, first, 1, 1, np.random.default_rng(seed))
        scratch.append(time.perf_counter() - t)
        t = time.perf_counter()
        s = post.sample(ex, obs, 1, 1, np.random.default_rng(seed + 1))
        inc.append(time.perf_counter() - t)
        restarts.append(s.info["restarts"])
        state = s.info["posterior"]
        t = time.perf_counter()
        _, flow, c, b = state.draw(64, np.random.default_rng(0))
        eng.responses.fields(eng.responses.sources(c, b), flow)
        field.append(time.perf_counter() - t)
    F, L = eng.responses.n_flows, len(eng.responses.lattice)
    rows += [
        f"| posterior from scratch, 100 readings (median of {args.n}) | {np.median(scratch):.2f} s "
        f"(of which the response table {np.median(table):.2f} s) |",
        f"| incremental update, +5 readings on 100 | {np.median(inc):.2f} s "
        f"({sum(restarts)} restarts in {args.n}) |",
        f"| 64-draw nodal field | {1e3 * np.median(field):.0f} ms |",
        f"| response table memory, 100 readings | {F * L * 100 * 4 / 2**20:.0f} MiB (float32, {F} flows x {L} lattice centres) |",
        f"| peak RSS of the process | {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB |",
    ]
    return rows


def interp(sc, ex, args):
    from infotaxis_bench.models.responses import ResponseMap

    rm = ResponseMap(sc)
    worst = []
    for seed in range(args.n):
        rng = np.random.default_rng(seed)
        inst = sc.sample(rng)
        obs = _sensors(sc, inst, 50, rng)
        T = rm.table(obs.x)
        Z = rm.mass(inst.source_xy)
        beta = inst.amplitudes * Z / np.sum(inst.amplitudes * Z)
        flow = np.full(len(beta), _flow_value(sc, inst))
        pred = beta @ rm.responses(T, flow, inst.source_xy)
        worst.append(np.abs(pred - sc.domain.interpolate(inst.u, obs.x)).max() / sc.sigma)
    return [
        f"| tabulated readings vs FEM solve, max error / sigma over {args.n} instances x 50 "
        f"sensors | median {np.median(worst):.3f}, max {np.max(worst):.3f} |"
    ]


def particles(sc, ex, args):
    from infotaxis_bench.metrics import cost_matrix, w2_squared
    from infotaxis_bench.posteriors import get_posterior

    d = sc.domain
    C = cost_matrix(d.points)
    configs = {
        "N=256": {"n_particles": 256},
        "N=512 (default)": {},
        "N=1024": {"n_particles": 1024},
    }
    if sc.flow_param == "theta":
        configs["N=512, 288 angles"] = {"n_angles": 288}
    from infotaxis_bench.stats import ratio_interval

    rows = [
        "| m | setting | posterior-mean W2² | ratio to N = 512 (paired bootstrap) | mean p(true n) |",
        "|---|---|---|---|---|",
    ]
    for m in args.m:
        res = {k: [] for k in configs}
        pn = {k: [] for k in configs}
        for seed in range(args.n):
            rng = np.random.default_rng([seed, m])
            inst = sc.sample(rng)
            obs = _sensors(sc, inst, m, rng)
            for k, cfg in configs.items():
                s = get_posterior("smc", **cfg).sample(ex, obs, 1, 1, np.random.default_rng(seed))
                mean = s.info["posterior"].mean_source()
                res[k].append(w2_squared(mean, inst.f, d.points, d.weights, C, 1e-6))
                pn[k].append(float(s.info["p_n"][len(inst.source_xy) - 1]))
        base = np.array(res["N=512 (default)"])
        for k, v in res.items():
            r, lo, hi = ratio_interval(np.array(v), base)
            rows.append(
                f"| {m} ({args.n} instances) | {k} | {np.mean(v):.4f} | "
                f"{r:.2f} [{lo:.2f}, {hi:.2f}] | {np.mean(pn[k]):.2f} |"
            )
    return rows


def _hpd_count(p, true_n, level=0.9):
    """Whether the smallest set of values holding >= `level` of `p` covers value `true_n`
    (1-based), and that set's posterior mass: a discrete set holds more than `level`, so a
    calibrated posterior covers the truth as often as the sets' mean mass, not `level`."""
    order = np.argsort(p)[::-1]
    keep = order[: int(np.searchsorted(np.cumsum(p[order]), level) + 1)]
    return (true_n - 1) in keep, float(p[keep].sum())


def _arc_covers(theta_draws, theta, level=0.9):
    """The shortest arc holding `level` of the draws covers `theta`."""
    t = np.sort(np.mod(theta_draws, 2 * np.pi))
    N = len(t)
    k = int(np.ceil(level * N))
    ext = np.concatenate([t, t + 2 * np.pi])
    widths = ext[k - 1 : k - 1 + N] - ext[:N]
    i = int(np.argmin(widths))
    lo = ext[i]
    return np.mod(theta - lo, 2 * np.pi) <= widths[i]


def _flow_covered(sc, state, inst, rng):
    """Whether the posterior's 90 % set of the flow covers the instance's flow, and the set's
    mass: the circle's shortest arc holding 90 % of 2,000 draws (mass 0.9), the hallway's
    highest-probability outlet sets (`_hpd_count`)."""
    if sc.flow_param == "theta":
        _, flow, _, _ = state.draw(2000, rng)
        return _arc_covers(flow, inst.flow.params["theta"]), 0.9
    return _hpd_count(state.flow_probs(), int(_flow_value(sc, inst)) + 1)


def calibration(sc, ex, args):
    from infotaxis_bench.posteriors import get_posterior

    post = get_posterior("smc", cache=1)
    rows = []
    for m in args.m:
        cov_n, cov_f, mass_n, mass_f = [], [], [], []
        for seed in range(args.n):
            rng = np.random.default_rng([seed, m, 7])
            inst = sc.sample(rng)
            obs = _sensors(sc, inst, m, rng)
            s = post.sample(ex, obs, 1, 1, rng)
            state = s.info["posterior"]
            hit, mass = _hpd_count(state.p_n, len(inst.amplitudes))
            cov_n.append(hit)
            mass_n.append(mass)
            hit, mass = _flow_covered(sc, state, inst, rng)
            cov_f.append(hit)
            mass_f.append(mass)
        se = lambda v: np.sqrt(np.mean(v) * (1 - np.mean(v)) / len(v))  # noqa: E731
        rows.append(
            f"| m = {m}, {args.n} prior instances | n: {np.mean(cov_n):.2f} ± {se(cov_n):.2f} "
            f"(sets' mean mass {np.mean(mass_n):.2f}) | flow: {np.mean(cov_f):.2f} ± "
            f"{se(cov_f):.2f} (sets' mean mass {np.mean(mass_f):.2f}) |"
        )
    return rows


def calibration_learned(sc, ex, args):
    """`cnwf@smc` against `exact@smc` on the same prior instances and sensor sets (sensors
    uniform on the domain; `--checkpoint`, default the shipped CNWF): the coverage of the 90 %
    credible set of the count (highest-probability set; a discrete set holds more than 90 %,
    so its mean mass is printed beside it) and of the central 90 % intervals of the source's
    centre of mass (x and y), from 400 draws each. `exact@smc` is the calibrated reference; a
    learned map whose discrepancy `tau` is right covers as often."""
    from infotaxis_bench.metrics import cost_matrix, w2_squared
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.posteriors import get_posterior

    cnwf = load_surrogate(
        "cnwf", sc, **({"checkpoint": args.checkpoint} if args.checkpoint else {})
    )
    runs = {
        "exact": ("exact@smc", ex, {}),
        # named, not left to the default (correlated since 2026-12-18, so `{}` was correlated)
        "white": ("cnwf@smc, white", cnwf, {"discrepancy": "white"}),
        "correlated": ("cnwf@smc, correlated", cnwf, {"discrepancy": "correlated"}),
        # the correlated discrepancy with the likelihood's temperature fitted for coverage
        "tempered": (
            "cnwf@smc, correlated, temper fit",
            cnwf,
            {"discrepancy": "correlated", "temper": "fit"},
        ),  # fmt: skip
    }
    unknown = set(args.models.split(",")) - set(runs)
    if unknown:
        raise SystemExit(f"--models: unknown {sorted(unknown)}; choose from {sorted(runs)}")
    runs = {k: runs[k] for k in args.models.split(",")}
    d = sc.domain
    C = cost_matrix(d.points)

    def centroid(f):
        w = np.atleast_2d(f) * d.weights
        return (w @ d.points) / w.sum(1, keepdims=True)

    rows = [
        "| m | model | n: 90 % set covers (sets' mean mass) | centre of mass x: 90 % interval "
        "covers | y | tau | temper | posterior-mean W2², mean |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in args.m:
        got = {k: {"n": [], "mass": [], "x": [], "y": [], "tau": [], "kappa": [], "w2": []}
               for k in runs}  # fmt: skip
        for seed in range(args.n):
            rng = np.random.default_rng([seed, m, 11])
            inst = sc.sample(rng)
            obs = _sensors(sc, inst, m, rng)
            true_c = centroid(inst.f)[0]
            for key, (_, model, opts) in runs.items():
                post = get_posterior("smc", cache=1, **opts)
                s = post.sample(model, obs, 400, 1, np.random.default_rng([seed, m]))
                hit, mass = _hpd_count(s.info["p_n"], len(inst.amplitudes))
                c = centroid(s.source)
                g = got[key]
                g["n"].append(hit)
                g["mass"].append(mass)
                for j, ax in enumerate("xy"):
                    lo, hi = np.quantile(c[:, j], [0.05, 0.95])
                    g[ax].append(lo <= true_c[j] <= hi)
                g["tau"].append(s.info.get("tau", 0.0))
                g["kappa"].append(s.info.get("temper", 1.0))
                mean = s.info["posterior"].mean_source()
                g["w2"].append(w2_squared(mean, inst.f, d.points, d.weights, C, 1e-6))
            print(f"<!-- m {m} seed {seed} -->", flush=True)
        se = lambda v: np.sqrt(np.mean(v) * (1 - np.mean(v)) / len(v))  # noqa: E731
        for key, (label, _, _) in runs.items():
            g = got[key]
            rows.append(
                f"| {m} | {label} | {np.mean(g['n']):.2f} ± {se(g['n']):.2f} "
                f"({np.mean(g['mass']):.2f}) | {np.mean(g['x']):.2f} ± {se(g['x']):.2f} | "
                f"{np.mean(g['y']):.2f} ± {se(g['y']):.2f} | {np.mean(g['tau']):.4f} | "
                f"{np.mean(g['kappa']):.3g} | {np.mean(g['w2']):.4f} |"
            )
    return rows


def sbc(sc, ex, args):
    from infotaxis_bench.posteriors import get_posterior

    post = get_posterior("smc", cache=1)
    L = 19
    ranks = {"n": [], "flow": [], "x": []}
    ref = np.array([0.3, 0.2]) if sc.flow_param == "theta" else sc.domain.points.mean(0)
    rng = np.random.default_rng(2027)
    m = args.m[0]
    for _ in range(args.n):
        inst = sc.sample(rng)
        obs = _sensors(sc, inst, m, rng)
        s = post.sample(ex, obs, 1, 1, rng)
        n_draws, flow, c, b = s.info["posterior"].draw(L, rng)

        def rank(true, draws):
            return np.sum(draws < true) + rng.integers(0, np.sum(draws == true) + 1)

        ranks["n"].append(rank(len(inst.amplitudes), n_draws))
        if sc.flow_param == "theta":
            ranks["flow"].append(
                rank(np.pi, np.mod(flow - inst.flow.params["theta"] + np.pi, 2 * np.pi))
            )
        else:
            ranks["flow"].append(rank(_flow_value(sc, inst), flow))
        near = lambda cs: cs[np.argmin(np.sum((cs - ref) ** 2, 1))][0]  # noqa: E731
        xs = np.array([near(c[k][b[k] > 0]) for k in range(L)])
        ranks["x"].append(rank(near(inst.source_xy), xs))
    cells = []
    for key, r in ranks.items():
        counts = np.bincount(np.asarray(r) // 4, minlength=5)[:5]  # 20 ranks in 5 bins
        cells.append(f"{key}: p = {stats.chisquare(counts).pvalue:.2f} (bins {counts.tolist()})")
    return [f"| SBC, {args.n} replications, m = {m}, L = {L} | " + "; ".join(cells) + " |"]


def kernels(sc, ex, args):
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.sensing import Observations

    paths = ("numpy", "numba")
    posts = {k: get_posterior("smc", kernels=k) for k in paths}
    engs = {k: p.engine(sc) for k, p in posts.items()}
    ref = engs["numpy"].responses
    engs["numba"].responses._factors = ref._factors  # one set of LU factors
    for j in range(ref.n_flows):
        ref.factor(j)
    # compile (or load the cached kernels) outside the timings
    rng = np.random.default_rng(99)
    warm = _sensors(sc, sc.sample(rng), 5, rng)
    t = time.perf_counter()
    get_posterior("smc", kernels="numba", n_particles=16).sample(ex, warm, 1, 1, rng)
    first = time.perf_counter() - t
    times = {k: {"table": [], "scratch": [], "inc": []} for k in paths}
    ratios = {q: [] for q in ("table", "scratch", "sweeps", "inc")}
    for seed in range(args.n):
        rng = np.random.default_rng(seed)
        inst = sc.sample(rng)
        obs = _sensors(sc, inst, 105, rng)
        head = Observations(obs.x[:100], obs.d[:100], obs.sigma)
        got = {}
        for k in paths if seed % 2 == 0 else paths[::-1]:
            post, rm = posts[k], engs[k].responses
            post._kept.clear()
            t = time.perf_counter()
            rm.table(head.x)
            tt = time.perf_counter() - t
            t = time.perf_counter()
            post.sample(ex, head, 1, 1, np.random.default_rng(seed))
            ts = time.perf_counter() - t
            t = time.perf_counter()
            post.sample(ex, obs, 1, 1, np.random.default_rng(seed + 1))
            ti = time.perf_counter() - t
            got[k] = (tt, ts, ts - tt, ti)
            for q, v in zip(("table", "scratch", "inc"), (tt, ts, ti), strict=True):
                times[k][q].append(v)
        for i, q in enumerate(ratios):
            ratios[q].append(got["numpy"][i] / got["numba"][i])
        print(
            f"<!-- seed {seed}: numpy {np.round(got['numpy'], 2).tolist()} s, numba "
            f"{np.round(got['numba'], 2).tolist()} s (table, scratch, sweeps, +5) -->",
            flush=True,
        )
    label = {
        "table": "response table, 100 readings",
        "scratch": "posterior from scratch, 100 readings (table included)",
        "sweeps": "its tempering and moves alone (scratch minus table)",
        "inc": "update +5 readings on 100",
    }
    rows = [
        f"| quantity ({args.n} instances, default settings) | reference / compiled: median "
        "[min, max] | median times reference, compiled |",
        "|---|---|---|",
    ]
    for q, r in ratios.items():
        if q == "sweeps":
            a, b = (np.subtract(times[k]["scratch"], times[k]["table"]) for k in paths)
        else:
            a, b = times["numpy"][q], times["numba"][q]
        rows.append(
            f"| {label[q]} | {np.median(r):.2f}x [{np.min(r):.2f}, {np.max(r):.2f}] | "
            f"{np.median(a):.2f} s, {np.median(b):.2f} s |"
        )
    rows.append(
        f"| first compiled call of the process (cache load, tiny posterior) | {first:.2f} s | |"
    )
    return rows


def _copy_kept(src, dst) -> None:
    """`dst`'s kept histories := copies of `src`'s, each with a table buffer of its own (so
    neither setting's update finds the other's columns in its buffer)."""
    import copy

    from infotaxis_bench.posteriors.smc import _Kept

    dst._kept.clear()
    for key, k in src._kept.items():
        cols = copy.copy(k.columns)
        cols.buf, cols.x, cols.done = cols.buf.copy(), cols.x.copy(), cols.done.copy()
        cols.in_buf = cols.in_buf.copy()  # the prefix is never written: shared
        dst._kept[key] = _Kept(k.obs, cols, k.state)


def _loop_start(post, ex, obs, seed):
    """A snapshot of `post`'s kept histories after one posterior of the first 20 readings
    (the start that `_loop` replays from)."""
    import copy

    from infotaxis_bench.sensing import Observations

    post._kept.clear()
    post.sample(ex, Observations(obs.x[:20], obs.d[:20], obs.sigma), 1, 1,
                np.random.default_rng(seed))  # fmt: skip
    return type("H", (), {"_kept": copy.copy(post._kept)})()


def _loop(post, ex, obs, seed, start):
    """A closed loop's 16 updates of +5 readings from 20 to 100, from `start`'s histories:
    the mean update time and the last call's samples."""
    from infotaxis_bench.sensing import Observations

    _copy_kept(start, post)
    t_all = 0.0
    for m in range(25, 101, 5):
        o = Observations(obs.x[:m], obs.d[:m], obs.sigma)
        t = time.perf_counter()
        s = post.sample(ex, o, 1, 1, np.random.default_rng([seed, m]))
        t_all += time.perf_counter() - t
    return t_all / 16, s


#: the settings `--part updates` compares (`--updates` picks some; the first is the base)
UPDATES = {
    "all": ("all swept, all columns", {"freeze": 0.0, "on_demand": False}),
    "frozen": ("frozen counts", {"on_demand": False}),
    "default": ("frozen counts, columns on demand (default)", {}),
    "ess0.5": ("ESS target 0.5", {"ess": 0.5}),
    "ess0.3": ("ESS target 0.3", {"ess": 0.3}),
    "reweight": ("weighted last stage (reweight_ess 0.5)", {"reweight_ess": 0.5}),
    "reweight0.8": ("weighted last stage (reweight_ess 0.8)", {"reweight_ess": 0.8}),
    "freeze1e-4": ("counts under 1e-4 frozen", {"freeze": 1e-4}),
    "freeze1e-3": ("counts under 1e-3 frozen", {"freeze": 1e-3}),
}


def _paired_diff(a, b) -> str:
    """Mean of the paired differences `a - b` with its standard error (`±`)."""
    diff = np.asarray(a, float) - np.asarray(b, float)
    if len(diff) < 2:
        return f"{diff.mean():+.3f}"
    return f"{diff.mean():+.3f} ± {diff.std(ddof=1) / np.sqrt(len(diff)):.3f}"


def updates(sc, ex, args):
    """A closed loop's updates, side by side in one process: every count swept and every
    flow's columns computed (`freeze=0, on_demand=False`, the sampler before these options),
    the negligible counts frozen (`freeze`, 1e-8), and the defaults (frozen counts and
    columns on demand). From one posterior of the first `--start` readings (20), updates of +5
    readings to 100, the settings' turns rotating per instance; the updates' time, the frozen
    counts, the restarts, and at 100 readings the posterior-mean W2² (paired ratio to the
    first setting) and p(true n)."""
    import copy

    from infotaxis_bench.metrics import cost_matrix, w2_squared
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.sensing import Observations
    from infotaxis_bench.stats import ratio_interval

    d = sc.domain
    C = cost_matrix(d.points)
    picked = args.updates.split(",") if args.updates else list(UPDATES)[:3]
    unknown = [k for k in picked if k not in UPDATES]
    if unknown:
        raise SystemExit(f"--updates {','.join(unknown)}: expected some of {', '.join(UPDATES)}")
    configs = {UPDATES[k][0]: UPDATES[k][1] for k in picked}
    names = list(configs)
    posts = {k: get_posterior("smc", **c) for k, c in configs.items()}
    engs = {k: p.engine(sc) for k, p in posts.items()}
    for k in names[1:]:  # one set of LU factors
        engs[k].responses._factors = engs[names[0]].responses._factors
    times = {k: [] for k in names}
    per_update = {k: [] for k in names}
    frozen, restarts = {k: [] for k in names}, {k: 0 for k in names}
    w2, pn = {k: [] for k in names}, {k: [] for k in names}
    plus5, cov_n, cov_f = {k: [] for k in names}, {k: [] for k in names}, {k: [] for k in names}
    m0 = args.start
    if not 0 < m0 < 100 or m0 % 5:
        raise SystemExit(f"--start {m0}: expected a multiple of 5 in 5..95")
    n_up = (100 - m0) // 5
    for seed in range(args.first, args.first + args.n):
        rng = np.random.default_rng([seed, 105])
        inst = sc.sample(rng)
        obs105 = _sensors(sc, inst, 105, rng)
        obs = Observations(obs105.x[:100], obs105.d[:100], obs105.sigma)
        first = posts[names[0]]
        first._kept.clear()
        first.sample(ex, Observations(obs.x[:m0], obs.d[:m0], obs.sigma), 1, 1,
                     np.random.default_rng(seed))  # fmt: skip
        start = type("H", (), {"_kept": copy.copy(first._kept)})()
        turn = seed % len(names)
        for k in names[turn:] + names[:turn]:
            post = posts[k]
            _copy_kept(start, post)
            t_all, fr = 0.0, 0
            for m in range(m0 + 5, 101, 5):
                o = Observations(obs.x[:m], obs.d[:m], obs.sigma)
                t = time.perf_counter()
                s = post.sample(ex, o, 1, 1, np.random.default_rng([seed, m]))
                dt = time.perf_counter() - t
                t_all += dt
                per_update[k].append(dt)
                fr += int(s.info["frozen"].sum())
            times[k].append(t_all)
            frozen[k].append(fr / n_up)
            restarts[k] += s.info["restarts"]
            w2[k].append(w2_squared(s.info["posterior"].mean_source(), inst.f, d.points,
                                    d.weights, C, 1e-6))  # fmt: skip
            pn[k].append(float(s.info["p_n"][len(inst.source_xy) - 1]))
            # the 90 % sets of the count and the flow at 100 readings
            state = s.info["posterior"]
            cov_n[k].append(_hpd_count(state.p_n, len(inst.amplitudes))[0])
            cov_f[k].append(_flow_covered(sc, state, inst, np.random.default_rng([seed, 9]))[0])
            # and one more update, +5 on 100 readings
            t = time.perf_counter()
            post.sample(ex, obs105, 1, 1, np.random.default_rng([seed, 105]))
            plus5[k].append(time.perf_counter() - t)
        print(f"<!-- seed {seed}: {len(inst.source_xy)} sources; updates "
              + ", ".join(f"{times[k][-1]:.2f} s" for k in names)
              + "; p(true n) " + ", ".join(f"{pn[k][-1]:.3f}" for k in names)
              + "; flow covered " + ", ".join(f"{cov_f[k][-1]:g}" for k in names) + " -->",
              flush=True)  # fmt: skip
    base = names[0]
    rows = [
        f"| setting ({args.n} instances, {n_up} updates of +5 from {m0} to 100 readings) | "
        f"median update | the {n_up} updates per instance, median | speed-up, median [min, max] | frozen "
        "counts per update | restarts | posterior-mean W2² at 100 | W2² ratio (paired) | mean "
        "p(true n) | 90 % sets at 100 cover: n, flow | flow coverage − the first's (paired) "
        "| +5 on 100, median | +5 on 100, speed-up median [min, max] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    se = lambda v: np.sqrt(np.mean(v) * (1 - np.mean(v)) / len(v))  # noqa: E731
    for k in names:
        r = np.array(times[base]) / np.array(times[k])
        r5 = np.array(plus5[base]) / np.array(plus5[k])
        wr, lo, hi = ratio_interval(np.array(w2[k]), np.array(w2[base]))
        rows.append(
            f"| {k} | {np.median(per_update[k]):.3f} s | {np.median(times[k]):.2f} s | "
            f"{np.median(r):.2f}x [{r.min():.2f}, {r.max():.2f}] | {np.mean(frozen[k]):.2f} | "
            f"{restarts[k]} | {np.mean(w2[k]):.4f} | {wr:.2f} [{lo:.2f}, {hi:.2f}] | "
            f"{np.mean(pn[k]):.3f} | {np.mean(cov_n[k]):.2f} ± {se(cov_n[k]):.2f}, "
            f"{np.mean(cov_f[k]):.2f} ± {se(cov_f[k]):.2f} | {_paired_diff(cov_f[k], cov_f[base])} "
            f"| {np.median(plus5[k]):.3f} s | "
            f"{np.median(r5):.2f}x [{r5.min():.2f}, {r5.max():.2f}] |"
        )
    return rows


def sweeps(sc, ex, args):
    """The compiled sweeps (`models.sweeps`: each sweep's centre and amplitude moves in one
    call, the angle proposal compiled) against the same kernels driven from numpy
    (`SMCEngine._fuse = False`, the sampler before 2026-12-18), side by side in one process on
    the same readings and seeds, the order alternating per instance: the posterior from
    scratch on 100 readings, a closed loop's 16 updates of +5 from 20 to 100, and the
    posterior-mean source of the final state (compiled against numpy's nodal bumps). Both
    paths draw the same random numbers, so their posteriors agree draw for draw up to
    rounding: the table gives the share of instances with equal p(n) to 1e-9."""

    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.posteriors.smc_engine import SMCEngine

    names = {True: "compiled sweeps", False: "numpy-driven sweeps"}
    post = get_posterior("smc")
    eng = post.engine(sc)
    scratch, loop = {k: [] for k in names}, {k: [] for k in names}
    same, mean_t = [], {"compiled": [], "numpy": []}
    for seed in range(args.n):
        rng = np.random.default_rng([seed, 105])
        inst = sc.sample(rng)
        obs = _sensors(sc, inst, 100, rng)
        pn = {}
        for fuse in (True, False) if seed % 2 else (False, True):
            SMCEngine._fuse = fuse
            post._kept.clear()
            eng.responses.table(obs.x)  # the LU factors and bumps, outside the timing
            t = time.perf_counter()
            s = post.sample(ex, obs, 1, 1, np.random.default_rng(seed))
            scratch[fuse].append(time.perf_counter() - t)
            pn[fuse] = s.info["p_n"]
        same.append(bool(np.allclose(pn[True], pn[False], atol=1e-9)))
        start = _loop_start(post, ex, obs, seed)
        for fuse in (True, False) if seed % 2 else (False, True):
            SMCEngine._fuse = fuse
            dt, s = _loop(post, ex, obs, seed, start)
            loop[fuse].append(dt)
        state = s.info["posterior"]
        for kind in ("compiled", "numpy"):
            eng.fast = kind == "compiled"
            state.__dict__.pop("_mean", None)
            t = time.perf_counter()
            state.mean_source()
            mean_t[kind].append(time.perf_counter() - t)
        eng.fast = True
        print(
            f"<!-- seed {seed}: scratch {scratch[True][-1]:.2f} / {scratch[False][-1]:.2f} s,"
            f" update {loop[True][-1]:.3f} / {loop[False][-1]:.3f} s -->",
            flush=True,
        )
    SMCEngine._fuse = True

    def ratio(a, b):
        r = np.array(a) / np.array(b)
        return f"{np.median(r):.2f}x [{r.min():.2f}, {r.max():.2f}]"

    return [
        f"| {args.n} instances, median | compiled sweeps | numpy-driven | numpy-driven / "
        "compiled, median [min, max] |",
        "|---|---|---|---|",
        f"| posterior from scratch, 100 readings | {np.median(scratch[True]):.2f} s | "
        f"{np.median(scratch[False]):.2f} s | {ratio(scratch[False], scratch[True])} |",
        f"| closed-loop update, +5 (20 to 100), mean of 16 | {np.median(loop[True]):.3f} s | "
        f"{np.median(loop[False]):.3f} s | {ratio(loop[False], loop[True])} |",
        f"| posterior-mean source (the final state) | {1e3 * np.median(mean_t['compiled']):.0f}"
        f" ms | {1e3 * np.median(mean_t['numpy']):.0f} ms | "
        f"{ratio(mean_t['numpy'], mean_t['compiled'])} |",
        f"| from scratch: p(n) equal to 1e-9 | {sum(same)} of {args.n} instances | | |",
    ]


def columns(sc, ex, args):
    """The compact table of a closed loop (`smc._Columns.compact`: a grown buffer carries only
    the flows its base's update read, the others' first columns in the prefix) against a
    buffer that carries every flow (`compact = False`, the sampler before 2026-12-18), side
    by side in one process: from one posterior of the first 20 readings, 16 updates of +5 to
    100, the order alternating per instance. The mean update time, the table bytes the final
    history holds, and whether p(n) agrees (the bound decides the same proposals, so the
    posteriors agree draw for draw)."""

    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.posteriors.smc import _Columns

    names = {True: "compact (prefix)", False: "every flow carried"}
    post = get_posterior("smc")
    eng = post.engine(sc)
    loop, held, same = {k: [] for k in names}, {k: [] for k in names}, []
    for seed in range(args.n):
        rng = np.random.default_rng([seed, 105])
        inst = sc.sample(rng)
        obs = _sensors(sc, inst, 100, rng)
        eng.responses.table(obs.x)  # the LU factors and bumps, outside the timing
        start = _loop_start(post, ex, obs, seed)
        pn = {}
        for compact in (True, False) if seed % 2 else (False, True):
            _Columns.compact = compact
            dt, s = _loop(post, ex, obs, seed, start)
            loop[compact].append(dt)
            held[compact].append(post._kept[next(reversed(post._kept))].columns.nbytes())
            pn[compact] = s.info["p_n"]
        same.append(bool(np.allclose(pn[True], pn[False], atol=1e-9)))
        print(f"<!-- seed {seed}: update {loop[True][-1]:.3f} / {loop[False][-1]:.3f} s, "
              f"table {held[True][-1] / 2**20:.0f} / {held[False][-1] / 2**20:.0f} MiB -->",
              flush=True)  # fmt: skip
    _Columns.compact = True

    def ratio(a, b):
        r = np.array(a) / np.array(b)
        return f"{np.median(r):.2f}x [{r.min():.2f}, {r.max():.2f}]"

    mib = {k: np.array(v) / 2**20 for k, v in held.items()}
    return [
        f"| {args.n} instances, median | compact (prefix) | every flow carried | every flow / "
        "compact, median [min, max] |",
        "|---|---|---|---|",
        f"| closed-loop update, +5 (20 to 100), mean of 16 | {np.median(loop[True]):.3f} s | "
        f"{np.median(loop[False]):.3f} s | {ratio(loop[False], loop[True])} |",
        f"| table held at 100 readings | {np.median(mib[True]):.0f} MiB | "
        f"{np.median(mib[False]):.0f} MiB | {ratio(mib[False], mib[True])} |",
        f"| p(n) equal to 1e-9 at 100 readings | {sum(same)} of {args.n} instances | | |",
    ]


_PROBE = """
import time
t0 = time.perf_counter()
import numpy as np
from infotaxis_bench.models import load_surrogate
from infotaxis_bench.posteriors import get_posterior
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations
sc = get_scenario("circle", h=0.2, width=0.3)
ex = load_surrogate("exact", sc, n_angles=4)
x = np.array([[0.1, 0.2], [-0.3, 0.1], [0.2, -0.4]])
obs = Observations(x, np.array([0.1, 0.2, 0.1]), sc.sigma)
t1 = time.perf_counter()
get_posterior("smc", kernels=KIND, n_particles=16, n_angles=8).sample(ex, obs, 1, 1,
    np.random.default_rng(0))
print(time.perf_counter() - t1)
"""


def compile_cost(sc, ex, args):
    import subprocess
    import sys
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for key, kind in (("numpy", "numpy"), ("cold", "numba"), ("warm", "numba")):
            code = _PROBE.replace("KIND", repr(kind))
            run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True)
            out[key] = float(run.stdout.decode().split()[-1])
    return [
        f"| first posterior of a process, tiny mesh: numpy {out['numpy']:.2f} s; compiled with an "
        f"empty cache {out['cold']:.2f} s; with the cache filled {out['warm']:.2f} s | "
        f"compile {out['cold'] - out['warm']:.1f} s once per machine; cache load "
        f"{out['warm'] - out['numpy']:.1f} s per process |"
    ]


def table_parts(sc, ex, args):
    import scipy.sparse as sp

    from infotaxis_bench.models import responses, table_kernels
    from infotaxis_bench.models.responses import ResponseMap

    compiled_spread = table_kernels.csr_dense

    def scipy_spread(indptr, indices, data, Y):  # the compiled solves with scipy's spreading
        return sp.csr_matrix((data, indices, indptr), shape=(len(indptr) - 1, len(Y))) @ Y

    variants = {  # name: (product, solves, flush, spreading when the solves are compiled)
        "dense, SuperLU, subnormals kept": ("dense", "superlu", 0.0, None),
        "dense, SuperLU, flushed": ("dense", "superlu", responses._FLUSH, None),
        "separable, SuperLU, subnormals kept": ("separable", "superlu", 0.0, None),
        "separable, SuperLU, flushed": ("separable", "superlu", responses._FLUSH, None),
        "separable, compiled solves, scipy spreading, flushed": (
            "separable", "compiled", responses._FLUSH, scipy_spread
        ),
        "separable, compiled solves and spreading, flushed (default)": (
            "separable", "compiled", responses._FLUSH, compiled_spread
        ),
    }  # fmt: skip
    flush0 = responses._FLUSH
    maps = {}
    for name, (product, solves, flush, spread) in variants.items():
        responses._FLUSH = flush  # the factors are built, and cached, under this setting
        rm = ResponseMap(sc, product=product, solves=solves)
        if maps:
            rm._factors = next(iter(maps.values()))[0]._factors  # one set of LU factors
        _ = rm._unit_bumps if product == "dense" else rm._separable
        maps[name] = (rm, flush, spread)
    ref = next(iter(maps.values()))[0]
    for j in range(ref.n_flows):
        ref.factor(j)
    compiled = maps["separable, compiled solves and spreading, flushed (default)"][0]
    compiled.table(sc.domain.points[:2])  # compile (or load) the kernels
    times = {k: [] for k in maps}
    for seed in range(args.n):
        rng = np.random.default_rng(seed)
        x = _sensors(sc, sc.sample(rng), 100, rng).x
        order = list(maps) if seed % 2 == 0 else list(maps)[::-1]
        for k in order:
            rm, flush, spread = maps[k]
            responses._FLUSH = flush
            table_kernels.csr_dense = spread or compiled_spread
            t = time.perf_counter()
            rm.table(x)
            times[k].append(time.perf_counter() - t)
    responses._FLUSH, table_kernels.csr_dense = flush0, compiled_spread
    base = np.array(times[list(maps)[0]])
    rows = [
        f"| response table, 100 readings, {ref.n_flows} flows ({args.n} instances) | median s "
        "| first row / this row, median [min, max] |",
        "|---|---|---|",
    ]
    for k, v in times.items():
        r = base / np.array(v)
        rows.append(
            f"| {k} | {np.median(v):.2f} | {np.median(r):.2f}x [{r.min():.2f}, {r.max():.2f}] |"
        )
    return rows


#: the settings `--part moves` compares (`--moves` picks some, e.g. one per process): the
#: default sampler (`fixed`), birth/death jumps, and cheaper or re-spent schedules (a lower
#: tempering ESS target: fewer stages; fewer sweeps per stage; fewer sweeps with the time
#: spent on twice the particles)
MOVES = {
    "fixed": {},
    "jumps": {"jumps": True},
    "ess0.3": {"ess": 0.3},
    "moves2": {"n_moves": 2},
    "moves2-N1024": {"n_moves": 2, "n_particles": 1024},
    "N2048": {"n_particles": 2048},
}


def moves(sc, ex, args):
    """Birth/death jumps between source counts (`jumps=True`) against the fixed-count
    populations, on the same instances and sensor sets (`--part particles`' seeds): the mean
    p(true n) and the posterior-mean W2² with its paired ratio. Each instance's result is
    appended to `--save` (JSON lines) as it finishes, so the settings can run in separate
    processes (`--moves fixed` and `--moves jumps`) and be merged with `--moves report`
    (`report:fixed,ess0.3` for some settings: the paired rows are the instances all of them
    scored). The seconds are a posterior's wall time from scratch, its response table
    included."""
    import json

    from infotaxis_bench.metrics import cost_matrix, w2_squared
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.stats import ratio_interval

    d = sc.domain
    C = cost_matrix(d.points)
    report = args.moves.startswith("report")
    spec = args.moves.removeprefix("report").lstrip(":")
    names = list(MOVES) if spec in ("all", "") else spec.split(",")
    m = args.m[-1]
    if not report:
        for seed in range(args.first, args.first + args.n):
            rng = np.random.default_rng([seed, m])
            inst = sc.sample(rng)
            obs = _sensors(sc, inst, m, rng)
            for k in names:
                t = time.perf_counter()
                post = get_posterior("smc", **MOVES[k])
                s = post.sample(ex, obs, 1, 1, np.random.default_rng(seed))
                mean = s.info["posterior"].mean_source()
                row = {
                    "setting": k,
                    "seed": seed,
                    "m": m,
                    "n": len(inst.source_xy),
                    "p_true": float(s.info["p_n"][len(inst.source_xy) - 1]),
                    "p_n": s.info["p_n"].tolist(),
                    "w2": float(w2_squared(mean, inst.f, d.points, d.weights, C, 1e-6)),
                    "seconds": time.perf_counter() - t,
                }
                if args.save:
                    with open(args.save, "a") as f:
                        f.write(json.dumps(row) + "\n")
    rows_in = []
    for path in (args.save or "").split(","):
        if path and os.path.exists(path):
            with open(path) as f:
                rows_in += [json.loads(line) for line in f if line.strip()]
    by = {}
    for r in rows_in:
        if r["m"] == m and r["setting"] in names:
            by.setdefault(r["setting"], {})[r["seed"]] = r
    if "fixed" not in by:
        return ["| (no fixed-count results to compare with) |"]
    out = [
        "| setting | instances | mean p(true n) | its own prediction, mean Σ p(n)² "
        "| posterior-mean W2² | ratio to fixed (paired) | median s per posterior |",
        "|---|---|---|---|---|---|---|",
    ]
    seeds = sorted(set.intersection(*(set(v) for v in by.values())))  # every setting's
    if not seeds:
        return ["| (no instance scored by every setting yet) |"]
    for k, got in by.items():
        w = np.array([got[i]["w2"] for i in seeds])
        w0 = np.array([by["fixed"][i]["w2"] for i in seeds])
        p = np.array([got[i]["p_true"] for i in seeds])
        p0 = np.array([by["fixed"][i]["p_true"] for i in seeds])
        r, lo, hi = ratio_interval(w, w0)
        dp = p - p0
        half = 1.96 * dp.std(ddof=1) / np.sqrt(len(dp)) if len(dp) > 1 else np.nan
        sec = np.median([got[i]["seconds"] for i in seeds])
        # a calibrated count posterior averages p(true n) = E[sum_n p(n | D)^2] over prior
        # instances: the mean p(true n) a correct sampler can reach on this prior and m
        own = np.array([np.sum(np.square(got[i]["p_n"])) for i in seeds])
        gap = p - own
        gap_half = 1.96 * gap.std(ddof=1) / np.sqrt(len(gap)) if len(gap) > 1 else np.nan
        out.append(
            f"| {k} | {len(seeds)} (m = {m}) | {p.mean():.3f} (paired difference "
            f"{dp.mean():+.3f} ± {half:.3f}) | {own.mean():.3f} (p(true n) − it: "
            f"{gap.mean():+.3f} ± {gap_half:.3f}) | {w.mean():.4f} | {r:.2f} [{lo:.2f}, {hi:.2f}] "
            f"| {sec:.2f} |"
        )
    return out


def versus(sc, ex, args):
    """`exact@smc` and `cnwf@smc` (the same sampler through the shipped CNWF's learned map)
    against the shipped CNWF's 64-draw MC-dropout posterior, side by side in one process on the
    same readings (the speed targets are stated as ratios to it, so they hold on a loaded
    machine): a closed loop's chain of updates (from a posterior of the first 20 readings, +5
    readings to 100, the sampler's kept history) and the posterior from scratch on the 100
    readings; the three take turns first per instance. Median seconds and the per-instance
    median ratio to the MC-dropout posterior with its range."""

    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.sensing import Observations

    cnwf = load_surrogate("cnwf", sc)
    mcd = get_posterior("mc_dropout")
    smcs = {"exact": (get_posterior("smc"), ex), "learned": (get_posterior("smc"), cnwf)}
    warm = _sensors(sc, sc.sample(np.random.default_rng(10**6)), 25, np.random.default_rng(1))
    for post, sur in smcs.values():
        post.sample(sur, warm, 1, 1, np.random.default_rng(0))  # kernels, factors, lattice
    mcd.sample(cnwf, warm, 64, 1, np.random.default_rng(0))
    names = ["exact", "learned", "cnwf"]
    t_up = {k: [] for k in names}
    t_scratch = {k: [] for k in names}
    ratio_up = {k: [] for k in names[:2]}
    ratio_scratch = {k: [] for k in names[:2]}
    for seed in range(args.n):
        rng = np.random.default_rng([seed, 205])
        inst = sc.sample(rng)
        obs = _sensors(sc, inst, 100, rng)
        sub = [Observations(obs.x[:m], obs.d[:m], obs.sigma) for m in range(20, 101, 5)]
        up = {k: [] for k in names}
        sc_ = {}
        turn = seed % len(names)
        for who in names[turn:] + names[:turn]:
            if who in smcs:
                post, sur = smcs[who]
                post._kept.clear()
                post.sample(sur, sub[0], 1, 1, np.random.default_rng(seed))
                for j, o in enumerate(sub[1:]):
                    t = time.perf_counter()
                    post.sample(sur, o, 1, 1, np.random.default_rng([seed, j]))
                    up[who].append(time.perf_counter() - t)
                post._kept.clear()
                t = time.perf_counter()
                post.sample(sur, sub[-1], 1, 1, np.random.default_rng([seed, 999]))
                sc_[who] = time.perf_counter() - t
            else:
                for j, o in enumerate(sub[1:]):
                    t = time.perf_counter()
                    mcd.sample(cnwf, o, 64, 1, np.random.default_rng([seed, j]))
                    up["cnwf"].append(time.perf_counter() - t)
                # a learned posterior has no history: its time on the 100 readings, the
                # median of three calls
                reps = [up["cnwf"][-1]]
                for j in range(2):
                    t = time.perf_counter()
                    mcd.sample(cnwf, sub[-1], 64, 1, np.random.default_rng([seed, 500 + j]))
                    reps.append(time.perf_counter() - t)
                sc_["cnwf"] = float(np.median(reps))
        for k in names:
            t_up[k] += up[k]
            t_scratch[k].append(sc_[k])
        for k in names[:2]:
            ratio_up[k].append(np.median(up[k]) / np.median(up["cnwf"]))
            ratio_scratch[k].append(sc_[k] / sc_["cnwf"])
        print(f"<!-- seed {seed}: update " + " / ".join(f"{np.median(up[k]):.3f}" for k in names)
              + " s, scratch " + " / ".join(f"{sc_[k]:.2f}" for k in names) + " s -->",
              flush=True)  # fmt: skip
    rng_r = lambda r: f"{np.median(r):.2f}x [{np.min(r):.2f}, {np.max(r):.2f}]"  # noqa: E731
    rows = [
        "| step | `exact@smc` median | `cnwf@smc` median | CNWF 64-draw MC dropout median "
        "| exact / MC dropout, median [min, max] over instances | cnwf@smc / MC dropout |",
        "|---|---|---|---|---|---|",
    ]
    for label, t, ratio, fmt in (
        (f"update +5 readings (20 to 100, {16 * args.n} updates)", t_up, ratio_up, ".3f"),
        (f"from scratch, 100 readings ({args.n} instances)", t_scratch, ratio_scratch, ".2f"),
    ):
        cells = " | ".join(f"{np.median(t[k]):{fmt}} s" for k in names)
        rows.append(f"| {label} | {cells} | {rng_r(ratio['exact'])} | {rng_r(ratio['learned'])} |")
    return rows


PARTS = {
    "moves": moves,
    "speed": speed,
    "interp": interp,
    "particles": particles,
    "calibration": calibration,
    "calibration_learned": calibration_learned,
    "sbc": sbc,
    "kernels": kernels,
    "table": table_parts,
    "compile": compile_cost,
    "updates": updates,
    "versus": versus,
    "sweeps": sweeps,
    "columns": columns,
}


def _override_smc(spec: str) -> None:
    """Give every `smc` posterior the parts build the SMCConfig fields of `spec`
    (`key=value,...`, values parsed as Python literals) unless the part sets them itself."""
    import ast

    import infotaxis_bench.posteriors as posteriors

    fields = {}
    for item in spec.split(","):
        key, _, value = item.partition("=")
        fields[key.strip()] = ast.literal_eval(value.strip())
    plain = posteriors.get_posterior

    def get_posterior(name, **kw):
        return plain(name, **({**fields, **kw} if name == "smc" else kw))

    posteriors.get_posterior = get_posterior


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--part", default=",".join(PARTS))
    ap.add_argument("--n", type=int, default=10, help="instances (replications) per part and m")
    ap.add_argument("--m", default="20,100", help="sensor counts (sbc: the first)")
    ap.add_argument("--first", type=int, default=0, help="first instance (parts moves, updates)")
    ap.add_argument(
        "--moves",
        default="all",
        help=f"part moves: settings of {', '.join(MOVES)}, or all; report[:SETTINGS] merges "
        "--save's rows",
    )
    ap.add_argument(
        "--smc",
        default="",
        help="SMCConfig fields for every `smc` posterior the parts build, e.g. ess=0.3,n_moves=2 "
        "(a part's own settings win)",
    )
    ap.add_argument(
        "--updates",
        default="",
        help="part updates: a comma list of its settings (default all,frozen,default): "
        + "; ".join(f"{k} ({v[0]})" for k, v in UPDATES.items()),
    )
    ap.add_argument(
        "--start",
        type=int,
        default=20,
        help="part updates: the readings of the first posterior (then +5 to 100)",
    )
    ap.add_argument("--save", default="", help="part moves: JSON-lines files (comma list)")
    ap.add_argument("--checkpoint", default="", help="part calibration_learned: a CNWF checkpoint")
    ap.add_argument(
        "--models",
        default="exact,white,correlated",
        help="part calibration_learned: exact (exact@smc), white and correlated (cnwf@smc with "
        "that discrepancy model), tempered (correlated, temper='fit')",
    )
    args = ap.parse_args()
    args.m = [int(v) for v in args.m.split(",")]
    if args.smc:
        _override_smc(args.smc)
    import torch

    torch.set_num_threads(1)
    sc, ex, _ = _setup(args.scenario)
    print(
        f"# bench_smc {args.scenario}: {platform.node()} ({platform.machine()}), "
        f"{time.strftime('%Y-%m-%d')}, `python benchmarks/bench_smc.py --scenario {args.scenario} "
        f"--part {args.part} --n {args.n} --m {','.join(map(str, args.m))}"
        + (f" --smc {args.smc}" if args.smc else "")
        + "`"
    )
    for part in args.part.split(","):
        t = time.perf_counter()
        for row in PARTS[part](sc, ex, args):
            print(row, flush=True)
        print(f"<!-- {part}: {time.perf_counter() - t:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
