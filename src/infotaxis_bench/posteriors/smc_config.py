"""The `smc` posterior's options (`SMCConfig`) and the memory they need, estimated from the
mesh, the lattice and the options before anything is allocated (`check_memory`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError

TARGET_ACCEPT = 0.3
#: implementations of the sweeps: compiled (the default) and the numpy reference
KERNELS = ("numba", "numpy")
_MOVES = ("centre", "amplitude", "flow")
#: models of a learned map's discrepancy (`cnwf@smc`)
DISCREPANCIES = ("white", "correlated")


def check_temper(temper) -> None:
    if temper == "fit":
        return
    if (
        isinstance(temper, bool)
        or not isinstance(temper, int | float)
        or not (temper >= 1 and temper <= 1e6)
    ):
        raise UserInputError(
            f'smc: temper must be "fit" or a number in [1, 1e6] (the factor on the learned '
            f"map's noise covariance; 1 leaves the likelihood as it is), got {temper!r}"
        )


def check_tau(tau) -> None:
    if tau == "fit":
        return
    if isinstance(tau, bool) or not isinstance(tau, int | float) or not (tau >= 0 and tau < 1e3):
        raise UserInputError(
            f'smc: tau must be "fit" or a number >= 0 (the model discrepancy of a learned '
            f"forward map, in field units), got {tau!r}"
        )


#: the most MCMC work an update may ask for: `n_moves` sweeps per stage, `max_bridge_stages`
#: stages (the defaults are 4 and 60; beyond these an update takes hours)
MAX_SWEEPS = {"n_moves": 1000, "max_bridge_stages": 10_000}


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
    `p(n | D)` is then the share of particles of each count. `tau`: with a learned forward
    map (`cnwf@smc`, `posteriors/smc_learned.py`) the model-discrepancy noise added to the
    sensor noise, `"fit"` (per sensor count, on validation instances) or a number; unused
    with the exact surrogate. `freeze`: in an update (a kept history continued with new
    readings; fixed counts only), a count whose posterior mass `p(n | D)` was below it is
    reweighted to the new readings in one importance step, without the MCMC sweeps that cost
    the time, and its evidence is that step's estimate; a frozen count whose mass comes back
    to `freeze` or above is rebuilt from the prior in the same call (counted in `restarts`).
    The posterior's draws, mean and flows move by at most that mass; 0 turns it off.
    `on_demand` (compiled kernels): an update computes its new sensors' table columns only
    for the flows its sweeps read, and a flow proposal is first judged by an upper bound of
    its likelihood that needs no missing column; the draws are those of the complete table,
    draw for draw (`smc._Columns`). `discrepancy` (with a learned map): `"white"`, the
    discrepancy independent per reading with the fitted or given `tau`; `"correlated"`, a
    Gaussian discrepancy correlated between sensors (a squared-exponential kernel plus an
    independent part, its sd, length and share fitted per sensor count by maximum likelihood
    on the validation residuals), the likelihood then the full Gaussian one
    (`smc_learned.whiten`); None (the default since 2026-12-18): `"correlated"` when `tau`
    is fitted, `"white"` when it is given. `reweight_ess` (fixed counts only): None (the
    default) resamples and moves the particles at every tempering stage; a number t in
    [`ess`, 1] keeps the last stage of a call as weighted particles, without resampling or
    sweeps, when their ESS is t or above (the resample-move of Chopin 2002 for sequential
    data): an update whose readings barely move the posterior then costs one reweighting,
    and the next update starts from the weights. `temper` (with a learned map only): the
    factor kappa >= 1 on the noise covariance of the learned map's likelihood (its
    likelihood raised to 1 / kappa, a generalised posterior's learning rate); 1 (the
    default) leaves it as it is, a number fixes it, `"fit"` chooses it per sensor count so
    that the central 90 % intervals of the sources' centre of mass cover the truth 90 % of
    the time on validation instances (`smc_learned.fit_temper`)."""

    @property
    def discrepancy_model(self) -> str:
        """The discrepancy model in use (`discrepancy`, or its default for `tau`)."""
        if self.discrepancy is not None:
            return self.discrepancy
        return "correlated" if self.tau == "fit" else "white"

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
    tau: object = "fit"
    freeze: float = 1e-8
    on_demand: bool = True
    discrepancy: str | None = None
    reweight_ess: float | None = None
    temper: object = 1.0

    def __post_init__(self) -> None:
        check_tau(self.tau)
        check_temper(self.temper)
        if self.discrepancy is not None and self.discrepancy not in DISCREPANCIES:
            raise UserInputError(
                f"smc: discrepancy must be one of {', '.join(DISCREPANCIES)}, got "
                f"{self.discrepancy!r}"
            )
        if self.discrepancy == "correlated" and self.tau != "fit":
            raise UserInputError(
                'smc: discrepancy="correlated" fits its own tau, length and share; give '
                f'tau="fit" (the default), got tau={self.tau!r}'
            )
        if not isinstance(self.on_demand, bool | np.bool_):
            raise UserInputError(f"smc: on_demand must be true or false, got {self.on_demand!r}")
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
        for name, most in MAX_SWEEPS.items():  # time, not memory: checked here, not estimated
            v = getattr(self, name)
            if v > most:
                raise UserInputError(
                    f"smc: {name} must be at most {most:,}, got {v:,} (each is a pass of MCMC "
                    "sweeps over every particle, per update)"
                )
        f = self.freeze
        if isinstance(f, bool) or not isinstance(f, int | float) or not 0 <= f < 0.5:
            raise UserInputError(
                f"smc: freeze must be a number in [0, 0.5) (a posterior mass of a source "
                f"count; 0 turns it off), got {f!r}"
            )
        if self.n_particles < 8:
            raise UserInputError(f"smc: n_particles must be >= 8, got {self.n_particles}")
        if not 0 < self.ess < 1:
            raise UserInputError(f"smc: ess must be in (0, 1), got {self.ess}")
        t = self.reweight_ess
        if t is not None and (
            isinstance(t, bool) or not isinstance(t, int | float) or not self.ess <= t <= 1
        ):
            raise UserInputError(
                f"smc: reweight_ess must be None (resample at every stage) or a number in "
                f"[ess, 1] = [{self.ess}, 1] (the ESS at which a call's last stage keeps its "
                f"weights), got {t!r}"
            )
        if t is not None and self.jumps:
            raise UserInputError(
                "smc: reweight_ess needs fixed counts (jumps=False): the joint population "
                "resamples across counts at every stage"
            )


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
    # the kept histories, the call's own, and a branch's new buffer while its base's is alive
    kept = cfg.cache + 2
    out = {
        # each history's buffer has room for a quarter more sensors (`smc._Columns`); a chain
        # of histories shares one, so this is the bound for histories that all branch
        "response tables": kept * F * L * (m + max(8, m // 4)) * 4.0,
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
        e = 10.0 ** (np.floor(np.log10(hi)) - 2)
        up = float(f"{np.ceil(hi * 1.0001 / e) * e:.3g}")  # 3 figures, rounded up: it fits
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
