"""`smc` on the CNWF's learned forward map: exact inference over the sources through learned
physics (`cnwf@smc`).

Given readings D the CNWF's coarse operator is fixed by its latent z(D) (dropout off: the
deterministic model). Its linear part maps a source to the readings linearly,

    u(x_i) = H_i W^T L(z)^{-1} W M f = f . y_i,      y_i = M W^T L(z)^{-T} W H_i^T,

with `W (P, n)` the interior coarse functions, `L (P, P)` the interior coarse operator (eta
K_hat + the learned skew advection + the learned diffusion), `M` the fine consistent mass and
`H` the P1 interpolation at the sensors. A source of bumps `f = sum_k beta_k g^(c_k)` then
reads `sum_k beta_k r_i(c_k)` with `r_i(c) = g^(c) . y_i`: the structure `exact@smc` samples,
with one flow (the learned operator of these readings) instead of the scenario's family. The
table costs one P x P solve with k right-hand sides and the lattice product
(`ResponseMap.fill`); the sampler is `exact@smc`'s engine with its flow fixed.

Left out: the CNWF's bounded nonlinear flux (`models/cnwf.py`). How much it moves the readings
is measured, against the noise, by `benchmarks/smc_learned.py` (`reports/benchmarks.md`).

The target is the scenario's own prior over the sources (count, centres, amplitudes) and
Gaussian noise of variance `sigma^2 + tau^2`, `tau` the model discrepancy of the learned map:
`tau="fit"` (the default) fits it per sensor count m as the RMS error of the learned readings of
the true source against the exact readings, over `TAU_INSTANCES` validation instances (seed 1,
never the test seed) with uniform sensor sets, the latent encoded from their noisy readings;
a number gives it. By default a fitted discrepancy is correlated between sensors
(`discrepancy="correlated"`: covariance `tau^2 correlation(x, length, share)`, fitted by
maximum likelihood on the same residuals, `fit_correlated`), and the likelihood is the full
Gaussian one through whitened readings and table columns (`whiten`); `"white"` keeps it
independent per reading. The draws' fields are the learned linear map's (the model the
likelihood uses) and their noise is `sqrt(sigma^2 + tau^2)`, tau the marginal sd.

The discrepancy is fitted on the true source's residuals, so it treats the map's error as
noise that does not depend on the source; measured, the posterior over the sources is then too
narrow (its 90 % sets cover the truth less often the more readings there are,
`reports/benchmarks.md`). `temper` corrects that with a generalised posterior's learning rate
(Syring & Martin 2019, Biometrika 106, "Calibrating general posterior credible regions"): the
likelihood raised to 1 / kappa, i.e. the noise covariance scaled by kappa >= 1. `"fit"`
chooses kappa per sensor count by coverage on validation instances (`fit_temper`): the
smallest kappa on a bisection in log2 kappa whose posteriors' central 90 % intervals of the
sources' centre of mass hold the truth at least 90 % of the time. It is fitted at the sensor
counts `TEMPER_ANCHORS` and interpolated linearly in log m between them (held at the end
anchors outside), cached per model in memory and, for a model loaded from a file, on disk (the
weights' digest in the key; `paths.cache_dir("temper")`). The predictive's noise
(`PosteriorSamples.sigma`, for the acquisitions) stays `sqrt(sigma^2 + tau^2)`: the spread of
one new reading about the learned field, which tempering the source posterior does not change.

Every call starts from the prior with all readings: the latent, and so the table, changes with
each new reading, so `exact@smc`'s bridge from the last posterior does not apply (it would need
a bridge between two tables); kept histories are not used.
"""

from __future__ import annotations

import json
import weakref
from dataclasses import asdict, replace

import numpy as np

from ..sensing import Observations
from .base import GLOBAL_STATE_LOCK
from .smc_engine import SMCEngine, SMCState

#: validation instances (seed 1) of the discrepancy fit, per sensor count
TAU_INSTANCES = 32
_TAU: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model -> {m: tau}
_CORR: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model -> {m: (tau, l, s)}
_RESIDUALS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model -> {m: [(x, e)]}
#: the coverage fit of `temper="fit"` (`fit_temper`): validation instances per anchor, source
#: draws per posterior, the anchors (sensor counts), the bracket of log2 kappa and the
#: bisection's steps in it, the coverage sought
TEMPER_INSTANCES = 32
TEMPER_DRAWS = 200
TEMPER_ANCHORS = (5, 20, 100)
TEMPER_LOG2_MAX = 8.0
TEMPER_STEPS = 5
TEMPER_LEVEL = 0.9
_TEMPER: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model -> {key: {m: fit}}
#: the correlated discrepancy's length scales tried (fractions of the domain's extent) and
#: the shares of its correlated part
CORR_LENGTHS = (0.025, 0.05, 0.1, 0.2, 0.4, 0.8)
CORR_SHARES = (0.0, 0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.999)


def is_learned_forward(surrogate) -> bool:
    """Whether `surrogate` is a CNWF (a learned coarse forward operator to sample through)."""
    return bool(getattr(surrogate, "has_forward_model", False)) and hasattr(surrogate, "operator")


class LearnedSMCEngine(SMCEngine):
    """`SMCEngine` whose one tabulated flow is the learned operator of the readings."""

    def __init__(self, scenario, cfg) -> None:
        super().__init__(scenario, replace(cfg, flow=0.0))

    def _response_map(self, cls, product: str):
        return cls(self.scenario, self.cfg.spacing, self.cfg.n_angles, product, flows=[None])


class LearnedState(SMCState):
    """An `SMCState` of the learned map: `forward(f)` is the learned field of a source."""

    def __init__(self, engine, pops, m, W, L, mass_apply):
        super().__init__(engine, pops, m, 0)
        self._W, self._L, self._mass = W, L, mass_apply

    def map_flow(self):
        return None  # no flow of the scenario's family: the learned operator (`forward`)

    def forward(self, sources: np.ndarray) -> np.ndarray:
        """Learned linear fields `(S, n)` of sources `(S, n)` (or `(n,)` -> `(n,)`)."""
        f = np.atleast_2d(np.asarray(sources, dtype=float))
        b = self._W @ self._mass(f).T  # (P, S)
        u = (self._W.T @ np.linalg.solve(self._L, b)).T
        return u if np.ndim(sources) == 2 else u[0]


def _operator(model, obs: Observations):
    """`W (P, n)`, `L (P, P)` (float64) of the deterministic model for the readings `obs`."""
    import torch  # here, not at the top: `exact@smc` imports this module and never needs torch

    with GLOBAL_STATE_LOCK, torch.no_grad():
        was = model.training
        model.eval()
        try:
            op = model.operator(model.context(*model.tensors([obs])))
        finally:
            model.train(was)
    return op.W[0, : model.P].double().numpy(), op.L[0].double().numpy()


def _mass_apply(model):
    import torch

    def apply(f):
        t = torch.as_tensor(np.ascontiguousarray(f), dtype=model.mesh.points.dtype)
        return model.mesh.mass_apply(t).double().numpy()

    return apply


def adjoints(model, obs: Observations):
    """The learned readings' adjoint vectors `Y (n, k)` (`u(x_i) = f . Y[:, i]`) and the
    operator `W, L`."""
    W, L = _operator(model, obs)
    H = model.domain.interpolation_matrix(obs.x)  # (k, n); raises for points outside Omega
    lam = np.linalg.solve(L.T, np.asarray((H @ W.T).T))  # (P, k)
    Y = _mass_apply(model)((W.T @ lam).T).T  # (n, k); M is symmetric
    return Y, W, L


def _residuals(model, scenario, m: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Sensors `(m, 2)` and the learned readings' errors `(m,)` of the true source (learned
    minus exact, noise-free) on `TAU_INSTANCES` validation instances (seed 1), cached."""
    from ..training.sampler import ObservationSampler
    from ..validation import sensor_set

    per = _RESIDUALS.setdefault(model, {})
    if m not in per:
        sampler = ObservationSampler(scenario.domain, sigma=scenario.sigma)
        rng = np.random.default_rng([1, m, 7])
        out = []
        for i in range(TAU_INSTANCES):
            inst = scenario.sample(rng)
            obs = sensor_set(sampler, inst.u, m, (1, i, m, 7))
            Y, _, _ = adjoints(model, obs)
            clean = scenario.domain.interpolate(inst.u, obs.x)
            out.append((obs.x.copy(), inst.f @ Y - clean))
        per[m] = out
    return per[m]


def fit_tau(model, scenario, m: int) -> float:
    """The model discrepancy at `m` readings (see the module docstring), cached per model."""
    per = _TAU.setdefault(model, {})
    if m not in per:
        err = [e for _, e in _residuals(model, scenario, m)] if m else [np.zeros(1)]
        per[m] = float(np.sqrt(np.mean(np.concatenate(err) ** 2)))
    return per[m]


def correlation(x: np.ndarray, length: float, share: float) -> np.ndarray:
    """The correlated discrepancy's correlation matrix at sensors `x (k, 2)`: `share` of a
    squared-exponential kernel of `length`, the rest independent per reading."""
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    return share * np.exp(-0.5 * d2 / length**2) + (1.0 - share) * np.eye(len(x))


def fit_correlated(sensors, errors, extent: float) -> tuple[float, float, float]:
    """Maximum-likelihood `(tau, length, share)` of a Gaussian discrepancy with covariance
    `tau^2 correlation(x, length, share)` for error vectors `errors` at `sensors` (one pair
    per instance): `length` over `CORR_LENGTHS` (fractions of `extent`), `share` over
    `CORR_SHARES`, `tau^2` in closed form given the two."""
    best = None
    total = sum(len(e) for e in errors)
    for frac in CORR_LENGTHS:
        length = frac * extent
        for share in CORR_SHARES:
            quad, logdet = 0.0, 0.0
            for x, e in zip(sensors, errors, strict=True):
                C = np.linalg.cholesky(correlation(x, length, share) + 1e-9 * np.eye(len(x)))
                z = np.linalg.solve(C, e)
                quad += float(z @ z)
                logdet += 2.0 * float(np.log(np.diag(C)).sum())
            tau2 = max(quad / total, 1e-300)
            ll = -0.5 * (total * np.log(tau2) + logdet + quad / tau2)
            if best is None or ll > best[0]:
                best = (ll, float(np.sqrt(tau2)), length, share)
    return best[1], best[2], best[3]


def fit_discrepancy(model, scenario, m: int) -> tuple[float, float, float]:
    """`fit_correlated` on the validation residuals at `m` readings, cached per model."""
    per = _CORR.setdefault(model, {})
    if m not in per:
        if m < 2:
            per[m] = (fit_tau(model, scenario, m), 1.0, 0.0)
        else:
            res = _residuals(model, scenario, m)
            pts = scenario.domain.points
            extent = float(np.max(pts.max(0) - pts.min(0)))
            per[m] = fit_correlated([x for x, _ in res], [e for _, e in res], extent)
    return per[m]


def noise(posterior, model, scenario, m: int) -> tuple[float, tuple[float, float] | None]:
    """`(tau, shape)`: the discrepancy's marginal sd, and for `discrepancy="correlated"` its
    `(length, share)` (None: independent per reading)."""
    cfg = posterior.config
    if cfg.discrepancy_model == "correlated":
        tau, length, share = fit_discrepancy(model, scenario, m)
        return tau, (length, share)
    return (fit_tau(model, scenario, m) if cfg.tau == "fit" else float(cfg.tau)), None


def whiten(table: np.ndarray, d: np.ndarray, x: np.ndarray, sigma: float, tau: float, shape):
    """The readings and the table's sensor columns whitened by the Cholesky factor `C` of the
    noise covariance `sigma^2 I + tau^2 correlation(x, *shape)`: `(C^-1 table, C^-1 d,
    -log det C)`, to be scored with unit noise; the last term is what that log-likelihood
    misses of the full Gaussian one (the same for every particle and count)."""
    from scipy.linalg import solve_triangular

    k = len(d)
    cov = sigma**2 * np.eye(k) + tau**2 * correlation(x, *shape)
    C = np.linalg.cholesky(cov)
    dw = solve_triangular(C, d, lower=True)
    T = table.reshape(-1, k).astype(np.float64)  # (F L, k)
    Tw = solve_triangular(C, T.T, lower=True).T
    out = np.ascontiguousarray(Tw.reshape(table.shape), dtype=np.float32)
    return out, dw, -float(np.log(np.diag(C)).sum())


def update(
    engine: LearnedSMCEngine,
    model,
    obs: Observations,
    tau: float,
    rng,
    shape=None,
    kappa: float = 1.0,
    adj=None,
) -> LearnedState:
    """The posterior over the sources given `obs` through the learned map, from the prior;
    `shape` the correlated discrepancy's `(length, share)` (`noise`), or None; `kappa` the
    factor on the noise covariance (`temper`); `adj` the readings' `adjoints`, if known."""
    Y, W, L = adj if adj is not None else adjoints(model, obs)
    table = engine.responses.fill(Y)
    d = obs.d
    s = float(np.sqrt(kappa * (obs.sigma**2 + tau**2)))
    shift = 0.0
    if shape is not None and len(obs):
        table, d, shift = whiten(table, obs.d, obs.x, obs.sigma, tau, shape)
        s = float(np.sqrt(kappa))
    pops = []
    if engine.cfg.jumps:
        pops = [engine.prior_population(n, rng) for n in engine.counts]
        engine.assimilate_joint(pops, table, d, 0, s, rng)
    else:
        for n in engine.counts:
            pop = engine.prior_population(n, rng)
            engine.assimilate(pop, table, d, 0, s, rng)
            pops.append(pop)
    for pop in pops:
        pop.log_z += shift
    return LearnedState(engine, pops, len(obs), W, L, _mass_apply(model))


def temper(posterior, model, scenario, m: int) -> float:
    """The factor kappa on the noise covariance at `m` readings (`SMCConfig.temper`)."""
    t = posterior.config.temper
    if t != "fit":
        return float(t)
    return fit_temper(posterior, model, scenario, m) if m else 1.0


def fit_temper(posterior, model, scenario, m: int) -> float:
    """kappa at `m` readings from the fits at the anchors (`TEMPER_ANCHORS`): log kappa
    interpolated linearly in log m, held at the end anchors outside them."""
    a = TEMPER_ANCHORS
    if m <= a[0] or m >= a[-1]:
        return temper_at(posterior, model, scenario, a[0] if m <= a[0] else a[-1])["kappa"]
    j = int(np.searchsorted(a, m))
    lo, hi = a[j - 1], a[j]
    k_hi = temper_at(posterior, model, scenario, hi)["kappa"]
    if m == hi:
        return k_hi
    k_lo = temper_at(posterior, model, scenario, lo)["kappa"]
    t = (np.log(m) - np.log(lo)) / (np.log(hi) - np.log(lo))
    return float(np.exp((1 - t) * np.log(k_lo) + t * np.log(k_hi)))


def _temper_key(posterior, scenario) -> str:
    """What a fit depends on besides the weights: the sampler's settings (not `temper`), the
    scenario, and the fit's own constants."""
    cfg = {k: v for k, v in asdict(posterior.config).items() if k != "temper"}
    fit = (TEMPER_INSTANCES, TEMPER_DRAWS, TEMPER_LOG2_MAX, TEMPER_STEPS, TEMPER_LEVEL)
    return repr((cfg, scenario.domain.hash, repr(scenario.describe()), fit, TAU_INSTANCES))


def _temper_file(model, key: str):
    """The on-disk cache of a model loaded from a file (None for one built in memory)."""
    import hashlib

    from ..paths import cache_dir, file_digest

    path = getattr(model, "checkpoint_path", None)
    if path is None:
        return None
    try:
        digest = file_digest(path)
    except OSError:
        return None
    h = hashlib.sha256(key.encode()).hexdigest()[:16]
    try:
        return cache_dir("temper") / f"{digest}-{h}.json"
    except OSError:  # no writable cache: the fit is kept in memory only
        return None


def _fits_digest(fits: dict) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(fits, sort_keys=True).encode()).hexdigest()


def _read_temper(path) -> dict[int, dict]:
    """The fits stored at `path`, checked against the checksum stored with them; a file that
    is unreadable, has no checksum (an older version) or does not match it warns once and
    gives nothing (the fits are made again and the file rewritten)."""
    try:
        blob = json.loads(path.read_text())
        if not isinstance(blob, dict) or "content_sha256" not in blob:
            raise ValueError("no content checksum (written by an older version)")
        fits = blob.get("fits")
        if not isinstance(fits, dict) or blob["content_sha256"] != _fits_digest(fits):
            raise ValueError("its content does not match its checksum (edited or damaged)")
        return {int(k): v for k, v in fits.items()}
    except (OSError, ValueError, TypeError) as exc:
        import warnings

        warnings.warn(f"temper cache {path} is corrupt ({exc}); fitting again", stacklevel=3)
        return {}


def temper_at(posterior, model, scenario, m: int) -> dict:
    """The coverage fit of kappa at `m` readings: `{"kappa", "coverage"}` (the bisection's
    kappas and coverages), cached per model and configuration, in memory and on disk."""
    from ..paths import atomic_write

    key = _temper_key(posterior, scenario)
    per = _TEMPER.setdefault(model, {}).setdefault(key, {})
    if m in per:
        return per[m]
    path = _temper_file(model, key)
    if path is not None and path.is_file():
        per.update(_read_temper(path))  # a damaged file gives nothing: refitted, not trusted
        if m in per:
            return per[m]
    per[m] = fit = _fit_temper_at(posterior, model, scenario, m)
    if fit["capped"]:
        import warnings

        warnings.warn(
            f"cnwf@smc: temper='fit' at m = {m}: even kappa = {fit['kappa']:g} covers the "
            f"validation sources' centre of mass only {fit['coverage'][-1][1]:.2f} of the time "
            f"(sought {TEMPER_LEVEL}); using {fit['kappa']:g}, the posterior stays too narrow",
            stacklevel=3,
        )
    if path is not None:
        fits = {str(k): v for k, v in sorted(per.items())}
        text = json.dumps({"content_sha256": _fits_digest(fits), "fits": fits}, indent=1)

        def write(tmp):
            with open(tmp, "w") as f:
                f.write(text)

        try:
            atomic_write(path, write)
        except OSError:  # a cache that cannot be written costs a refit elsewhere, not the call
            pass
    return fit


def _fit_temper_at(posterior, model, scenario, m: int) -> dict:
    """Bisection in log2 kappa over [0, `TEMPER_LOG2_MAX`] for the smallest kappa whose
    posteriors on `TEMPER_INSTANCES` validation instances (seed 1, sensors uniform, common
    random numbers for every kappa) cover the sources' centre of mass (x and y pooled) with
    their central 90 % intervals at least `TEMPER_LEVEL` of the time. kappa = 1 if the
    untempered posterior already does; the bracket's top (reported as `capped`) if even it
    does not."""
    from ..training.sampler import ObservationSampler
    from ..validation import sensor_set
    from .calibration import VALIDATION_SEED

    dom = scenario.domain
    engine = posterior.engine(scenario, learned=True)
    tau, shape = noise(posterior, model, scenario, m)
    sampler = ObservationSampler(dom, sigma=scenario.sigma)
    rng = np.random.default_rng([VALIDATION_SEED, m, 13])

    def centroid(f):  # centres of mass (S, 2) of nodal sources (S, n)
        w = np.atleast_2d(f) * dom.weights
        return (w @ dom.points) / w.sum(1, keepdims=True)

    cases = []
    for i in range(TEMPER_INSTANCES):
        inst = scenario.sample(rng)
        obs = sensor_set(sampler, inst.u, m, (VALIDATION_SEED, i, m, 13))
        cases.append((obs, adjoints(model, obs), centroid(inst.f)[0]))

    def coverage(log2k: float) -> float:
        hits = []
        for i, (obs, adj, truth) in enumerate(cases):
            r = np.random.default_rng([VALIDATION_SEED, m, 13, i])
            st = update(engine, model, obs, tau, r, shape, kappa=2.0**log2k, adj=adj)
            _, _, c, b = st.draw(TEMPER_DRAWS, r)
            com = centroid(engine.responses.sources(c, b))
            lo, hi = np.quantile(com, [0.05, 0.95], axis=0)
            hits += list((lo <= truth) & (truth <= hi))
        return float(np.mean(hits))

    return bisect_temper(coverage, TEMPER_LEVEL, TEMPER_LOG2_MAX, TEMPER_STEPS)


def bisect_temper(coverage, level: float, log2_max: float, steps: int) -> dict:
    """The smallest kappa = 2^t, t in [0, `log2_max`], with `coverage(t) >= level`, by
    bisection (`steps` halvings of the bracket, then its upper end): `{"kappa", "coverage"
    (each tried kappa with its coverage), "capped"}`; 1 without bisecting if `coverage(0)`
    reaches the level, the bracket's top (capped) if `coverage(log2_max)` does not."""
    tried = {0.0: coverage(0.0)}
    if tried[0.0] >= level:
        return {"kappa": 1.0, "coverage": [[1.0, tried[0.0]]], "capped": False}
    lo, hi = 0.0, float(log2_max)
    tried[hi] = coverage(hi)
    capped = tried[hi] < level
    if not capped:
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            tried[mid] = coverage(mid)
            lo, hi = (lo, mid) if tried[mid] >= level else (mid, hi)
    return {
        "kappa": float(2.0**hi),
        "coverage": [[float(2.0**k), v] for k, v in sorted(tried.items())],
        "capped": bool(capped),
    }
