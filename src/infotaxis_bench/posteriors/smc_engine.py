"""The `smc` sampler's engine: populations (`Population`, `SMCState`), tempering from the
prior or from a kept history, and the MCMC sweeps (numpy reference and compiled kernels) for
one scenario; the method is described in `posteriors/smc.py`.

Size: the engine's tempering, resampling, jumps and sweeps share the populations' private
state (steps, acceptance records, kernel densities); splitting them would pass that state
around explicitly without making any part usable alone."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.special import logsumexp

from ..errors import UserInputError
from .base import _systematic
from .smc_config import _MOVES, TARGET_ACCEPT, SMCConfig, check_memory
from .smc_proposals import (
    P_JUMP_KDE,
    P_KDE,
    P_WALK,
    _builtin_region,
    _c2,
    _CentreProposal,
    _FlowProposal,
    _insert,
    _remove,
)


def _c3(c) -> np.ndarray:
    """Centres `(N, K, 2)` as a C-contiguous float64 array (the compiled kernels' layout)."""
    return np.ascontiguousarray(c, dtype=float)


#: the proposal mixture's weights (random walk, kernel density) for the compiled sweeps
_MIX = np.array([P_WALK, P_KDE])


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
    frozen: bool = False  # the last update reweighted it without moves (`SMCConfig.freeze`)
    # normalised log weights of weighted particles (`SMCConfig.reweight_ess`); None: equal
    logw: np.ndarray | None = None

    def weights(self) -> np.ndarray:
        """The particles' normalised weights `(N,)` (equal unless kept weighted)."""
        N = len(self.flow)
        return np.full(N, 1.0 / N) if self.logw is None else np.exp(self.logw)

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
        eng = self.engine
        rm, dom, out = eng.responses, eng.domain, np.zeros(eng.domain.n)
        if eng.fast:
            from ..models.table_kernels import mean_bumps
        for p, w in zip(self.pops, self._weights, strict=True):
            if w <= 1e-10:
                continue
            # weighted particles: each one's simplex weights scaled by N times its weight
            beta = p.beta() if p.logw is None else p.beta() * (len(p.flow) * p.weights())[:, None]
            if eng.fast:
                out += w * mean_bumps(
                    _c3(p.centres), beta, dom.points, dom.weights, float(rm.width)
                )
            else:
                out += w * rm.sources(p.centres, beta).mean(0)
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
            np.add.at(out, fi.ravel(), (w * p.weights()[:, None] * fw).ravel())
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
            if p.logw is None:
                j = rng.choice(len(p.flow), size=len(sel), replace=len(sel) > len(p.flow))
            else:  # weighted particles: drawn by weight
                j = rng.choice(len(p.flow), size=len(sel), p=p.weights())
            flow[sel] = p.flow[j]
            c[sel, : p.n] = p.centres[j]
            c[sel, p.n :] = p.centres[j, :1]  # absent sources: weight 0
            b[sel, : p.n] = p.beta()[j]
        return np.array([self.pops[k].n for k in ks]), flow, c, b


#: glibc's mmap threshold set by the first engine of a process: allocations of this size or
#: more are mapped and go back to the system when freed. glibc otherwise raises the threshold
#: after each large free (up to 32 MiB), so the tables' and products' large temporaries are
#: then served from the heap and their pages stay with the process. Results do not depend on
#: it (where an array lies); None leaves the allocator alone.
MMAP_THRESHOLD: int | None = 2**20
_MALLOPT = {"done": False}


def _set_mmap_threshold() -> None:
    """`mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)` once per process, on glibc only."""
    if _MALLOPT["done"] or MMAP_THRESHOLD is None:
        return
    _MALLOPT["done"] = True
    import ctypes
    import platform

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return
    try:
        ctypes.CDLL("libc.so.6").mallopt(ctypes.c_int(-3), ctypes.c_int(int(MMAP_THRESHOLD)))
    except (OSError, AttributeError):  # not glibc after all: nothing to set
        pass


class SMCEngine:
    """Response tables, the prior and the sampler for one scenario.

    `model` is the scenario's prior in numpy (`models.prior.ScenarioPrior`: the draws and
    support of the Pyro program `models.generative.GenerativeModel`, without torch)."""

    def __init__(self, scenario, cfg: SMCConfig) -> None:
        from ..models.prior import ScenarioPrior
        from ..models.responses import ResponseMap

        check_memory(scenario, cfg)  # before the tables, the factorisations, the particles
        _set_mmap_threshold()
        self.scenario, self.cfg = scenario, cfg
        self.domain = scenario.domain
        self.model = ScenarioPrior(scenario)
        product = "separable" if cfg.kernels == "numba" else "dense"
        self.responses = self._response_map(ResponseMap, product)
        self.K = scenario.max_sources
        self.fast = cfg.kernels == "numba"
        if self.fast:
            # compile (or load the cached kernels) on first use
            from ..models import kernels, proposal_kernels

            self._k, self._pk = kernels, proposal_kernels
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

    #: the compiled sweeps (`models.sweeps`) where the region allows; False drives them from
    #: numpy (the side-by-side benchmark, `bench_smc.py --part sweeps`)
    _fuse = True

    #: the kept table buffer (`smc._Columns`) of the update in progress when its columns come
    #: on demand (`SMCConfig.on_demand`), else None: every flow's columns are in the table
    _cols = None

    def _ensure(self, flows, m: int) -> None:
        """Compute, on demand, the columns at the first `m` sensors of the tabulated flows in
        the stencils of flow values `flows` (a no-op when the table is complete)."""
        if self._cols is None or not len(flows):
            return
        fi, _ = self.responses.flow_stencil(flows[np.isfinite(flows)])
        self._cols.ensure(self.responses, fi.ravel(), m)

    def _response_map(self, cls, product: str):
        """The forward map's tables (the exact FEM map of the scenario's flows)."""
        solves = "compiled" if self.cfg.kernels == "numba" else "superlu"
        return cls(self.scenario, self.cfg.spacing, self.cfg.n_angles, product, solves=solves)

    # ---- likelihood -----------------------------------------------------------------------
    def _resp(self, table, flow, centres, c0: int = 0) -> np.ndarray:
        """`(N, n, k - c0)` responses of centres `(N, n, 2)` under flows `(N,)` at the table's
        sensors `c0:`."""
        N, n, _ = centres.shape
        if self.fast:
            flat, L = self._flat(table)
            r = self._k.responses(
                flat, L, c0, table.shape[2], np.repeat(flow, n), _c2(centres), *self._geo
            )
        else:
            r = self.responses.responses(
                table[:, :, c0:], np.repeat(flow, n), centres.reshape(-1, 2)
            )
        return r.reshape(N, n, -1)

    @staticmethod
    def _flat(table) -> tuple[np.ndarray, int]:
        """The table's rows `(F * L, k')` for the kernels, which read the first `k` columns
        (`k` the readings); a prefix view `buf[:, :, :k]` of a C-contiguous float32 buffer
        (the kept histories' shared columns, `smc._Columns`) is read in place, with
        `k' >= k` its capacity."""
        F, L, k = table.shape
        buf = table.base
        if (
            table.dtype == np.float32
            and not table.flags.c_contiguous
            and isinstance(buf, np.ndarray)
            and buf.ndim == 3
            and buf.dtype == np.float32
            and buf.flags.c_contiguous
            and buf.shape[:2] == (F, L)
            and table.strides == buf.strides
            and table.ctypes.data == buf.ctypes.data
        ):
            return buf.reshape(F * L, buf.shape[2]), L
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
        return self._pk.raster_contains(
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

    def assimilate(
        self, pop: Population, table, d, m0: int, sigma: float, rng, limit=None, moves=True
    ):
        """Temper `pop` (posterior given the first `m0` readings) to the posterior given all of
        `d`; `table (F, L, m)` the responses at all sensors. Returns False (pop unusable) if
        the bridge needs more than `limit` stages. `moves=False` (a count of negligible
        posterior mass, `SMCConfig.freeze`): one importance step to the new posterior, the
        evidence's increment estimated by the particles as they are, resampled, no sweeps.
        With `SMCConfig.reweight_ess` a last stage whose ESS reaches it is kept weighted
        (`pop.logw`), not resampled or moved; a weighted `pop` enters with its weights."""
        N = len(pop.flow)
        m = len(d)
        self._ensure(pop.flow, m)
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
        pop.frozen = not moves
        keep = self.cfg.reweight_ess
        # the normalised log weights carried in (weighted particles of the last call)
        lw0 = pop.logw
        while phi < 1.0:
            dphi = self._next_step(ll_n, 1.0 - phi, lw0) if moves else 1.0
            if lw0 is None:
                logw = dphi * ll_n
                pop.log_z += float(logsumexp(logw) - np.log(N))
            else:
                logw = lw0 + dphi * ll_n
                pop.log_z += float(logsumexp(logw))  # lw0 sums to one
            phi = 1.0 if dphi >= 1.0 - phi else phi + dphi
            pop.schedule.append(phi)
            w = np.exp(logw - logw.max())
            w /= w.sum()
            pop.ess = float(1.0 / np.sum(w**2) / N)
            if moves and keep is not None and phi >= 1.0 and pop.ess >= keep:
                # the last stage's weighted particles are kept as they are (no resampling,
                # no sweeps): the next call starts from these weights
                pop.logw = logw - logsumexp(logw)
                stages += 1
                pop.stages += 1
                break
            pop.logw = lw0 = None
            idx = _systematic(w, N, rng)
            for name in ("flow", "centres", "amp", "Z", "R"):
                setattr(pop, name, getattr(pop, name)[idx])
            ll_o, ll_n = ll_o[idx], ll_n[idx]
            if moves:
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
            self._ensure(pop.flow, m)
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
        kc = _CentreProposal(pts, h, model.region, rng, self._pk if self.fast else None, 256)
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

    def _next_step(self, ll_n: np.ndarray, room: float, lw0=None) -> float:
        """The largest step <= `room` keeping the ESS of `exp(lw0 + step * ll_n)` >= `ess * N`
        (`lw0` the log weights carried in; None: equal)."""
        target = self.cfg.ess * len(ll_n)
        rel = ll_n - ll_n.max()
        w0 = 1.0 if lw0 is None else np.exp(lw0 - lw0.max())

        def ess(s):
            w = w0 * np.exp(s * rel)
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
            return _metropolis(
                rng, acc, walks, name, ll_o + phi * ll_n, ok, lo_new + phi * ln_new + log_q, walk
            )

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
        """`_move` with the compiled kernels: the same proposals and random numbers, in the
        same order. With the built-in region (`smc_proposals._builtin_region`) each sweep's
        centre and amplitude moves run as one compiled call (`models.sweeps`), and so does
        the circle's angle proposal; otherwise the moves are driven from numpy and only the
        gathers, masses, likelihoods, kernel densities and raster tests are compiled."""
        N, n = pop.amp.shape
        model, rm, K = self.model, self.responses, self._k
        flat, L = self._flat(table)
        if self._cols is not None and not np.may_share_memory(flat, self._cols.buf):
            raise RuntimeError("smc: columns on demand need the table read in place")
        geo, d, sigma = self._geo, np.ascontiguousarray(d, dtype=float), float(sigma)
        ll_o, ll_n = np.array(ll_o, dtype=float), np.array(ll_n, dtype=float)
        acc = {k: [] for k in _MOVES}
        walks = {k: [] for k in _MOVES}
        kc = _CentreProposal(pop.centres, pop.steps["centre"], model.region, rng, self._pk)
        kf = _FlowProposal(pop.flow, pop.steps["flow"], rm, rng, self._pk)
        kde_c = kc.log_kde(pop.centres.reshape(-1, 2)).reshape(N, n)
        # the flows' kernel density at the current flows, kept up to date like kde_c
        kde_f = kf.log_kde(pop.flow) if rm.continuous and self.cfg.flow is None else None
        fused = self._fuse and _builtin_region(model.region)
        for sweep in range(self.cfg.n_moves):
            if sweep:
                _adapt_steps(pop, walks)
            if fused:
                ll_o, ll_n = self._sweep_fused(
                    pop, flat, L, kc, kde_c, d, m0, sigma, phi, ll_o, ll_n, rng, acc, walks
                )
            else:
                ll_o, ll_n = self._sweep_driven(
                    pop, flat, L, kc, kde_c, d, m0, sigma, phi, ll_o, ll_n, rng, acc, walks
                )
            if self.cfg.flow is not None:
                continue
            if fused and kde_f is not None:
                f_new, log_q, kde_new = np.empty(N), np.empty(N), np.empty(N)
                kf.walk = np.empty(N, dtype=bool)
                self._sweeps.angle_propose(
                    rng, pop.flow, kf.pts, kf.step, kde_f, _MIX, f_new, log_q, kde_new, kf.walk
                )
                kf.kde_new = kde_new
            else:
                f_new, log_q = kf.propose(pop.flow, rng, kde_f)
            ok = np.isfinite(f_new)
            u = None
            cols = self._cols
            if cols is not None and (np.any(cols.done < len(d)) or not cols.in_buf.all()):
                # columns on demand: the acceptance's uniforms first (the same stream
                # position as in `accept`), then the proposals whose likelihood bound is not
                # refused get their flows' columns; the others are refused as the full
                # likelihood would refuse them (the decision is the same, draw for draw)
                u = rng.random(N)
                lo_b, ln_b = K.flow_bound(
                    flat, L, f_new, ok, pop.centres, pop.amp, pop.Z, d, m0, sigma, cols.done,
                    cols.in_buf, cols.prefix.reshape(cols.prefix.shape[0] * L, cols.prefix.shape[2]),
                    *geo,
                )  # fmt: skip
                bound = lo_b + phi * ln_b + log_q - (ll_o + phi * ll_n)
                ok &= np.log(u) < bound + 1e-9 * (1.0 + np.abs(bound))
                self._ensure(f_new[ok], len(d))
            R_new, lo, ln = K.flow_move(
                flat, L, f_new, ok, pop.centres, pop.amp, pop.Z, d, m0, sigma, *geo
            )
            cur = ll_o + phi * ll_n
            a = _metropolis(rng, acc, walks, "flow", cur, ok, lo + phi * ln + log_q, kf.walk, u)
            pop.flow[a], pop.R[a] = f_new[a], R_new[a]
            if kde_f is not None:
                kde_f[a] = kf.kde_new[a]
            ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
        pop.accept = tuple(float(np.mean(acc[k])) if acc[k] else np.nan for k in _MOVES)
        return ll_o, ll_n

    @cached_property
    def _sweeps(self):
        from ..models import sweeps  # compiles (or loads the cached kernels) on first use

        return sweeps

    def _sweep_fused(self, pop, flat, L, kc, kde_c, d, m0, sigma, phi, ll_o, ll_n, rng, acc, walks):
        """One sweep's centre and amplitude moves as one compiled call, in place."""
        n = pop.n
        region, rm = self.model.region, self.responses
        lo_a, hi_a = self.scenario.amplitude_range
        rates, walk_rates = np.empty(n + 1), np.empty(n + 1)
        done = self._sweeps.centre_amp_sweep(
            rng, flat, L, rm.mass_table, pop.flow, pop.centres, pop.amp, pop.Z, pop.R, kde_c,
            kc.pts, kc.h, float(pop.steps["centre"]), float(pop.steps["amplitude"]), _MIX,
            kc.log_u, float(lo_a), float(hi_a), region._raster, region.lo, region.hi,
            float(region.step), float(region.width), d, m0, sigma, float(phi), ll_o, ll_n,
            *self._geo, rates, walk_rates,
        )  # fmt: skip
        if not done:
            raise UserInputError(f"no admissible source centres (width {region.width} too large)")
        acc["centre"] += rates[:n].tolist()
        walks["centre"] += walk_rates[:n].tolist()
        acc["amplitude"].append(float(rates[n]))
        walks["amplitude"].append(float(walk_rates[n]))
        return ll_o, ll_n

    def _sweep_driven(
        self, pop, flat, L, kc, kde_c, d, m0, sigma, phi, ll_o, ll_n, rng, acc, walks
    ):
        """`_sweep_fused` driven from numpy (a region whose test is not the built-in raster)."""
        N, n = pop.amp.shape
        K, rm = self._k, self.responses
        lo_a, hi_a = self.scenario.amplitude_range
        for k in range(n):
            c_k, log_q, kde_k = kc.propose(pop.centres[:, k], kde_c[:, k], pop.steps["centre"], rng)
            ok = self._contains(c_k)
            r_k, z_k, lo, ln = K.centre_move(
                flat, L, rm.mass_table, pop.flow, c_k, ok, k, pop.amp, pop.Z, pop.R,
                d, m0, sigma, *self._geo,
            )  # fmt: skip
            prop = lo + phi * ln + log_q
            a = _metropolis(rng, acc, walks, "centre", ll_o + phi * ll_n, ok, prop, kc.walk)
            pop.centres[a, k], pop.R[a, k], pop.Z[a, k] = c_k[a], r_k[a], z_k[a]
            kde_c[a, k] = kde_k[a]
            ll_o, ll_n = np.where(a, lo, ll_o), np.where(a, ln, ll_n)
        a_new = pop.amp + pop.steps["amplitude"] * rng.standard_normal((N, n))
        ok = self._contains(pop.centres.reshape(-1, 2)).reshape(N, n).all(1)
        ok &= np.all((a_new >= lo_a) & (a_new <= hi_a), axis=1)
        lo, ln = K.loglik(a_new, pop.Z, pop.R, d, m0, sigma)
        a = _metropolis(rng, acc, walks, "amplitude", ll_o + phi * ll_n, ok, lo + phi * ln)
        pop.amp[a] = a_new[a]
        return np.where(a, lo, ll_o), np.where(a, ln, ll_n)


def _metropolis(rng, acc, walks, name, cur, ok, prop, walk=None, u=None) -> np.ndarray:
    """Metropolis-Hastings acceptance `(N,)` of proposals with tempered log target plus log
    proposal ratio `prop` (refused where not `ok`) against the current `cur`, by uniforms `u`
    (drawn here if not given); records the move's acceptance in `acc[name]` and, for the step
    adaptation, the random walk's own rate in `walks[name]` (the other proposals' rate says
    nothing about its scale)."""
    prop = np.where(ok, prop, -np.inf)
    a = np.log(rng.random(len(cur)) if u is None else u) < prop - cur
    acc[name].append(a.mean())
    walks[name].append(a.mean() if walk is None else a[walk].mean() if walk.any() else np.nan)
    return a


def _adapt_steps(pop: Population, walks: dict) -> None:
    """Adapt the walks' steps to the population's acceptance in the last sweep
    (population-level adaptation, Beskos, Jasra, Kantas & Thiery 2016), then clear the record."""
    for key in _MOVES:
        r = np.nanmean(walks[key]) if np.any(np.isfinite(walks[key])) else np.nan
        if np.isfinite(r):
            f = np.exp(2.0 * (r - TARGET_ACCEPT))
            pop.steps[key] = float(np.clip(pop.steps[key] * f, 1e-4, 10))
        walks[key].clear()
