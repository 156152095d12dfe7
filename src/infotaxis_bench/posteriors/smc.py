"""`smc`: the exact posterior of the exact-physics surrogate by tempered sequential Monte Carlo.

The target is the scenario's own generative model (`models/generative.py`): unknown flow,
unknown count `n` in 1..5, continuous centres uniform on the admissible set, uniform
amplitudes, the exact FEM forward map (`models/responses.py`) and Gaussian noise. Nothing is
approximated but the tabulation of the forward map (cubic in the centre, linear in the flow
angle; its error is measured in `reports/benchmarks.md`).

Sampler (Del Moral, Doucet & Jasra 2006), one population of `n_particles` per count n,
combined by their evidence estimates (`p(n | D) ∝ Z_n`, the prior on n uniform):

* likelihood tempering `pi_phi ∝ p(theta) p(D_old | theta) p(D_new | theta)^phi`, each next
  `phi` found by bisection so that the ESS of the incremental weights is `ess * N`, ending at
  exactly `phi = 1`; `log Z += log mean_j w_j` at every stage;
* systematic resampling, then `n_moves` sweeps of Metropolis-Hastings kernels invariant for
  `pi_phi`: per-source centre moves from a mixture (`P_WALK` a Gaussian random walk,
  `P_KDE` a kernel density on all particles' centres fixed for the stage, the rest the
  uniform prior on A; the Hastings ratio uses the whole mixture density), a joint amplitude
  random walk, and a flow move (circle: random walk, wrapped kernel density or uniform angle;
  hallway: flip one outlet, or the particles' smoothed empirical law of outlet sets). The
  walks' steps adapt after each sweep towards an acceptance rate of `TARGET_ACCEPT`, from
  the population's acceptance of the walk proposals (population-level adaptation);
* sequential use: new readings are assimilated by tempering from the current population on
  the new readings only (a bridge from `p(theta | D_old)` to `p(theta | D_old, D_new)`), so a
  closed-loop trial never restarts from the prior. If a bridge needs more than
  `max_bridge_stages` stages (the population no longer covers the new posterior) it restarts
  from the prior with all readings; `info["restarts"]` counts those.

The populations of a call are kept (at most `cache` histories, least recently used first out)
keyed by the readings; a later call continues from the kept history with the most readings
that are all among its own, in any order (a gossip robot that hears older readings too).
Which history a call continues from depends only on the readings, so serial, process and dask
runs give the same draws for a seed.

Draws: `S` particles drawn by `p(n | D)` then uniformly within the population; each is exact,
so `T = 1` and BALD's second term is the noise entropy. `info`: `p_n (5,)`, `log_evidence
(5,)` (per n; the total is `log mean_n Z_n`), `flow_probs (F,)` (posterior mass at each
tabulated flow), `ess (5,)` and `accept (5, 3)` of the last stage, `stages`, `restarts`, and
`posterior` (an `SMCState` with `mean_source()`).

Size: the sampler's parts (configuration, populations, tempering, MH kernels, kept histories) share private state; the forward map and the generative model are in `models/`.
"""

from __future__ import annotations

import copy
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np
from scipy.special import logsumexp

from ..errors import UserInputError
from ..sensing import Observations
from .base import POSTERIORS, Posterior, PosteriorSamples, _systematic, check_request

TARGET_ACCEPT = 0.3
#: implementations of the sweeps: compiled (the default) and the numpy reference
KERNELS = ("numba", "numpy")
_MOVES = ("centre", "amplitude", "flow")


@dataclass(frozen=True)
class SMCConfig:
    """`n_particles` per source count; `ess` the tempering target (fraction of N); `n_moves`
    MCMC sweeps per stage; `max_bridge_stages` before an update restarts from the prior;
    `spacing` / `n_angles` of the response tables; `cache` kept histories. `counts` restricts
    the source counts (a uniform prior over them; default the scenario's `min_sources`, 1
    unless it narrows it, to `max_sources`) and `flow` fixes a known flow (the circle's
    angle, or the index of the hallway's outlet set in `flow_hypotheses()`): the prior
    becomes conditional on it. `kernels`: `"numba"` runs the sweeps' gathers, likelihoods
    and kernel densities in the compiled kernels of `models/kernels.py` and builds the response
    tables by the separable lattice product; `"numpy"` is the reference path they are tested
    against (numpy sweeps, the dense product: the sampler as it was before the kernels).
    `jumps`: one joint population over the counts instead of one population per count: a
    common tempering schedule, resampling across counts (particles go to the counts the
    readings favour) and birth/death moves between neighbouring counts (`_jump`);
    `p(n | D)` is then the share of particles of each count."""

    n_particles: int = 512
    ess: float = 0.5
    n_moves: int = 4
    max_bridge_stages: int = 60
    spacing: float | None = None
    n_angles: int = 144
    cache: int = 8
    counts: tuple[int, ...] | None = None
    flow: float | None = None
    kernels: str = "numba"
    jumps: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.jumps, bool | np.bool_):
            raise UserInputError(f"smc: jumps must be true or false, got {self.jumps!r}")
        if self.kernels not in KERNELS:
            raise UserInputError(
                f"smc: kernels must be one of {', '.join(KERNELS)}, got {self.kernels!r}"
            )
        if self.counts is not None:
            c = tuple(self.counts)
            if not c or any(not (isinstance(v, int | np.integer) and 1 <= v <= 5) for v in c):
                raise UserInputError(f"smc: counts must be integers in 1..5, got {self.counts!r}")
            object.__setattr__(self, "counts", tuple(sorted(set(int(v) for v in c))))
        if self.flow is not None and not np.isfinite(self.flow):
            raise UserInputError(f"smc: flow must be a finite number, got {self.flow!r}")
        for name in ("n_particles", "n_moves", "max_bridge_stages", "n_angles", "cache"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and v >= 1):
                raise UserInputError(f"smc: {name} must be a positive integer, got {v!r}")
        if self.n_particles < 8:
            raise UserInputError(f"smc: n_particles must be >= 8, got {self.n_particles}")
        if not 0 < self.ess < 1:
            raise UserInputError(f"smc: ess must be in (0, 1), got {self.ess}")


#: the memory cap: a configuration whose estimate (`memory_estimate`) at `REFERENCE_READINGS`
#: readings exceeds it is refused before anything is allocated
MEMORY_LIMIT = 8 * 2**30
REFERENCE_READINGS = 100
#: the options the estimate grows with, and which way (+1: larger needs more)
_SIZED = {"n_particles": +1, "n_angles": +1, "spacing": -1, "cache": +1}


def _lu_bytes(n_nodes: int) -> float:
    """An estimate of one flow's sparse LU (values and indices, L and U). The fill per node
    grows about with log n on these 2-D meshes: 35, 51 and 75 per node measured at 1.3k, 4.2k
    and 16k nodes of the circle; 12 log2(n / 100) bounds them (44, 65, 88)."""
    per_node = max(16.0, 12.0 * np.log2(max(n_nodes, 2) / 100.0))
    return 12.0 * per_node * n_nodes


def _n_flows(scenario, cfg: SMCConfig) -> int:
    """The tabulated flows: `n_angles` for a continuous angle, else the finite family's size."""
    return cfg.n_angles if scenario.flow_param == "theta" else len(scenario.flow_hypotheses())


def memory_estimate(
    scenario, cfg: SMCConfig, m: int = REFERENCE_READINGS, n_flows: int | None = None
) -> dict[str, float]:
    """Bytes the sampler holds for `scenario` under `cfg` with `m` readings, by part, computed
    from the sizes alone (nothing is allocated; `n_flows` the finite family's size, if known).
    An upper-bound estimate: every kept history is counted at `m` readings."""
    from ..models.responses import grid_ratio, lattice_shape

    dom = scenario.domain
    n_nodes = int(dom.n)
    width = float(scenario.width)
    s = width / 2 if cfg.spacing is None else float(cfg.spacing)
    F = _n_flows(scenario, cfg) if n_flows is None or scenario.flow_param == "theta" else n_flows
    _, (nx, ny) = lattice_shape(dom.points, s)
    L = float(nx) * float(ny)
    kept = cfg.cache + 2  # the kept histories, the call's own and one concatenation
    out = {
        "response tables": kept * F * L * m * 4.0,
        "flow factorisations": F * _lu_bytes(n_nodes),
        "lattice": L * 48.0,
    }
    if cfg.kernels == "numba":
        r = grid_ratio(s, width)
        grid = (r * (nx - 1.0) + 1.0) * (r * (ny - 1.0) + 1.0)
        out["lattice product"] = grid * 512 * 4.0 * 3 + n_nodes * 64 * 12.0
    else:
        out["lattice product"] = L * n_nodes * 28.0
    lo = int(getattr(scenario, "min_sources", 1))
    counts = cfg.counts or tuple(range(lo, scenario.max_sources + 1))
    # responses and state per particle; with jumps a count can hold every particle
    sources = len(counts) * max(counts) if cfg.jumps else sum(counts)
    per = sources * (m * 8.0 * (kept + 1) + 64.0)
    gather = max(counts) * 32 * m * 4.0 * (cfg.kernels == "numpy")  # the numpy gathers
    out["particles"] = cfg.n_particles * (per + gather)
    return out


def check_memory(scenario, cfg: SMCConfig) -> None:
    """Refuse, before any allocation, a configuration whose `memory_estimate` at
    `REFERENCE_READINGS` readings exceeds `MEMORY_LIMIT`, naming the option that drives it
    (the one whose default value saves the most) and the largest (for `spacing` the smallest)
    value that fits with the other options as given, or else at their defaults."""
    from dataclasses import replace

    F = _n_flows(scenario, cfg)
    total = sum(memory_estimate(scenario, cfg, n_flows=F).values())
    if total <= MEMORY_LIMIT:
        return
    half = float(scenario.width) / 2  # the default spacing
    default = {k: getattr(SMCConfig(), k) for k in _SIZED} | {"spacing": half}
    given = {k: getattr(cfg, k) for k in _SIZED} | {"spacing": cfg.spacing or half}

    def fits(base: SMCConfig, **kw) -> bool:
        return sum(memory_estimate(scenario, replace(base, **kw), n_flows=F).values()) <= (
            MEMORY_LIMIT
        )

    def at_default(k):  # the estimate with option k moved to its default (never larger)
        v = max(given[k], half) if k == "spacing" else min(given[k], default[k])
        return sum(memory_estimate(scenario, replace(cfg, **{k: v}), n_flows=F).values())

    name = min(_SIZED, key=at_default)

    def bound(base: SMCConfig) -> str | None:
        """The bound on `name` that fits with the other options of `base`, or None."""
        if name != "spacing":  # the largest integer that fits
            lo, hi = 0, int(given[name])
            while hi - lo > 1:
                mid = (lo + hi) // 2
                lo, hi = (mid, hi) if fits(base, **{name: mid}) else (lo, mid)
            return f"at most {lo}" if lo >= {"n_particles": 8, "n_angles": 4}.get(name, 1) else None
        # the smallest spacing up to the default that fits (geometric bisection; a coarser
        # lattice is spread on a finer grid per step, so larger is not always smaller)
        lo, hi = float(given[name]), max(float(given[name]), half)
        if not fits(base, spacing=hi):
            return None
        for _ in range(60):
            mid = np.sqrt(lo * hi)
            lo, hi = (lo, mid) if fits(base, spacing=mid) else (mid, hi)
        up = float(f"{hi * 1.001:.3g}")  # rounded up: the stated value fits
        return f"at least {up:g}"

    b = bound(cfg)
    if b is not None:
        limit = f"{name} must be {b} with the other options as given"
    else:
        others = {k: default[k] for k in _SIZED if k != name}
        b = bound(replace(cfg, **others))
        limit = (
            f"{name} must be {b} with the other options at their defaults"
            if b is not None
            else "the scenario alone exceeds it"
        )
    raise UserInputError(
        f"smc: {name} = {given[name]!r} needs about {_gib(total)} for {REFERENCE_READINGS} "
        f"readings on this scenario (the limit is {_gib(MEMORY_LIMIT)}): {limit}"
    )


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB" if b < 2**50 else f"{b / 2**30:.2e} GiB"


@dataclass
class Population:
    """Particles of one count n: `flow (N,)`, `centres (N, n, 2)`, `amp (N, n)`, bump masses
    `Z (N, n)`, responses `R (N, n, m)` at the assimilated sensors, log-likelihood `ll (N,)`
    of the assimilated readings, running `log_z`, step sizes and last diagnostics."""

    n: int
    flow: np.ndarray
    centres: np.ndarray
    amp: np.ndarray
    Z: np.ndarray
    R: np.ndarray
    ll: np.ndarray
    log_z: float
    steps: dict
    ess: float = 1.0
    accept: tuple = (np.nan, np.nan, np.nan)
    stages: int = 0
    schedule: list = field(default_factory=list)  # the tempering steps of the last update
    jumped: float = np.nan  # jumps=True: the share of particles that changed count last stage

    def beta(self, amp=None, Z=None) -> np.ndarray:
        w = (self.amp if amp is None else amp) * (self.Z if Z is None else Z)
        return w / w.sum(1, keepdims=True)


class SMCState:
    """The populations after a call; `mean_source()` the exact posterior-mean source."""

    def __init__(self, engine: SMCEngine, pops: list[Population], m: int, restarts: int):
        self.engine, self.pops, self.m, self.restarts = engine, pops, m, restarts

    @property
    def log_evidence(self) -> np.ndarray:
        """`log p(D | n)` for n = 1..max_sources (-inf for counts not considered)."""
        out = np.full(self.engine.K, -np.inf)
        for p in self.pops:
            out[p.n - 1] = p.log_z
        return out

    @property
    def p_n(self) -> np.ndarray:
        """`p(n | D)` for n = 1..max_sources (the prior uniform over the counts considered)."""
        lz = self.log_evidence
        return np.exp(lz - logsumexp(lz))

    @property
    def _weights(self) -> np.ndarray:
        return self.p_n[[p.n - 1 for p in self.pops]]

    @cached_property
    def _mean(self) -> np.ndarray:
        rm, out = self.engine.responses, np.zeros(self.engine.domain.n)
        for p, w in zip(self.pops, self._weights, strict=True):
            if w > 1e-10:
                out += w * rm.sources(p.centres, p.beta()).mean(0)
        return out

    def mean_source(self) -> np.ndarray:
        return self._mean.copy()

    def flow_probs(self) -> np.ndarray:
        rm = self.engine.responses
        out = np.zeros(rm.n_flows)
        for p, w in zip(self.pops, self._weights, strict=True):
            if not len(p.flow):  # a count without particles (jumps): no mass
                continue
            fi, fw = rm.flow_stencil(p.flow)
            np.add.at(out, fi.ravel(), (w / len(p.flow)) * fw.ravel())
        return out

    def map_flow(self):
        """The tabulated flow holding the most posterior mass (a scenario `Flow`)."""
        return self.engine.responses.flows[int(np.argmax(self.flow_probs()))]

    def draw(self, S: int, rng: np.random.Generator):
        """`S` joint draws: counts `(S,)`, flows `(S,)`, centres `(S, 5, 2)`, beta `(S, 5)`."""
        K = self.engine.K
        w = self._weights
        ks = rng.choice(len(self.pops), size=S, p=w / w.sum())
        flow, c, b = np.zeros(S), np.zeros((S, K, 2)), np.zeros((S, K))
        for k in np.unique(ks):
            sel = np.flatnonzero(ks == k)
            p = self.pops[k]
            j = rng.choice(len(p.flow), size=len(sel), replace=len(sel) > len(p.flow))
            flow[sel] = p.flow[j]
            c[sel, : p.n] = p.centres[j]
            c[sel, p.n :] = p.centres[j, :1]  # absent sources: weight 0
            b[sel, : p.n] = p.beta()[j]
        return np.array([self.pops[k].n for k in ks]), flow, c, b


class SMCEngine:
    """Response tables, the generative model and the sampler for one scenario."""

    def __init__(self, scenario, cfg: SMCConfig) -> None:
        from ..models.generative import GenerativeModel
        from ..models.responses import ResponseMap

        check_memory(scenario, cfg)  # before the tables, the factorisations, the particles
        self.scenario, self.cfg = scenario, cfg
        self.domain = scenario.domain
        self.model = GenerativeModel(scenario)
        product = "separable" if cfg.kernels == "numba" else "dense"
        self.responses = ResponseMap(scenario, cfg.spacing, cfg.n_angles, product)
        self.K = scenario.max_sources
        self.fast = cfg.kernels == "numba"
        if self.fast:
            from ..models import kernels  # compiles (or loads the cached kernels) on first use

            self._k = kernels
        lo = self.model.min_sources
        self.counts = cfg.counts or tuple(range(lo, self.K + 1))
        if max(self.counts) > self.K or min(self.counts) < lo:
            raise UserInputError(
                f"smc: counts {self.counts} are outside the scenario's {lo}..{self.K} sources"
            )
        if cfg.flow is not None and not self.responses.continuous:
            if not (float(cfg.flow).is_integer() and 0 <= cfg.flow < self.responses.n_flows):
                raise UserInputError(
                    f"smc: flow must be a hypothesis index in 0..{self.responses.n_flows - 1}, "
                    f"got {cfg.flow!r}"
                )

    # ---- likelihood -----------------------------------------------------------------------
    def _resp(self, table, flow, centres, c0: int = 0) -> np.ndarray:
        """`(N, n, k - c0)` responses of centres `(N, n, 2)` under flows `(N,)` at the table's
        sensors `c0:`."""
        N, n, _ = centres.shape
        if self.fast:
            flat, L = self._flat(table)
            r = self._k.responses(
                flat, L, c0, flat.shape[1], np.repeat(flow, n), _c2(centres), *self._geo
            )
        else:
            r = self.responses.responses(
                table[:, :, c0:], np.repeat(flow, n), centres.reshape(-1, 2)
            )
        return r.reshape(N, n, -1)

    @staticmethod
    def _flat(table) -> tuple[np.ndarray, int]:
        F, L, k = table.shape
        return np.ascontiguousarray(table, dtype=np.float32).reshape(F * L, k), L

    @cached_property
    def _geo(self) -> tuple:
        """The lattice and flow-grid arguments of the compiled kernels."""
        rm = self.responses
        return (
            np.asarray(rm.origin, dtype=float),
            float(rm.spacing),
            int(rm.shape[0]),
            int(rm.shape[1]),
            int(rm.n_flows),
            bool(rm.continuous),
        )

    def _mass(self, centres) -> np.ndarray:
        """Bump masses `(P,)` of centres `(P, 2)`."""
        if not self.fast:
            return self.responses.mass(centres)
        origin, step, nx, ny = self._geo[:4]
        return self._k.mass(self.responses.mass_table, _c2(centres), origin, step, nx, ny)

    def _contains(self, c) -> np.ndarray:
        """`region.contains`, compiled for the built-in raster test."""
        region = self.model.region
        if not self.fast or not _builtin_region(region):
            return region.contains(c)
        return self._k.raster_contains(
            _c2(c), region._raster, region.lo, region.hi, float(region.step), region.width
        )

    @staticmethod
    def _loglik(beta, R, d, sigma) -> np.ndarray:
        pred = (beta[:, None, :] @ R)[:, 0]
        m = len(d)
        return -0.5 * np.sum(((d - pred) / sigma) ** 2, 1) - 0.5 * m * np.log(2 * np.pi * sigma**2)

    # ---- populations ----------------------------------------------------------------------
    def prior_population(self, n: int, rng: np.random.Generator) -> Population:
        N = self.cfg.n_particles
        flow, c, a = self.model.sample_prior(n, N, rng)
        if self.cfg.flow is not None:
            flow = np.full(N, float(self.cfg.flow))
        Z = self._mass(c.reshape(-1, 2)).reshape(N, n)
        w = self.scenario.width
        steps = {"centre": 0.5 * w, "amplitude": 0.2, "flow": 0.3}
        return Population(n, flow, c, a, Z, np.zeros((N, n, 0)), np.zeros(N), 0.0, steps)

    def assimilate(self, pop: Population, table, d, m0: int, sigma: float, rng, limit=None):
        """Temper `pop` (posterior given the first `m0` readings) to the posterior given all of
        `d`; `table (F, L, m)` the responses at all sensors. Returns False (pop unusable) if
        the bridge needs more than `limit` stages."""
        N = len(pop.flow)
        m = len(d)
        if m > m0:
            Rn = self._resp(table, pop.flow, pop.centres, m0)
            pop.R = np.concatenate([pop.R, Rn], axis=2)
        ll_o = pop.ll
        if m <= m0:
            ll_n = np.zeros(N)
        elif self.fast:
            ll_n = self._k.loglik(pop.amp, pop.Z, pop.R, d, m0, float(sigma))[1]
        else:
            ll_n = self._loglik(pop.beta(), pop.R[:, :, m0:], d[m0:], sigma)
        phi, stages = 0.0, 0
        pop.schedule = [0.0]
        while phi < 1.0:
            dphi = self._next_step(ll_n, 1.0 - phi)
            logw = dphi * ll_n
            pop.log_z += float(logsumexp(logw) - np.log(N))
            phi = 1.0 if dphi >= 1.0 - phi else phi + dphi
            pop.schedule.append(phi)
            w = np.exp(logw - logw.max())
            w /= w.sum()
            pop.ess = float(1.0 / np.sum(w**2) / N)
            idx = _systematic(w, N, rng)
            for name in ("flow", "centres", "amp", "Z", "R"):
                setattr(pop, name, getattr(pop, name)[idx])
            ll_o, ll_n = ll_o[idx], ll_n[idx]
            move = self._move_compiled if self.fast else self._move
            ll_o, ll_n = move(pop, table, d, m0, sigma, phi, ll_o, ll_n, rng)
            stages += 1
            pop.stages += 1
            if limit is not None and stages > limit and phi < 1.0:
                return False
        pop.ll = ll_o + ll_n
        return True

    # ---- one joint population over the counts (jumps=True) ----------------------------------
    def _split_ll(self, amp, Z, R, d, m0, sigma) -> tuple[np.ndarray, np.ndarray]:
        """Log-likelihoods of `d[:m0]` and `d[m0:]` of particles `amp, Z (P, n)`, `R (P, n, m)`."""
        if self.fast:
            return self._k.loglik(
                np.ascontiguousarray(amp), np.ascontiguousarray(Z), np.ascontiguousarray(R),
                np.ascontiguousarray(d, dtype=float), m0, float(sigma),
            )  # fmt: skip
        beta = amp * Z / np.sum(amp * Z, 1, keepdims=True)
        P = len(amp)
        lo = self._loglik(beta, R[:, :, :m0], d[:m0], sigma) if m0 else np.zeros(P)
        ln = self._loglik(beta, R[:, :, m0:], d[m0:], sigma) if len(d) > m0 else np.zeros(P)
        return lo, ln

    def assimilate_joint(self, pops, table, d, m0, sigma, rng, limit=None) -> bool:
        """`assimilate` for the joint target over counts and sources, `pi_phi(n, theta) ∝
        p(n) p(theta | n) L_old L_new^phi`, carried by all populations together: one schedule
        (the ESS of the union's incremental weights), resampling across the union (so the
        particles of a count follow its posterior mass), each count's MH sweeps, then the
        birth/death jumps. The joint log evidence accumulates across calls; each population's
        `log_z` is set to `log Z + log(share of particles) + log(number of counts)`, so that
        `p(n | D)` is the count's share of the particles. Returns False if the bridge needs
        more than `limit` stages."""
        m = len(d)
        K = len(pops)
        live = [p.log_z for p in pops if len(p.flow)]
        log_z = float(logsumexp(live) - np.log(K)) if m0 else 0.0
        ll_o, ll_n = [], []
        for pop in pops:
            N = len(pop.flow)
            if m > m0:
                Rn = (
                    self._resp(table, pop.flow, pop.centres, m0)
                    if N
                    else np.zeros((0, pop.n, m - m0))
                )
                pop.R = np.concatenate([pop.R, Rn], axis=2)
            ll_o.append(pop.ll)
            if m <= m0 or not N:
                ll_n.append(np.zeros(N))
            else:
                ll_n.append(self._split_ll(pop.amp, pop.Z, pop.R, d, m0, sigma)[1])
        total = sum(len(p.flow) for p in pops)
        phi, stages = 0.0, 0
        for pop in pops:
            pop.schedule = [0.0]
        move = self._move_compiled if self.fast else self._move
        while phi < 1.0:
            lnew = np.concatenate(ll_n)
            dphi = self._next_step(lnew, 1.0 - phi)
            logw = dphi * lnew
            log_z += float(logsumexp(logw) - np.log(total))
            phi = 1.0 if dphi >= 1.0 - phi else phi + dphi
            w = np.exp(logw - logw.max())
            w /= w.sum()
            ess = float(1.0 / np.sum(w**2) / total)
            idx = _systematic(w, total, rng)  # sorted: each population's block in turn
            edges = np.cumsum([0] + [len(p.flow) for p in pops])
            for q, pop in enumerate(pops):
                sel = idx[(idx >= edges[q]) & (idx < edges[q + 1])] - edges[q]
                for name in ("flow", "centres", "amp", "Z", "R"):
                    setattr(pop, name, getattr(pop, name)[sel])
                ll_o[q], ll_n[q] = ll_o[q][sel], ll_n[q][sel]
                pop.schedule.append(phi)
                pop.ess = ess
                if len(sel):
                    ll_o[q], ll_n[q] = move(pop, table, d, m0, sigma, phi, ll_o[q], ll_n[q], rng)
                pop.stages += 1
            self._jump(pops, table, d, m0, sigma, phi, ll_o, ll_n, rng)
            stages += 1
            if limit is not None and stages > limit and phi < 1.0:
                return False
        for q, pop in enumerate(pops):
            pop.ll = ll_o[q] + ll_n[q]
            share = len(pop.flow) / total
            pop.log_z = log_z + np.log(share) + np.log(K) if share else -np.inf
        return True

    def _jump(self, pops, table, d, m0, sigma, phi, ll_o, ll_n, rng) -> None:
        """Birth/death moves between neighbouring counts, Metropolis-Hastings for the joint
        target (Green 1995), one proposal per particle. From count n a particle proposes a
        birth (to n + 1, if considered) with probability `b(n)`, else a death (to n - 1):
        `b(n)` is 1/2 with both neighbours, 1 or 0 with one. A birth inserts, at a uniform
        position, a source with its centre from `q`: a kernel density on the centres of all
        particles of all counts (`P_JUMP_KDE`, bandwidth the populations' median walk step)
        mixed with the uniform law on A, fixed for the stage, and its amplitude from the
        prior. A death removes a uniformly chosen source. With the prior iid over sources,
        the uniform insertion and removal positions cancel, the amplitude's proposal is its
        prior, and the acceptance ratio of a birth is
        `L~(theta') / L~(theta) * d(n + 1) / b(n) * p(c) / q(c)` (`L~` the tempered
        likelihood), a death's its inverse."""
        counts = [p.n for p in pops]
        if len(counts) < 2:
            return
        model = self.model
        lo_a, hi_a = self.scenario.amplitude_range
        has = set(counts)
        up = {n: (n + 1) in has for n in counts}
        down = {n: (n - 1) in has for n in counts}
        b = {n: (0.5 if down[n] else 1.0) if up[n] else 0.0 for n in counts}
        live = [p for p in pops if len(p.flow)]
        if not live:
            return
        pts = np.concatenate([p.centres.reshape(-1, 2) for p in live])
        h = float(np.median([p.steps["centre"] for p in live]))
        kc = _CentreProposal(pts, h, model.region, rng, self._k if self.fast else None, 256)
        log_p = -np.log(model.region.area)

        def log_q(c):
            kde = kc.log_kde(c)
            return np.logaddexp(np.log(P_JUMP_KDE) + kde, np.log(1 - P_JUMP_KDE) + log_p)

        where = {n: q for q, n in enumerate(counts)}
        moved = []  # (to, flow, centres, amp, Z, R, lo, ln)
        keep = []
        for q, pop in enumerate(pops):
            N, n = pop.amp.shape
            stay = np.ones(N, dtype=bool)
            if N == 0 or not (up[n] or down[n]):
                keep.append(stay)
                continue
            born = rng.random(N) < b[n]
            # births: n -> n + 1
            i = np.flatnonzero(born)
            if len(i):
                u = rng.random(len(i))
                c = kc.pts[rng.integers(0, len(kc.pts), len(i))] + h * rng.standard_normal(
                    (len(i), 2)
                )
                uni = u >= P_JUMP_KDE
                if uni.any():
                    c[uni] = kc._sample_region((int(uni.sum()),), rng)
                a = rng.uniform(lo_a, hi_a, len(i))
                pos = rng.integers(0, n + 1, len(i))
                ok = self._contains(c)
                r = np.zeros((len(i), 1, pop.R.shape[2]))
                z = np.ones(len(i))
                if ok.any():
                    r[ok] = self._resp(table, pop.flow[i[ok]], c[ok][:, None, :])
                    z[ok] = self._mass(c[ok])
                cs = _insert(pop.centres[i], c[:, None, :], pos)
                am = _insert(pop.amp[i], a[:, None], pos)
                Zs = _insert(pop.Z[i], z[:, None], pos)
                Rs = _insert(pop.R[i], r, pos)
                lo, ln = self._split_ll(am, Zs, Rs, d, m0, sigma)
                bwd = 1.0 - b[n + 1]
                log_a = (lo + phi * ln) - (ll_o[q][i] + phi * ll_n[q][i])
                log_a += np.log(bwd / b[n]) + log_p - log_q(c)
                acc = ok & (np.log(rng.random(len(i))) < log_a)
                if acc.any():
                    j = i[acc]
                    stay[j] = False
                    moved.append((where[n + 1], pop.flow[j], cs[acc], am[acc], Zs[acc], Rs[acc],
                                  lo[acc], ln[acc]))  # fmt: skip
            # deaths: n -> n - 1
            i = np.flatnonzero(~born)
            if len(i):
                pos = rng.integers(0, n, len(i))
                gone = pop.centres[i, pos]
                cs, am = _remove(pop.centres[i], pos), _remove(pop.amp[i], pos)
                Zs, Rs = _remove(pop.Z[i], pos), _remove(pop.R[i], pos)
                lo, ln = self._split_ll(am, Zs, Rs, d, m0, sigma)
                log_a = (lo + phi * ln) - (ll_o[q][i] + phi * ll_n[q][i])
                log_a += np.log(b[n - 1] / (1.0 - b[n])) + log_q(gone) - log_p
                acc = np.log(rng.random(len(i))) < log_a
                if acc.any():
                    j = i[acc]
                    stay[j] = False
                    moved.append((where[n - 1], pop.flow[j], cs[acc], am[acc], Zs[acc], Rs[acc],
                                  lo[acc], ln[acc]))  # fmt: skip
            keep.append(stay)
        for q, pop in enumerate(pops):
            st = keep[q]
            for name in ("flow", "centres", "amp", "Z", "R"):
                setattr(pop, name, getattr(pop, name)[st])
            ll_o[q], ll_n[q] = ll_o[q][st], ll_n[q][st]
        for to, flow, cs, am, Zs, Rs, lo, ln in moved:
            pop = pops[to]
            pop.flow = np.concatenate([pop.flow, flow])
            pop.centres = np.concatenate([pop.centres, cs])
            pop.amp = np.concatenate([pop.amp, am])
            pop.Z = np.concatenate([pop.Z, Zs])
            pop.R = np.concatenate([pop.R, Rs])
            ll_o[to] = np.concatenate([ll_o[to], lo])
            ll_n[to] = np.concatenate([ll_n[to], ln])
        for pop in pops:
            pop.jumped = sum(len(mv[1]) for mv in moved) / max(1, sum(len(k) for k in keep))

    def _next_step(self, ll_n: np.ndarray, room: float) -> float:
        """The largest step <= `room` keeping the ESS of `exp(step * ll_n)` >= `ess * N`."""
        target = self.cfg.ess * len(ll_n)

        def ess(s):
            w = np.exp(s * (ll_n - ll_n.max()))
            return w.sum() ** 2 / np.dot(w, w)

        if ess(room) >= target:
            return room
        lo, hi = 0.0, room
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ess(mid) >= target else (lo, mid)
        return max(lo, 1e-12 * room)

    def _move(self, pop, table, d, m0, sigma, phi, ll_o, ll_n, rng):
        """`n_moves` sweeps of MH kernels invariant for prior x L_old x L_new^phi."""
        N, n = pop.amp.shape
        model, rm = self.model, self.responses
        acc = {k: [] for k in _MOVES}
        walks = {k: [] for k in _MOVES}
        # population proposals, fixed for the stage: a kernel density of all particles'
        # centres (label-free, so a source can jump to where other particles put one) and of
        # their flows, mixed with a random walk and the uniform prior
        kc = _CentreProposal(pop.centres, pop.steps["centre"], model.region, rng)
        kf = _FlowProposal(pop.flow, pop.steps["flow"], rm, rng)
        kde_c = kc.log_kde(pop.centres.reshape(-1, 2)).reshape(N, n)  # at the current centres

        def split_ll(beta, R):
            lo = self._loglik(beta, R[:, :, :m0], d[:m0], sigma) if m0 else np.zeros(N)
            ln = self._loglik(beta, R[:, :, m0:], d[m0:], sigma) if len(d) > m0 else np.zeros(N)
            return lo, ln

        def accept(name, ok, lo_new, ln_new, log_q=0.0, walk=None):
            cur = ll_o + phi * ll_n
            prop = np.where(ok, lo_new + phi * ln_new + log_q, -np.inf)
            a = np.log(rng.random(N)) < prop - cur
            acc[name].append(a.mean())
            # the random walk's own acceptance sets its step (the other proposals' rate
            # says nothing about its scale)
            walks[name].append(
                a.mean() if walk is None else a[walk].mean() if walk.any() else np.nan
            )
            return a

        for sweep in range(self.cfg.n_moves):
            if sweep:
                _adapt_steps(pop, walks)
            # centres, one source at a time
            for k in range(n):
                c_new = pop.centres.copy()
                c_new[:, k], log_q, kde_k = kc.propose(
                    pop.centres[:, k], kde_c[:, k], pop.steps["centre"], rng
                )
                ok = model.region.contains(c_new[:, k])
                R_new, Z_new = pop.R.copy(), pop.Z.copy()
                sel = np.flatnonzero(ok)
                if len(sel):
                    R_new[sel, k] = self._resp(table, pop.flow[sel], c_new[sel, k : k + 1])[:, 0]
                    Z_new[sel, k] = rm.mass(c_new[sel, k])
                lo, ln = split_ll(pop.beta(Z=Z_new), R_new)
                a = accept("centre", ok, lo, ln, log_q, kc.walk)
                pop.centres[a], pop.R[a], pop.Z[a] = c_new[a], R_new[a], Z_new[a]
                kde_c[a, k] = kde_k[a]
                ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
            # amplitudes, jointly
            a_new = pop.amp + pop.steps["amplitude"] * rng.standard_normal((N, n))
            ok = model.in_support(pop.centres, a_new)
            lo, ln = split_ll(pop.beta(amp=a_new), pop.R)
            a = accept("amplitude", ok, lo, ln)
            pop.amp[a] = a_new[a]
            ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
            if self.cfg.flow is not None:
                continue
            # flow
            f_new, log_q = kf.propose(pop.flow, rng)
            ok = np.isfinite(f_new)
            R_new = pop.R.copy()
            sel = np.flatnonzero(ok)
            if len(sel):
                R_new[sel] = self._resp(table, f_new[sel], pop.centres[sel])
            lo, ln = split_ll(pop.beta(), R_new)
            a = accept("flow", ok, lo, ln, log_q, kf.walk)
            pop.flow[a], pop.R[a] = f_new[a], R_new[a]
            ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
        pop.accept = tuple(float(np.mean(acc[k])) if acc[k] else np.nan for k in _MOVES)
        return ll_o, ll_n

    def _move_compiled(self, pop, table, d, m0, sigma, phi, ll_o, ll_n, rng):
        """`_move` with the gathers, masses, likelihoods, kernel densities and the raster test
        in the compiled kernels; the same proposals and random numbers, in the same order."""
        N, n = pop.amp.shape
        model, rm, K = self.model, self.responses, self._k
        flat, L = self._flat(table)
        geo, d, sigma = self._geo, np.ascontiguousarray(d, dtype=float), float(sigma)
        lo_a, hi_a = self.scenario.amplitude_range
        acc = {k: [] for k in _MOVES}
        walks = {k: [] for k in _MOVES}
        kc = _CentreProposal(pop.centres, pop.steps["centre"], model.region, rng, K)
        kf = _FlowProposal(pop.flow, pop.steps["flow"], rm, rng, K)
        kde_c = kc.log_kde(pop.centres.reshape(-1, 2)).reshape(N, n)
        # the flows' kernel density at the current flows, kept up to date like kde_c
        kde_f = kf.log_kde(pop.flow) if rm.continuous and self.cfg.flow is None else None

        def accept(name, ok, lo_new, ln_new, log_q=0.0, walk=None):
            cur = ll_o + phi * ll_n
            prop = np.where(ok, lo_new + phi * ln_new + log_q, -np.inf)
            a = np.log(rng.random(N)) < prop - cur
            acc[name].append(a.mean())
            walks[name].append(
                a.mean() if walk is None else a[walk].mean() if walk.any() else np.nan
            )
            return a

        for sweep in range(self.cfg.n_moves):
            if sweep:
                _adapt_steps(pop, walks)
            for k in range(n):
                c_k, log_q, kde_k = kc.propose(
                    pop.centres[:, k], kde_c[:, k], pop.steps["centre"], rng
                )
                ok = self._contains(c_k)
                r_k, z_k, lo, ln = K.centre_move(
                    flat, L, rm.mass_table, pop.flow, c_k, ok, k, pop.amp, pop.Z, pop.R,
                    d, m0, sigma, *geo,
                )  # fmt: skip
                a = accept("centre", ok, lo, ln, log_q, kc.walk)
                pop.centres[a, k], pop.R[a, k], pop.Z[a, k] = c_k[a], r_k[a], z_k[a]
                kde_c[a, k] = kde_k[a]
                ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
            a_new = pop.amp + pop.steps["amplitude"] * rng.standard_normal((N, n))
            ok = self._contains(pop.centres.reshape(-1, 2)).reshape(N, n).all(1)
            ok &= np.all((a_new >= lo_a) & (a_new <= hi_a), axis=1)
            lo, ln = K.loglik(a_new, pop.Z, pop.R, d, m0, sigma)
            a = accept("amplitude", ok, lo, ln)
            pop.amp[a] = a_new[a]
            ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
            if self.cfg.flow is not None:
                continue
            f_new, log_q = kf.propose(pop.flow, rng, kde_f)
            ok = np.isfinite(f_new)
            R_new, lo, ln = K.flow_move(
                flat, L, f_new, ok, pop.centres, pop.amp, pop.Z, d, m0, sigma, *geo
            )
            a = accept("flow", ok, lo, ln, log_q, kf.walk)
            pop.flow[a], pop.R[a] = f_new[a], R_new[a]
            if kde_f is not None:
                kde_f[a] = kf.kde_new[a]
            ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
        pop.accept = tuple(float(np.mean(acc[k])) if acc[k] else np.nan for k in _MOVES)
        return ll_o, ll_n


def _adapt_steps(pop: Population, walks: dict) -> None:
    """Adapt the walks' steps to the population's acceptance in the last sweep
    (population-level adaptation, Beskos, Jasra, Kantas & Thiery 2016), then clear the record."""
    for key in _MOVES:
        r = np.nanmean(walks[key]) if np.any(np.isfinite(walks[key])) else np.nan
        if np.isfinite(r):
            f = np.exp(2.0 * (r - TARGET_ACCEPT))
            pop.steps[key] = float(np.clip(pop.steps[key] * f, 1e-4, 10))
        walks[key].clear()


def _builtin_region(region) -> bool:
    """Whether `region` tests membership by the built-in raster (compiled in the kernels)."""
    from ..models.generative import AdmissibleRegion

    return (
        type(region).contains is AdmissibleRegion.contains
        and type(region).sample is AdmissibleRegion.sample
    )


def _c2(c) -> np.ndarray:
    """Centres as a C-contiguous float64 `(P, 2)` array (the compiled kernels' layout)."""
    return np.ascontiguousarray(np.asarray(c, dtype=float).reshape(-1, 2))


#: proposal mixture weights: random walk, population kernel density, prior
P_WALK, P_KDE = 0.6, 0.3
_KDE_POINTS = 64
#: a birth's centre: the kernel density on all particles' centres, else uniform on A
P_JUMP_KDE = 0.8


def _insert(x, v, pos) -> np.ndarray:
    """`x (P, n, ...)` with `v (P, 1, ...)` inserted at index `pos (P,)` of axis 1."""
    P, n = x.shape[:2]
    out = np.empty((P, n + 1) + x.shape[2:], dtype=np.result_type(x, v))
    slot = np.arange(n + 1)[None, :]
    new = slot == pos[:, None]
    out[new] = v[:, 0]
    out[~new] = x.reshape((P * n,) + x.shape[2:])
    return out


def _remove(x, pos) -> np.ndarray:
    """`x (P, n, ...)` without index `pos (P,)` of axis 1."""
    P, n = x.shape[:2]
    keep = np.arange(n)[None, :] != pos[:, None]
    return x[keep].reshape((P, n - 1) + x.shape[2:])


def _lse3(a, b, c) -> np.ndarray:
    mx = np.maximum(np.maximum(a, b), c)
    return mx + np.log(np.exp(a - mx) + np.exp(b - mx) + np.exp(c - mx))


class _CentreProposal:
    """Mixture proposal for one centre: `P_WALK` a Gaussian random walk of scale `step`,
    `P_KDE` a draw from a Gaussian kernel density (bandwidth `step`) on a subsample of all
    particles' centres, the rest uniform on A. `propose` returns the proposal and the
    Hastings term `log q(c | c') - log q(c' | c)`."""

    def __init__(self, centres, step, region, rng, kernels=None, points=_KDE_POINTS):
        pts = centres.reshape(-1, 2)
        if len(pts) > points:
            pts = pts[rng.choice(len(pts), points, replace=False)]
        self.pts, self.h, self.region = _c2(pts), float(step), region
        self.log_u = -np.log(region.area)
        self.kernels = kernels

    def _sample_region(self, shape, rng):
        r = self.region
        if self.kernels is None or not _builtin_region(r):
            return r.sample(shape, rng)
        return self.kernels.region_sample(r, shape, rng)

    def log_kde(self, c):
        """Log kernel density `(P,)` at `c (P, 2)` (-inf where every kernel underflows: the
        mixture's other terms carry those points)."""
        if self.kernels is not None:
            return self.kernels.log_kde(_c2(c), self.pts, self.h)
        p = self.pts
        d2 = (c * c).sum(1)[:, None] + (p * p).sum(1)[None] - 2.0 * (c @ p.T)
        with np.errstate(divide="ignore"):
            s = np.log(np.exp(np.maximum(d2, 0.0) * (-0.5 / self.h**2)).sum(1))
        return s - np.log(len(p) * 2 * np.pi * self.h**2)

    def _log_q(self, kde, walk):
        """log of the mixture density at a point of kernel density `kde`; `walk` the random
        walk's term, the same both ways."""
        return _lse3(
            np.log(P_WALK) + walk, np.log(P_KDE) + kde, np.log(1 - P_WALK - P_KDE) + self.log_u
        )

    def propose(self, c, kde_c, step, rng):
        """Proposals for centres `c (N, 2)` whose kernel densities are `kde_c (N,)`; returns
        the proposals, the Hastings terms and the proposals' kernel densities."""
        N = len(c)
        u = rng.random(N)
        new = c + step * rng.standard_normal((N, 2))
        self.walk = u < P_WALK
        kde = (u >= P_WALK) & (u < P_WALK + P_KDE)
        j = rng.integers(0, len(self.pts), int(kde.sum()))
        new[kde] = self.pts[j] + self.h * rng.standard_normal((len(j), 2))
        prior = u >= P_WALK + P_KDE
        if prior.any():
            new[prior] = self._sample_region((int(prior.sum()),), rng)
        walk = -0.5 * np.sum((new - c) ** 2, 1) / step**2 - np.log(2 * np.pi * step**2)
        kde_new = self.log_kde(new)
        return new, self._log_q(kde_c, walk) - self._log_q(kde_new, walk), kde_new


class _FlowProposal:
    """Mixture proposal for the flow. Continuous angle: random walk of scale `step`, wrapped
    Gaussian kernel density on the particles' angles (bandwidth `step`), uniform. Finite
    family (outlet sets): flip one outlet (symmetric), or a draw from the particles'
    empirical distribution smoothed by one count per set."""

    def __init__(self, flow, step, rm, rng, kernels=None):
        self.rm, self.step, self.kernels = rm, float(step), kernels
        if rm.continuous:
            pts = flow if len(flow) <= _KDE_POINTS else rng.choice(flow, _KDE_POINTS, False)
            self.pts = np.ascontiguousarray(pts, dtype=float)
        else:
            counts = np.bincount(flow.astype(np.int64), minlength=rm.n_flows) + 1.0
            self.pmf = counts / counts.sum()
            self.bits = int(np.log2(rm.n_flows + 1))

    @staticmethod
    def _wrap(d):
        return np.mod(d + np.pi, 2 * np.pi) - np.pi

    def log_kde(self, to):
        """The wrapped kernel density `(P,)` at angles `to (P,)`."""
        h = self.step
        if self.kernels is not None:
            return self.kernels.log_kde_wrapped(np.ascontiguousarray(to, dtype=float), self.pts, h)
        d = self._wrap(to[:, None] - self.pts[None]) / h
        with np.errstate(divide="ignore"):
            return np.log(np.exp(-0.5 * d * d).sum(1)) - np.log(
                len(self.pts) * np.sqrt(2 * np.pi) * h
            )

    def _log_q(self, to, walk, kde=None):
        kde = self.log_kde(to) if kde is None else kde
        return _lse3(
            np.log(P_WALK) + walk,
            np.log(P_KDE) + kde,
            np.log(1 - P_WALK - P_KDE) - np.log(2 * np.pi),
        )

    def propose(self, flow, rng, kde_flow=None):
        """Proposals and Hastings terms for flows `flow (N,)`. For a continuous flow,
        `kde_flow` (the kernel density at `flow`, if known) is used, and the proposals'
        kernel densities are kept in `self.kde_new`."""
        N, h = len(flow), self.step
        u = rng.random(N)
        if self.rm.continuous:
            new = flow + h * rng.standard_normal(N)
            self.walk = u < P_WALK
            kde = (u >= P_WALK) & (u < P_WALK + P_KDE)
            new[kde] = rng.choice(self.pts, int(kde.sum())) + h * rng.standard_normal(
                int(kde.sum())
            )
            prior = u >= P_WALK + P_KDE
            new[prior] = rng.uniform(0, 2 * np.pi, int(prior.sum()))
            new = np.mod(new, 2 * np.pi)
            dd = self._wrap(new - flow) / h
            walk = -0.5 * dd * dd - np.log(np.sqrt(2 * np.pi) * h)
            self.kde_new = self.log_kde(new)
            return new, self._log_q(flow, walk, kde_flow) - self._log_q(new, walk, self.kde_new)
        # outlet sets: index j is set code j + 1
        code = flow.astype(np.int64) + 1
        flip = self.walk = u < P_WALK
        new_code = np.where(flip, code ^ (1 << rng.integers(0, self.bits, N)), 0)
        emp = ~flip
        new_code[emp] = rng.choice(len(self.pmf), int(emp.sum()), p=self.pmf) + 1
        valid = new_code > 0
        new = np.where(valid, new_code - 1.0, np.nan)
        nb = (
            valid & (np.bitwise_count(code ^ new_code) == 1)
            if hasattr(np, "bitwise_count")
            else (valid & (np.array([bin(v).count("1") for v in (code ^ new_code)]) == 1))
        )
        j_new = np.where(valid, new_code - 1, 0)
        q_fwd = np.where(nb, P_WALK / self.bits, 0) + (1 - P_WALK) * self.pmf[j_new]
        q_bwd = np.where(nb, P_WALK / self.bits, 0) + (1 - P_WALK) * self.pmf[code - 1]
        return new, np.where(valid, np.log(q_bwd) - np.log(q_fwd), 0.0)


#: engines of this process by (mesh, scenario, configuration); the oldest is dropped first
_ENGINES: dict[tuple, SMCEngine] = {}
_MAX_ENGINES = 4


def _key(obs: Observations) -> bytes:
    return obs.x.tobytes() + obs.d.tobytes() + np.float64(obs.sigma).tobytes()


@dataclass
class _Kept:
    obs: Observations
    table: np.ndarray
    state: SMCState


@POSTERIORS.register("smc")
class SMCPosterior(Posterior):
    """Tempered SMC on the exact-physics model (surrogate 'exact'); options as `SMCConfig`."""

    name = "smc"

    Config = SMCConfig

    def __init__(self, config=None, **options) -> None:
        super().__init__(config, **options)
        self._engines: dict[tuple, SMCEngine] = {}
        self._kept: OrderedDict[bytes, _Kept] = OrderedDict()

    def check(self, surrogate) -> None:
        from ..models.exact import ExactPhysicsModel

        if not isinstance(surrogate, ExactPhysicsModel):
            name = getattr(surrogate, "name", type(surrogate).__name__)
            raise UserInputError(
                f"posterior 'smc' needs the exact-physics surrogate ('exact'), got {name!r}"
            )
        check_memory(surrogate.scenario, self.config)

    def engine(self, scenario) -> SMCEngine:
        """The engine for `scenario` under this configuration, shared by every SMC posterior
        of the process with the same configuration (its factorisations and tables are the
        bulk of the memory: a study with three SMC arms holds them once)."""
        key = (scenario.domain.hash, repr(scenario.describe()), repr(asdict(self.config)))
        eng = self._engines.get(key) or _ENGINES.get(key)
        if eng is None:
            eng = SMCEngine(scenario, self.config)
            _ENGINES[key] = eng
            while len(_ENGINES) > _MAX_ENGINES:
                _ENGINES.pop(next(iter(_ENGINES)))
        self._engines[key] = eng
        return eng

    def __getstate__(self):  # kept histories are a per-process cache, never shipped
        return {"config": self.config, "_engines": {}, "_kept": OrderedDict()}

    def _base(self, obs: Observations) -> tuple[_Kept | None, np.ndarray]:
        """The kept history with the most readings that are all in `obs`, and the order of
        `obs` that puts them first (in the kept order; the rest keep their order). The
        likelihood is a product over readings, so the order is free: a centralised history
        continues from its prefix, and a gossip robot whose history gained older readings
        from a neighbour continues from its own last posterior (or a neighbour's)."""
        rows: dict[bytes, list[int]] = {}
        xd = np.column_stack([obs.x, obs.d])
        for i, r in enumerate(xd):
            rows.setdefault(r.tobytes(), []).append(i)
        best, best_idx = None, None
        for kept in reversed(self._kept.values()):  # the most recent first among equals
            o, m = kept.obs, len(kept.obs)
            # an empty history is in every history: never continue from it, so a call's
            # result never depends on calls for other trials made in this process
            if not (1 <= m <= len(obs) and o.sigma == obs.sigma):
                continue
            if best is not None and m <= len(best.obs):
                continue
            free = {k: list(v) for k, v in rows.items()}
            idx = []
            for r in np.column_stack([o.x, o.d]):
                got = free.get(r.tobytes())
                if not got:
                    break
                idx.append(got.pop(0))
            else:
                best, best_idx = kept, idx
        if best is None:
            return None, np.arange(len(obs))
        used = np.zeros(len(obs), dtype=bool)
        used[best_idx] = True
        return best, np.concatenate([np.asarray(best_idx, int), np.flatnonzero(~used)])

    def update(self, scenario, obs: Observations, rng: np.random.Generator) -> SMCState:
        """The posterior given `obs`, continuing from the largest kept history within it."""
        eng = self.engine(scenario)
        base, order = self._base(obs)
        if base is not None and not np.array_equal(order, np.arange(len(obs))):
            obs = Observations(obs.x[order], obs.d[order], obs.sigma)
        m0 = 0 if base is None else len(base.obs)
        new = eng.responses.table(obs.x[m0:])  # raises for sensors outside Omega: nothing kept
        table = new if base is None else np.concatenate([base.table, new], axis=2)
        restarts = 0 if base is None else base.state.restarts
        if eng.cfg.jumps:
            pops = None
            if base is not None:
                pops = copy.deepcopy(base.state.pops)
                if not eng.assimilate_joint(
                    pops, table, obs.d, m0, obs.sigma, rng, eng.cfg.max_bridge_stages
                ):
                    pops = None
                    restarts += 1
            if pops is None:
                pops = [eng.prior_population(n, rng) for n in eng.counts]
                eng.assimilate_joint(pops, table, obs.d, 0, obs.sigma, rng)
            return self._keep(eng, obs, table, pops, restarts)
        pops = []
        for q, n in enumerate(eng.counts):
            pop = None
            if base is not None:
                pop = copy.deepcopy(base.state.pops[q])
                if not eng.assimilate(
                    pop, table, obs.d, m0, obs.sigma, rng, eng.cfg.max_bridge_stages
                ):
                    pop = None
                    restarts += 1
            if pop is None:
                pop = eng.prior_population(n, rng)
                eng.assimilate(pop, table, obs.d, 0, obs.sigma, rng)
            pops.append(pop)
        return self._keep(eng, obs, table, pops, restarts)

    def _keep(self, eng, obs, table, pops, restarts) -> SMCState:
        state = SMCState(eng, pops, len(obs), restarts)
        key = _key(obs)
        self._kept[key] = _Kept(obs, table, state)
        self._kept.move_to_end(key)
        while len(self._kept) > self.config.cache:
            self._kept.popitem(last=False)
        return state

    def sample(
        self,
        surrogate,
        obs: Observations,
        n_source: int,
        n_field: int,
        rng: np.random.Generator,
    ) -> PosteriorSamples:
        """`PosteriorSamples(source (S, n), field (S, 1, n))`: S exact joint draws."""
        self.check(surrogate)
        check_request(surrogate, obs, n_source, n_field)
        state = self.update(surrogate.scenario, obs, rng)
        eng = state.engine
        ns, flow, c, b = state.draw(int(n_source), rng)
        source = eng.responses.sources(c, b)
        fields = eng.responses.fields(source, flow)
        info = {
            "posterior": state,
            "p_n": state.p_n,
            "log_evidence": state.log_evidence,
            "flow_probs": state.flow_probs(),
            "ess": np.array([p.ess for p in state.pops]),
            "accept": np.array([p.accept for p in state.pops]),
            "stages": int(sum(p.stages for p in state.pops)),
            "restarts": int(state.restarts),
            "n": ns,
            "flow": flow,
        }
        return PosteriorSamples(source, fields[:, None, :], float(obs.sigma), info=info)
