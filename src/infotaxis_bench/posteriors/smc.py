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

Modules: the options and memory estimate in `smc_config.py`, the proposals in
`smc_proposals.py`, the populations and the sampler in `smc_engine.py`; this module is the
posterior (kept histories, draws, `info`). The forward map and the generative model are in
`models/`.

Size: the posterior's public face (`SMCPosterior`) with the closed loop's kept histories and
compact table (`_Columns`), which it alone manages; the engine, moves and configuration are
`smc_engine.py`, `smc_proposals.py` and `smc_config.py`.
"""

from __future__ import annotations

import copy
import weakref
from collections import OrderedDict
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import UserInputError
from ..sensing import Observations
from .base import POSTERIORS, Posterior, PosteriorSamples, check_request
from .smc_config import (  # noqa: F401 - the options and estimate, importable from here
    KERNELS,
    MEMORY_LIMIT,
    SMCConfig,
    check_memory,
    memory_estimate,
)
from .smc_engine import Population, SMCEngine, SMCState  # noqa: F401
from .smc_learned import LearnedSMCEngine, LearnedState, is_learned_forward
from .smc_learned import noise as learned_noise
from .smc_learned import temper as learned_temper
from .smc_learned import update as learned_update

#: engines of this process by (mesh, scenario, configuration); the oldest is dropped first
_ENGINES: dict[tuple, SMCEngine] = {}
_MAX_ENGINES = 4


def _key(obs: Observations) -> bytes:
    return obs.x.tobytes() + obs.d.tobytes() + np.float64(obs.sigma).tobytes()


def _rebuild_thawed(eng: SMCEngine, pops: list[Population], table, obs, rng) -> int:
    """Rebuild from the prior, in place, every frozen population whose count's posterior mass
    among `pops` is `eng.cfg.freeze` or more (its particles, degenerate after the importance
    steps, no longer carry a negligible count); returns how many were rebuilt."""
    p_n = SMCState(eng, pops, len(obs), 0).p_n
    rebuilt = 0
    for q, pop in enumerate(pops):
        if pop.frozen and p_n[pop.n - 1] >= eng.cfg.freeze:
            pops[q] = eng.prior_population(pop.n, rng)
            eng.assimilate(pops[q], table, obs.d, 0, obs.sigma, rng)
            rebuilt += 1
    return rebuilt


class _Call:
    """One `ResponseMap.table` call that wrote columns: sensors `x` (the chain's sensors
    `start:start + len(x)`) and the tabulated flows `js`, in that order. Calling it again
    gives the same floats (the columns of a flow round differently when computed with other
    flows or sensors, so a column is only ever recomputed by the call that made it)."""

    __slots__ = ("x", "start", "js", "row")

    def __init__(self, x: np.ndarray, start: int, js: np.ndarray) -> None:
        self.x, self.start, self.js = np.array(x), int(start), np.array(js)
        self.row = {int(j): q for q, j in enumerate(self.js)}


def _cut(segs: tuple, a: int) -> tuple:
    """The segments `(s0, s1, call)` of a flow's columns cut to its first `a` columns."""
    return tuple((s0, min(s1, a), c) for s0, s1, c in segs if s0 < a)


def _replay(responses, j: int, segs: tuple, out: np.ndarray, made: dict) -> None:
    """Flow `j`'s columns `out (L, a)` recomputed by the calls that made them (`made`: the
    calls' tables of this replay, by identity)."""
    for s0, s1, c in segs:
        t = made.get(id(c))
        if t is None:
            t = made[id(c)] = (c, responses.table(c.x, flows=c.js))
        out[:, s0:s1] = t[1][c.row[j], :, s0 - c.start : s1 - c.start]


class _Columns:
    """A response table's sensor columns in a growable float32 buffer `(F, L, capacity)`,
    shared by the kept histories that continue one another: a history of `m` readings reads
    the view `[:, :, :m]`, and an update appends its new sensors in place when the buffer is
    filled exactly to its base's `m` and has room (a closed loop's histories then hold one
    table, not one each, and an update copies nothing). A branch (an update of an older
    history, or of another robot's) gets a buffer of its own. The slack is a quarter of the
    columns, at least 8.

    Columns on demand: flow `j`'s columns are computed for its first `done[j]` sensors only;
    `ensure` computes the rest for the flows a sweep is about to read (`SMCConfig.on_demand`).
    A column's values depend only on its sensor and flow, so filling a lagging flow's columns
    below `filled` never changes what another history of the buffer reads.

    Memory: a buffer's pages are only resident where written (it is allocated zeroed, lazily
    by the system), and a flow's columns are one contiguous block. When an on-demand buffer
    grows, only the flows complete for the base (the ones its last update read) are copied;
    the others keep their first `p` columns in `prefix (F, L, p)`, a compact copy made at the
    chain's first growth of the columns every flow had then (the call from the prior computes
    them all), and are marked `in_buf[j] = False` with `done[j] = p`. The likelihood bound of
    a flow proposal reads those from the prefix; `ensure` copies them back into the buffer
    before it computes the rest. A closed loop's table then holds the prefix and the few
    flows the posterior still visits, not every flow at every sensor.

    Released buffers: every flow's columns remember the `_Call`s that made them (`seg`, and
    `pseg` for the prefix), so a buffer can give its arrays back (`release`) and get the same
    floats again by calling those again (`restore`, on its next use). The process keeps the
    buffers it used last resident, up to `budget` bytes besides the call's own
    (`_hold`): an older history of a closed loop, or a finished trial's, is then held by its
    particles only, and continuing from it (a branch, rare) recomputes its columns."""

    #: False: a grown buffer carries every flow, as before 2026-12-18 (the side-by-side
    #: benchmark, `bench_smc.py --part columns`)
    compact = True
    #: bytes of resident buffers the process keeps besides the one of the call in progress,
    #: the most recently used first (None: every buffer stays resident, as before 2026-12-25)
    budget: int | None = 48 * 2**20

    def __init__(self, F: int, L: int, capacity: int) -> None:
        self.buf = np.zeros((F, L, capacity), dtype=np.float32)
        self.x = np.zeros((capacity, 2))
        self.done = np.zeros(F, dtype=np.int64)
        self.in_buf = np.ones(F, dtype=bool)  # False: the flow's `done` columns are in prefix
        self.prefix = np.zeros((F, L, 0), dtype=np.float32)  # C-contiguous, `p` columns read
        self.p = 0
        self.filled = 0
        self.computed = 0  # (flow, sensor) columns computed into this buffer
        self.seg: list[tuple] = [()] * F  # the calls that made each flow's buffer columns
        self.pseg: list[tuple] = [()] * F  # ... and its prefix columns
        self.shape = (F, L, capacity)
        self.width = 0  # the prefix's columns (`p` can be fewer)
        self.responses = None  # the map that computed the columns (`restore` calls it)

    @classmethod
    def build(cls, responses, x, base: tuple[_Columns, int] | None = None, lazy: bool = False):
        """The columns of `base`'s first `m` sensors followed by those of sensors `x`, and
        the new count (in `base`'s buffer when it can grow there). With `lazy`, the new
        sensors are only registered (their columns come with `ensure`), and a grown buffer
        carries only the flows complete for the base (the others through the prefix)."""
        x = np.asarray(x, dtype=float).reshape(-1, 2)
        F, L, k = responses.n_flows, len(responses.lattice), len(x)
        cols, m0 = base if base is not None else (None, 0)
        m = m0 + k
        if k:
            responses.domain.interpolation_matrix(x)  # raises for points outside Omega
        if cols is not None:
            cols.restore()
        if cols is None or cols.filled != m0 or cols.shape[2] < m:
            grown = cls(F, L, m + max(8, m // 4))
            grown.responses = responses
            if cols is not None:
                grown.x[:m0] = cols.x[:m0]
                cols._carry(grown, m0, lazy)
            cols = grown
        # registered only past every history that reads this buffer (filled == m0)
        cols.x[m0:m] = x
        cols.filled = m
        if not lazy:
            cols.ensure(responses, np.arange(F), m)
        return cols, m

    def _carry(self, grown: _Columns, m0: int, lazy: bool) -> None:
        """Copy into `grown` what a history of this buffer's first `m0` sensors reads: every
        flow's columns, or with `lazy` those of the flows complete to `m0` and the prefix
        (made here from the columns every flow has, if there is none yet)."""
        done = np.minimum(self.done, m0)
        if not (lazy and self.compact):
            keep = np.flatnonzero(self.in_buf)
            grown.buf[keep, :, :m0] = self.buf[keep, :, :m0]
            grown.done[keep] = done[keep]
            for j in keep:
                grown.seg[j] = _cut(self.seg[j], m0)
            out = ~self.in_buf  # an eager update after lazy ones: the prefix stays
            grown.prefix, grown.p = self.prefix, min(self.p, m0)
            grown.pseg, grown.width = self.pseg, self.width
            grown.done[out], grown.in_buf[out] = np.minimum(done[out], grown.p), False
            return
        if self.prefix.shape[2] or not self.in_buf.all():
            grown.prefix, grown.p = self.prefix, min(self.p, m0)
            grown.pseg, grown.width = self.pseg, self.width
        else:
            p = int(done.min())
            grown.prefix, grown.p = np.ascontiguousarray(self.buf[:, :, :p]), p
            grown.pseg, grown.width = [_cut(s, p) for s in self.seg], p
        live = np.flatnonzero(self.in_buf & (done == m0))
        grown.buf[live, :, :m0] = self.buf[live, :, :m0]
        for j in live:
            grown.seg[j] = _cut(self.seg[j], m0)
        grown.done[:] = grown.p
        grown.done[live] = m0
        grown.in_buf[:] = False
        grown.in_buf[live] = True

    def ensure(self, responses, flows, m: int) -> None:
        """Compute the missing columns `done[j]:m` of the tabulated flows `flows` (indices),
        the flows that lag by the same sensors in one call (a flow kept in the prefix first
        gets its prefix columns back in the buffer)."""
        self.restore()
        flows = np.unique(np.asarray(flows, dtype=np.int64))
        flows = flows[(self.done[flows] < m) | ~self.in_buf[flows]]
        back = flows[~self.in_buf[flows]]
        if len(back):
            self.buf[back, :, : self.p] = self.prefix[back, :, : self.p]  # done[back] == p
            self.in_buf[back] = True
            for j in back:
                self.seg[j] = _cut(self.pseg[j], self.p)
        flows = flows[self.done[flows] < m]
        for start in np.unique(self.done[flows]):
            js = flows[self.done[flows] == start]
            if js[-1] - js[0] + 1 == len(js):  # a run of flows: written in place
                responses.table(
                    self.x[start:m], flows=js, out=self.buf[js[0] : js[-1] + 1, :, start:m]
                )
            else:
                self.buf[js, :, start:m] = responses.table(self.x[start:m], flows=js)
            call = _Call(self.x[start:m], start, js)
            for j in js:
                self.seg[j] = self.seg[j] + ((int(start), m, call),)
            self.done[js] = m
            self.computed += len(js) * (m - start)

    def view(self, m: int) -> np.ndarray:
        self.restore()
        return self.buf[:, :, :m]

    def columns(self, j: int, a: int) -> np.ndarray:
        """Flow `j`'s first `a <= done[j]` columns `(L, a)`, from the buffer or the prefix."""
        self.restore()
        return self.buf[j, :, :a] if self.in_buf[j] else self.prefix[j, :, :a]

    def nbytes(self) -> int:
        """Bytes of the columns held: the buffer's flows (each written block is resident)
        and the prefix (nothing once released)."""
        if self.buf is None:
            return 0
        L, cap = self.buf.shape[1:]
        return int(self.in_buf.sum()) * L * cap * 4 + self.prefix.nbytes

    def release(self) -> None:
        """Give the arrays back; `restore` recomputes them (`seg`, `pseg`)."""
        if self.buf is not None and self.responses is not None:
            self.buf = self.prefix = None

    def restore(self) -> None:
        """The arrays of a released buffer, recomputed by the calls that made them: the same
        floats (a no-op for a resident one)."""
        if self.buf is not None:
            return
        F, L, cap = self.shape
        rm, made = self.responses, {}
        self.buf = np.zeros((F, L, cap), dtype=np.float32)
        self.prefix = np.zeros((F, L, self.width), dtype=np.float32)
        for j in range(F):
            if self.in_buf[j] and self.done[j]:
                _replay(rm, j, self.seg[j], self.buf[j, :, : self.done[j]], made)
            if self.width:
                _replay(rm, j, self.pseg[j], self.prefix[j], made)
        self.restored += 1

    restored = 0  # times this buffer was recomputed after a release


#: the process's resident column buffers, the most recently used last (`_Columns.budget`)
_RESIDENT: OrderedDict[int, weakref.ref] = OrderedDict()


def _hold(cols: _Columns) -> None:
    """Mark `cols` as the buffer in use and release the least recently used others past
    `_Columns.budget` bytes."""
    _RESIDENT.pop(id(cols), None)
    _RESIDENT[id(cols)] = weakref.ref(cols)
    budget = _Columns.budget
    if budget is None:
        return
    held = 0
    for key in reversed(list(_RESIDENT)):
        other = _RESIDENT[key]()
        if other is None or other.buf is None:
            del _RESIDENT[key]
            continue
        if other is cols:
            continue
        held += other.nbytes()
        if held > budget:
            other.release()
            del _RESIDENT[key]


@dataclass
class _Kept:
    obs: Observations
    columns: _Columns
    state: SMCState

    @property
    def table(self) -> np.ndarray:
        return self.columns.view(len(self.obs))


@POSTERIORS.register("smc")
class SMCPosterior(Posterior):
    """Tempered SMC on the exact-physics model (surrogate 'exact') or through a CNWF's learned
    forward map (`cnwf@smc`, `smc_learned.py`); options as `SMCConfig`."""

    name = "smc"

    Config = SMCConfig

    def __init__(self, config=None, **options) -> None:
        super().__init__(config, **options)
        self._engines: dict[tuple, SMCEngine] = {}
        self._kept: OrderedDict[bytes, _Kept] = OrderedDict()

    def check(self, surrogate) -> None:
        from ..models.exact import ExactPhysicsModel

        if not (isinstance(surrogate, ExactPhysicsModel) or is_learned_forward(surrogate)):
            name = getattr(surrogate, "name", type(surrogate).__name__)
            raise UserInputError(
                f"posterior 'smc' needs the exact-physics surrogate ('exact') or a learned "
                f"forward model ('cnwf'), got {name!r}"
            )
        if self.config.temper != 1 and not is_learned_forward(surrogate):
            raise UserInputError(
                f"smc: temper={self.config.temper!r} tempers a learned forward map's likelihood "
                "(cnwf@smc); the exact-physics posterior is calibrated as it is: leave temper "
                "at 1"
            )
        check_memory(surrogate.scenario, self.config)

    def engine(self, scenario, learned: bool = False) -> SMCEngine:
        """The engine for `scenario` under this configuration, shared by every SMC posterior
        of the process with the same configuration (its factorisations and tables are the
        bulk of the memory: a study with three SMC arms holds them once); `learned`: the
        engine of a learned forward map (`smc_learned.py`)."""
        key = (scenario.domain.hash, repr(scenario.describe()), repr(asdict(self.config)), learned)
        eng = self._engines.get(key) or _ENGINES.get(key)
        if eng is None:
            eng = (LearnedSMCEngine if learned else SMCEngine)(scenario, self.config)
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
        # raises for sensors outside Omega before anything is written: nothing kept. An
        # update's new columns come on demand (the flows its sweeps read); a call from the
        # prior reads every flow, so it computes them all
        lazy = base is not None and eng.fast and eng.cfg.on_demand
        columns, _ = _Columns.build(
            eng.responses, obs.x[m0:], None if base is None else (base.columns, m0), lazy
        )
        _hold(columns)  # the process's other buffers past the budget are released
        table = columns.view(len(obs))
        eng._cols = columns if lazy else None
        try:
            return self._assimilate(eng, obs, base, m0, columns, table, rng)
        finally:
            eng._cols = None

    def _assimilate(self, eng, obs, base, m0, columns, table, rng) -> SMCState:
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
            return self._keep(eng, obs, columns, pops, restarts)
        # counts whose posterior mass was negligible are reweighted without sweeps; one that
        # regains mass is then rebuilt from the prior (`SMCConfig.freeze`)
        cut = eng.cfg.freeze
        p_old = base.state.p_n if base is not None and cut > 0 else None
        pops = []
        for q, n in enumerate(eng.counts):
            pop = None
            if base is not None:
                pop = copy.deepcopy(base.state.pops[q])
                moves = p_old is None or p_old[n - 1] >= cut
                if not eng.assimilate(
                    pop, table, obs.d, m0, obs.sigma, rng, eng.cfg.max_bridge_stages, moves
                ):
                    pop = None
                    restarts += 1
            if pop is None:
                pop = eng.prior_population(n, rng)
                eng.assimilate(pop, table, obs.d, 0, obs.sigma, rng)
            pops.append(pop)
        if p_old is not None:
            restarts += _rebuild_thawed(eng, pops, table, obs, rng)
        return self._keep(eng, obs, columns, pops, restarts)

    def _keep(self, eng, obs, columns, pops, restarts) -> SMCState:
        state = SMCState(eng, pops, len(obs), restarts)
        key = _key(obs)
        self._kept[key] = _Kept(obs, columns, state)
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
        sigma = obs.sigma
        if is_learned_forward(surrogate):
            sc = surrogate.scenario
            tau, shape = learned_noise(self, surrogate, sc, len(obs))
            kappa = learned_temper(self, surrogate, sc, len(obs))
            state = learned_update(
                self.engine(sc, learned=True), surrogate, obs, tau, rng, shape, kappa=kappa
            )
            sigma = float(np.sqrt(obs.sigma**2 + tau**2))
        else:
            state = self.update(surrogate.scenario, obs, rng)
        eng = state.engine
        ns, flow, c, b = state.draw(int(n_source), rng)
        source = eng.responses.sources(c, b)
        if isinstance(state, LearnedState):
            fields = state.forward(source)
        else:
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
            "frozen": np.array([p.frozen for p in state.pops]),
            "n": ns,
            "flow": flow,
        }
        if isinstance(state, LearnedState):
            info["tau"] = float(np.sqrt(max(sigma**2 - obs.sigma**2, 0.0)))
            info["temper"] = kappa
            if shape is not None:
                info["tau_length"], info["tau_share"] = shape
        return PosteriorSamples(source, fields[:, None, :], sigma, info=info)
