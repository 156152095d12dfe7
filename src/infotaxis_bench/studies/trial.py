"""One trial of a study: Algorithm 1 (centralised) or Algorithm 2 (distributed) for every arm.

Randomness (common random numbers): trial i draws its instance, the initial positions and the
iteration-0 sensor noise from `SeedSequence(seed).spawn(n_trials)[i]` (equal to
`SeedSequence(seed, spawn_key=(i,))`, so it does not depend on `n_trials`); these are shared by
every arm. Each arm then has its own stream, a child of the trial's keyed by a CRC of the arm
label, for posterior draws, acquisition and controller randomness and later sensor noise: an
arm's result depends on the seed, the trial and its own spec only.

Per arm, iteration 0: the robots measure at the initial positions, share, and each distinct
history gets a posterior; for k = 1..K: utilities from the previous posterior (one per distinct
history), move, measure, share, posterior. After each iteration the error
W2(clip(E[f | D], 0), f) (not squared, exact `emd2`) is recorded, with the path each robot
drove to its new position and its length (`controllers/travel.py`: with a `speed` a robot may
stop short of its site; with `sample_every` it also reads along the way).

Size: the trial loop and the building of its parts are one algorithm; split, every piece would import the others.
"""

from __future__ import annotations

import importlib
import json
import time
import zlib
from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from ..geometry.geodesic import geodesic, points_along, polyline_length
from ..metrics import cost_matrix, w2_squared
from ..posteriors.base import condition_on_readings
from .arm import Arm
from .results import PATH_POINTS  # points kept of each stored path (NaN-padded)
from .spec import MAX_TRUE_SOURCES, Study, carries

# Dropping nodes below 1e-9 of the largest mass changes W2 by far less than any reported digit
# and shrinks the transport problem several-fold.
W2_SUPPORT_TOL = 1e-9
# Above this many nodes a cached n x n cost matrix is too large to keep per worker.
MAX_CACHED_COST_NODES = 6000


@dataclass
class ArmParts:
    """The built components of one arm."""

    arm: Arm
    surrogate: object
    posterior: object
    acquisition: object
    controller: object


@dataclass
class Context:
    """Everything a trial needs that does not change between trials (built once per process)."""

    study: Study
    scenario: object
    domain: object
    sigma: float
    cost: np.ndarray | None
    arms: list[ArmParts]


# ---- building ---------------------------------------------------------------------------------
def _surrogate_registry():
    from ..models.base import SURROGATES

    try:  # a models package that imports its surrogates registers them all
        importlib.import_module("infotaxis_bench.models")
    except ImportError:
        pass
    return SURROGATES


def load_surrogate_by_name(name: str, scenario, **config):
    """Load a registered surrogate; an unregistered name is looked up as `models.<name>`."""
    registry = _surrogate_registry()
    if name not in registry:
        try:
            importlib.import_module(f"infotaxis_bench.models.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"infotaxis_bench.models.{name}":
                raise
    from ..models.base import load_surrogate

    try:
        return load_surrogate(name, scenario, **config)
    except TypeError as exc:
        raise UserInputError(f"bad surrogate_config {config} for {name!r}: {exc}") from None


def _build(kind: str, getter, label: str, name: str, config: dict):
    try:
        return getter(name, **config)
    except UserInputError as exc:
        raise UserInputError(f"arm {label!r}: {exc}") from None
    except TypeError as exc:
        raise UserInputError(
            f"arm {label!r}: bad {kind}_config {config} for {name!r}: {exc}"
        ) from None


@carries("build_context")
def build_context(study: Study) -> Context:
    """Build scenario, domain and every arm's components; check what needs them built."""
    from ..scenarios import get_scenario

    try:
        scenario = get_scenario(study.scenario, **study.scenario_kwargs)
    except TypeError as exc:
        raise UserInputError(
            f"bad scenario_kwargs {study.scenario_kwargs} for scenario {study.scenario!r}: {exc}"
        ) from None
    sigma = float(scenario.sigma)
    if not sigma > 0:
        raise UserInputError(
            f"studies need sensor noise sigma > 0, got {sigma} for {study.scenario!r}"
        )
    domain = scenario.domain
    scenario.check_source_scale()  # a width the mesh cannot resolve, or a raster too large
    _check_positions(study, domain)

    from ..acquisitions import check_compatible, get_acquisition
    from ..controllers import get_controller
    from ..posteriors import get_posterior

    surrogates: dict[str, object] = {}  # arms with the same surrogate and config share it
    parts = []
    for arm in study.arms:
        key = json.dumps([arm.surrogate, arm.surrogate_config], sort_keys=True)
        if key not in surrogates:
            try:
                surrogates[key] = load_surrogate_by_name(
                    arm.surrogate, scenario, **arm.surrogate_config
                )
            except UserInputError as exc:
                raise UserInputError(f"arm {arm.label!r}: {exc}") from None
        surrogate = surrogates[key]
        posterior = _build(
            "posterior", get_posterior, arm.label, arm.posterior, arm.posterior_config
        )
        acquisition = _build(
            "acquisition", get_acquisition, arm.label, arm.acquisition, arm.acquisition_config
        ).bind(domain)
        controller = _build(
            "controller", get_controller, arm.label, arm.controller, arm.controller_config
        )
        try:  # mismatches refused before any trial: BALD without a forward model, a
            # posterior that cannot serve the surrogate (e.g. a calibration for other weights)
            check_compatible(acquisition, surrogate)
            posterior.check(surrogate)
        except UserInputError as exc:
            raise UserInputError(f"arm {arm.label!r}: {exc}") from None
        if getattr(controller, "wants_joint", False) and arm.acquisition != "bald":
            raise UserInputError(
                f"arm {arm.label!r}: batch='joint' maximises the joint information of the "
                f"batch (BALD's), so it needs acquisition 'bald', got {arm.acquisition!r}"
            )
        _check_travel(arm, controller, acquisition, domain)
        parts.append(ArmParts(arm, surrogate, posterior, acquisition, controller))
    cost = _ground_cost(study, domain)
    return Context(study, scenario, domain, sigma, cost, parts)


def _ground_cost(study: Study, domain) -> np.ndarray | None:
    """W2's ground cost on the nodes: squared Euclidean (the paper's; None above
    `MAX_CACHED_COST_NODES`, then computed on each support) or squared geodesic
    (`metric_config={"ground": "geodesic"}`; refused where the geodesic cannot serve it)."""
    if study.metric_config.get("ground", "euclidean") == "geodesic":
        try:
            return geodesic(domain).node_distances() ** 2
        except UserInputError as exc:
            raise UserInputError(f"metric_config ground='geodesic': {exc}") from None
    return cost_matrix(domain.points) if domain.n <= MAX_CACHED_COST_NODES else None


def _check_travel(arm: Arm, controller, acquisition, domain) -> None:
    """Travel options need a connected mesh, and a budget every robot can spend on a site."""
    config = getattr(controller, "config", None)
    travels = bool(getattr(config, "travels", False))
    if not (travels or getattr(acquisition, "needs_travel", False)):
        return
    geo = geodesic(domain)
    geo.check_connected(f"arm {arm.label!r}")
    budget = getattr(config, "budget", None)
    if budget is not None and budget < geo.covering_radius:
        raise UserInputError(
            f"arm {arm.label!r}: travel budget {budget} is too small to reach any node from "
            f"some points of the domain (a point can lie {geo.covering_radius:.4g} from its "
            f"nearest node); give a budget >= {geo.covering_radius:.4g}"
        )


def _check_positions(study: Study, domain) -> None:
    """Initial positions that do not depend on the trial must lie inside Omega."""
    if study.init == "explicit":
        x = np.asarray(study.initial_positions, dtype=float)
        inside = domain.contains(x)
        if not np.all(inside):
            bad = np.flatnonzero(~inside)
            raise UserInputError(
                f"{len(bad)} robot(s) start outside the domain Omega, e.g. robot {bad[0]} at "
                f"{x[bad[0]].tolist()}; expected initial_positions inside the "
                f"{study.scenario} domain"
            )
    elif study.init == "line":
        x = _line_positions(study, domain)
        if not np.all(domain.contains(x)):
            raise UserInputError(
                f"the line of robots from {x[0].tolist()} to {x[-1].tolist()} leaves the domain; "
                "choose init_config start/end whose segment lies inside Omega"
            )
    elif study.init == "cluster" and study.init_config.get("centre") is not None:
        c = np.asarray(study.init_config["centre"], dtype=float)
        if not domain.contains(c[None])[0]:
            raise UserInputError(f"cluster centre {c.tolist()} lies outside the domain Omega")


# ---- initial positions ---------------------------------------------------------------------------
def _line_positions(study: Study, domain) -> np.ndarray:
    lo, hi = domain.points.min(0), domain.points.max(0)
    mid = (lo[1] + hi[1]) / 2
    start = study.init_config.get("start")
    end = study.init_config.get("end")
    start = np.asarray((lo[0] + 0.1 * (hi[0] - lo[0]), mid) if start is None else start, float)
    end = np.asarray((hi[0] - 0.1 * (hi[0] - lo[0]), mid) if end is None else end, float)
    t = np.linspace(0.0, 1.0, study.n_robots) if study.n_robots > 1 else np.array([0.5])
    return start + t[:, None] * (end - start)


def _uniform_in(domain, rng: np.random.Generator, k: int, centre=None, radius=None) -> np.ndarray:
    """`k` points uniform in Omega, or in Omega intersected with a disk."""
    lo, hi = domain.points.min(0), domain.points.max(0)
    out = np.empty((0, 2))
    for _ in range(1000):
        if centre is None:
            cand = lo + (hi - lo) * rng.random((4 * k, 2))
        else:
            r = radius * np.sqrt(rng.random(4 * k))
            a = 2 * np.pi * rng.random(4 * k)
            cand = np.asarray(centre) + np.column_stack([r * np.cos(a), r * np.sin(a)])
        out = np.vstack([out, cand[domain.contains(cand)]])
        if len(out) >= k:
            return out[:k]
    raise UserInputError(
        f"could not place {k} robots in the cluster at {np.asarray(centre).tolist()} with radius "
        f"{radius}: it barely overlaps the domain"
    )


def initial_positions(study: Study, domain, rng: np.random.Generator) -> np.ndarray:
    """Initial robot positions `(R, 2)` inside Omega for one trial."""
    if study.init == "explicit":
        return np.array(study.initial_positions, dtype=float)
    if study.init == "line":
        return _line_positions(study, domain)
    if study.init == "cluster":
        centre = study.init_config.get("centre")
        if centre is None:
            centre = _uniform_in(domain, rng, 1)[0]
        radius = float(study.init_config.get("radius") or 0.1 * domain.diameter)
        return _uniform_in(domain, rng, study.n_robots, centre, radius)
    return _uniform_in(domain, rng, study.n_robots)


# ---- seeds -------------------------------------------------------------------------------------
def trial_seed(seed: int, trial: int) -> np.random.SeedSequence:
    """`SeedSequence(seed).spawn(n)[trial]` for any n > trial."""
    return np.random.SeedSequence(seed, spawn_key=(trial,))


def arm_seed(trial_ss: np.random.SeedSequence, label: str) -> np.random.SeedSequence:
    return np.random.SeedSequence(
        trial_ss.entropy, spawn_key=(*trial_ss.spawn_key, zlib.crc32(label.encode()))
    )


# ---- the loop ----------------------------------------------------------------------------------
def _w2(ctx: Context, estimate: np.ndarray, f_true: np.ndarray) -> float:
    """W2 (not squared) between clip(estimate, 0) and the true source; NaN if no mass."""
    d = ctx.domain
    try:
        w = w2_squared(
            np.clip(estimate, 0.0, None),
            f_true,
            d.points,
            d.weights,
            ctx.cost,
            support_tol=W2_SUPPORT_TOL,
        )
    except ValueError:  # an estimate with no positive mass has no W2
        return float("nan")
    return float(np.sqrt(max(w, 0.0)))


def posterior_mean(samples) -> np.ndarray:
    """The posterior-mean source `(n,)`: exact when the posterior state in
    `info["posterior"]` offers `mean_source()` (see `PosteriorSamples`), else the mean of the
    S draws."""
    post = samples.info.get("posterior")
    if post is not None and callable(getattr(post, "mean_source", None)):
        return np.asarray(post.mean_source(), dtype=float)
    return samples.mean_source


def _groups(histories: list) -> list[tuple[object, list[int]]]:
    """Distinct history objects (by identity, first-seen order) and the robots sharing each."""
    seen: dict[int, tuple[object, list[int]]] = {}
    for r, h in enumerate(histories):
        seen.setdefault(id(h), (h, []))[1].append(r)
    return list(seen.values())


def _fantasy_utility(parts: ArmParts, samples, U0: np.ndarray, rng: np.random.Generator):
    """`utility(picked_nodes) -> (n,)` for the fantasised batch rule: the acquisition of the
    posterior conditioned on fantasised readings at the picked nodes (U0 when none)."""

    def utility(picked):
        if not picked:
            return U0
        cond = condition_on_readings(samples, picked, rng)
        return np.asarray(parts.acquisition(cond, rng), dtype=float)

    return utility


JOINT_NOISE_DRAWS = 16


def _joint_utility(samples, n_sites: int, rng: np.random.Generator):
    """`utility(picked_nodes) -> (n,)` for the joint batch rule: the joint information of the
    readings at the picked nodes plus each candidate (`acquisitions.joint`), with one set of
    noise draws for the whole batch."""
    from ..acquisitions.joint import joint_information, noise_draws

    S, T, _ = samples.field.shape
    eps = noise_draws(S * T, n_sites, JOINT_NOISE_DRAWS, rng)
    return lambda picked: joint_information(samples.field, samples.sigma, picked, eps)


def run_arm(
    ctx: Context,
    parts: ArmParts,
    instance,
    x0: np.ndarray,
    d0: np.ndarray,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """One arm of one trial. Returns arrays shaped as in `studies.results` without arm/trial."""
    study, domain = ctx.study, ctx.domain
    K1, R, n = study.n_iterations + 1, study.n_robots, domain.n
    ctl = parts.controller
    distributed = bool(getattr(ctl, "distributed", False))
    out = {
        "w2": np.full(K1, np.nan),
        "w2_robot": np.full((K1, R), np.nan),
        "knowledge": np.full((R, K1), np.nan),
        "position": np.full((K1, R, 2), np.nan),
        "measurement": np.full((K1, R), np.nan),
        "wall_time": np.zeros(K1),
        "converged": np.ones(K1, dtype=bool),
        "source_estimate": np.full(n, np.nan),
        "utility": np.full(n, np.nan),
        "travel": np.zeros((K1, R)),
        "path": np.full((K1, R, PATH_POINTS, 2), np.nan),
    }
    every = getattr(getattr(ctl, "config", None), "sample_every", None)
    t0 = time.perf_counter()
    state = ctl.init(np.array(x0), domain, rng)
    samples: list = []  # per distinct history group: (robots, PosteriorSamples)
    for k in range(K1):
        if k == 0:
            x = np.asarray(state.positions, dtype=float)
            d = d0 if np.array_equal(x, x0) else instance.sense(x, rng)
            paths = [x[r][None] for r in range(R)]
        else:
            acq = parts.acquisition
            at = getattr(acq, "at", None) if getattr(acq, "needs_positions", False) else None
            utils = [
                (robots, np.asarray((at(state.positions[robots]) if at else acq)(s, rng), float))
                for robots, s in samples
            ]
            if at is not None:  # the batch rules' fantasies weigh travel from the whole team
                at(state.positions)
            if distributed or len(utils) > 1:
                U = np.empty((R, n))
                for robots, u in utils:
                    U[robots] = u
                out["utility"] = U.mean(axis=0)
            else:
                U = utils[0][1]
                out["utility"] = U
            if getattr(ctl, "wants_fantasies", False) and len(samples) == 1:
                U = _fantasy_utility(parts, samples[0][1], U, rng)
            elif getattr(ctl, "wants_joint", False) and len(samples) == 1:
                U = _joint_utility(samples[0][1], study.n_robots, rng)
            before = np.asarray(state.positions, dtype=float)
            state = ctl.move(state, U, domain, rng)
            x = np.asarray(state.positions, dtype=float)
            d = instance.sense(x, rng)
            paths = getattr(state, "paths", None)
            if paths is None:  # a controller that does not say how it moved: the shortest way
                from ..controllers.travel import route_paths

                paths = route_paths(domain, before, x)
        _record_paths(out, k, paths)
        along = _along(paths, every, instance, rng) if k and every is not None else None
        if along is None:
            state = ctl.share(state, d, ctx.sigma, rng)
        else:
            state = ctl.share(state, d, ctx.sigma, rng, along=along)
        samples = []
        errors = np.empty(R)
        estimates = np.empty((R, n))
        converged = True
        for history, robots in _groups(ctl.histories(state)):
            s = parts.posterior.sample(parts.surrogate, history, study.n_source, study.n_field, rng)
            samples.append((robots, s))
            est = posterior_mean(s)
            estimates[robots] = est
            errors[robots] = _w2(ctx, est, instance.f)
            converged &= bool(np.all(s.info.get("converged", True)))
        out["position"][k] = x
        alive = getattr(state, "alive", None)
        # a failed robot senses nothing (its noise draw is still made: same random stream)
        out["measurement"][k] = (
            d if alive is None or alive.size == 0 else np.where(alive, d, np.nan)
        )
        out["converged"][k] = converged
        if distributed:
            out["w2_robot"][k] = errors
            out["w2"][k] = errors.mean()
            out["source_estimate"] = estimates.mean(axis=0)
        else:
            out["w2"][k] = errors[0]
            out["source_estimate"] = estimates[0]
        now = time.perf_counter()
        out["wall_time"][k] = now - t0
        t0 = now
    if distributed and hasattr(ctl, "knowledge_fraction"):
        # columns are iterations 0..K; lag j is iteration K - j
        kf = np.asarray(ctl.knowledge_fraction(state, K1), dtype=float)
        if kf.shape != (R, K1):
            raise RuntimeError(f"knowledge_fraction returned {kf.shape}, expected {(R, K1)}")
        out["knowledge"] = kf[:, ::-1]
    return out


def _record_paths(out: dict, k: int, paths: list) -> None:
    """Iteration k's paths and their lengths into `out` (NaN where a robot had no path)."""
    for r, p in enumerate(paths):
        if p is None:
            out["travel"][k, r] = np.nan
            continue
        out["travel"][k, r] = polyline_length(p)
        if len(p) > PATH_POINTS:
            p = np.vstack([p[: PATH_POINTS - 1], p[-1:]])
        out["path"][k, r, : len(p)] = p


def _along(paths: list, every: float, instance, rng: np.random.Generator):
    """Readings every `every` along each robot's path, `(x, d, robot)`, or None if none."""
    pts = [points_along(p, every) if p is not None else np.zeros((0, 2)) for p in paths]
    robot = np.concatenate([np.full(len(q), r, dtype=np.int64) for r, q in enumerate(pts)])
    if len(robot) == 0:
        return None
    x = np.vstack(pts)
    return x, np.asarray(instance.sense(x, rng), dtype=float), robot


def run_trial(ctx: Context, trial: int) -> dict[str, np.ndarray]:
    """All arms of trial `trial`; arrays stacked over arms (leading axis) plus the instance."""
    study = ctx.study
    ss = trial_seed(study.seed, trial)
    rng = np.random.default_rng(ss)
    instance = ctx.scenario.sample(rng, n_sources=study.n_sources)
    x0 = initial_positions(study, ctx.domain, rng)
    d0 = instance.sense(x0, rng)
    per_arm = [
        run_arm(ctx, p, instance, x0, d0, np.random.default_rng(arm_seed(ss, p.arm.label)))
        for p in ctx.arms
    ]
    result = {key: np.stack([a[key] for a in per_arm]) for key in per_arm[0]}
    xy = np.full((MAX_TRUE_SOURCES, 2), np.nan)
    xy[: len(instance.source_xy)] = instance.source_xy
    result.update(
        true_source=np.asarray(instance.f, dtype=float),
        true_field=np.asarray(instance.u, dtype=float),
        source_xy=xy,
    )
    return result
