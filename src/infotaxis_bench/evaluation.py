"""Surrogate evaluation on held-out instances (paper Table I, design note "Evaluation protocol").

For each test instance (drawn with a test seed never used in training: training data seed 0,
validation seed 1, test seed 2026 by default) and each sensor count m, one sensor set is drawn
(uniform positions in Omega, noise sigma) and shared by every model. Per model and set:

* `w2_sq`, `w2`: exact W2^2 / W2 between the source estimate and the true source (POT `emd2`,
  squared Euclidean cost, node weights = lumped mass x density). Learned models use their
  deterministic estimate (dropout off); the exact reference its posterior mean clipped at 0.
* `field_error`: ||G(f_hat) - u||_M / ||u||_M, the field through the model's own source
  estimate (the transformer: its field head; exact: the MAP-flow solve of its estimate).
* `forward_error`: ||G(f_true) - u||_M / ||u||_M, the forward model given the TRUE source
  (CNWF: its learned operator conditioned on the observations; exact: the exact solve under
  the MAP flow hypothesis; NaN for the transformer, which has no forward model).
* `converged`: the CNWF Newton solves converged.

With `draws=(S, T)` the posteriors themselves are scored as well (what BALD consumes). Each
model entry uses its default posterior (`exact` for the exact reference, `mc_dropout` for the
learned ones) or the one named as `NAME@POSTERIOR` (e.g. `cnwf_vi=cnwf@variational`). Per set:

* `post_w2_sq`: mean over the S source draws of W2^2(f_s, f_true);
* `post_mean_w2_sq`: W2^2 of the draws' mean to f_true;
* `spread_w2_sq`: mean over draws of W2^2(f_s, mean) -- the posterior's own spread. For a
  calibrated posterior the truth is like one more draw, so `post_mean_w2_sq / spread_w2_sq`
  is near 1 (much larger: over-confident);
* `log_score`: mean log predictive density (nats per reading) of `n_heldout` held-out noisy
  readings at uniform random points, under the sample mixture `1/(ST) sum N(u_st(x), sigma^2)`
  (the same held-out points and noise for every model);
* `coverage90`: the fraction of those readings inside the central 90 % interval of that
  mixture (its CDF at the reading in [0.05, 0.95], `metrics.predictive_coverage`; the
  estimator is recorded in the attrs as `coverage_estimator`).

Errors are relative M-norm errors (not squared). Results: an xarray Dataset with dims
`model`, `test`, `m` and attrs `study_type = "surrogate_evaluation"`.

Size: the evaluation protocol (sets, scoring of every model kind, the Table-I dataset and its text) is one unit; its sensor sets are in `validation.py`.
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

from . import __version__
from .data import generate
from .errors import UserInputError
from .metrics import (
    COVERAGE_ESTIMATOR,
    cost_matrix,
    mixture_log_density,
    predictive_coverage,
    w2_barycenter_to,
    w2_squared,
)
from .posteriors.base import PosteriorSamples, default_posterior
from .scenarios import get_scenario
from .training.sampler import ObservationSampler
from .validation import heldout_set, sensor_set

DEFAULT_M = (5, 10, 20, 50, 100)
TEST_SEED = 2026
W2_SUPPORT_TOL = 1e-6  # drops nodes below 1e-6 of the largest node mass: < n * 1e-6 * max mass
# moved (< 2e-5 of the total on the default meshes), so the W2^2 error is < 1e-4 x diameter^2


def _rel(M, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    e = a - b
    return np.sqrt(np.einsum("bn,bn->b", e, (M @ e.T).T) / np.einsum("bn,bn->b", b, (M @ b.T).T))


def _learned(model, obs_list, f_true):
    import torch  # here: an evaluation of exact entries only never imports torch

    with torch.no_grad():
        model.eval()
        x, d, m = model.tensors(obs_list)
        ctx = model.context(x, d, m)
        f = model.source(ctx)
        ft = torch.as_tensor(f_true, dtype=f.dtype)
        if model.has_forward_model:
            op = model.operator(ctx)
            u, conv = model.field_with_operator(op, f)
            ut, conv_t = model.field_with_operator(op, ft)
            fwd, conv = ut.double().numpy(), (conv & conv_t).numpy()
        else:
            u, conv = model.field_from_context(ctx, f)
            fwd, conv = None, conv.numpy()
        return f.double().numpy(), u.double().numpy(), fwd, conv


def _exact(model, scenario, obs_list, f_true):
    fs, us, fw = [], [], []
    for obs, ft in zip(obs_list, f_true, strict=False):
        post = model.posterior(obs)
        flow = post.map_flow()
        f = post.source_estimate()
        fs.append(f)
        us.append(scenario.solve(f, flow))
        fw.append(scenario.solve(ft, flow))
    return np.array(fs), np.array(us), np.array(fw), np.ones(len(fs), dtype=bool)


def _via_posterior(post, model, scenario, obs_list, f_true, seed, draws, keep, key):
    """Point estimates of an exact-physics entry scored through a named posterior (e.g.
    `exact@smc`): the posterior mean (`studies.trial.posterior_mean`), its field under the
    posterior's most probable tabulated flow, and the exact field of the true source there.
    The draws are kept in `keep[(*key, i)]` for the posterior scores (same seed as there)."""
    from .studies.trial import posterior_mean

    test_seed, start, m = seed
    S = draws[0] if draws else 16
    T = draws[1] if draws else 1
    fs, us, fw = [], [], []
    for k, (obs, ft) in enumerate(zip(obs_list, f_true, strict=False)):
        i = start + k
        rng = np.random.default_rng([test_seed, i, m, 2])
        ps = post.sample(model, obs, S, T, rng)
        # a density: the Gaussian reference's mean may dip below 0 (its `source_estimate`)
        f = np.clip(posterior_mean(ps), 0.0, None)
        state = ps.info["posterior"]  # exact and smc both carry their state
        fs.append(f)
        if hasattr(state, "forward"):  # a learned forward map (cnwf@smc): its own fields
            us.append(state.forward(f))
            fw.append(state.forward(ft))
        else:
            flow = state.map_flow()
            us.append(scenario.solve(f, flow))
            fw.append(scenario.solve(ft, flow))
        if draws:
            keep[(*key, i)] = (PosteriorSamples(ps.source, ps.field, ps.sigma), rng)
    return np.array(fs), np.array(us), np.array(fw), np.ones(len(fs), dtype=bool)


def mismatched_test_sets(a: xr.Dataset, b: xr.Dataset) -> str | None:
    """Why two `evaluate` results do not score the same inputs (None if they do): the scenario,
    test seed, mesh, instance count and sensor counts must agree. Evaluation is deterministic
    per instance, sensor set and held-out readings, so matching results pair instance by
    instance."""
    for key in ("scenario", "test_seed", "mesh_hash"):
        if a.attrs[key] != b.attrs[key]:
            return f"{key} differs ({a.attrs[key]} vs {b.attrs[key]})"
    if a.sizes["test"] != b.sizes["test"] or list(a["m"].values) != list(b["m"].values):
        return "other test instances or sensor counts"
    return other_coverage(a, b)


def other_coverage(a: xr.Dataset, b: xr.Dataset) -> str | None:
    """Why the predictive coverages of two results are not comparable (None if they are, or if
    either scored no posteriors): another estimator (`metrics.COVERAGE_ESTIMATOR`; results
    without the attribute used the sample quantiles of noisy draws)."""
    if "coverage90" not in a or "coverage90" not in b:
        return None
    ea, eb = (ds.attrs.get("coverage_estimator", "sampled-quantiles") for ds in (a, b))
    return None if ea == eb else f"its coverage90 uses another estimator ({ea} vs {eb})"


def _posterior_metrics(
    post, model, obs, f_true, u_true, sc, C, draws, held, rng, kept=None, barycenter=False
) -> list[float]:
    """`[post_w2_sq, post_mean_w2_sq, spread_w2_sq, log_score, coverage90, bary_w2_sq]` for
    one sensor set; `held = (cells, bary, noise)` the held-out points and their noise draws
    (shared); `kept = (samples, rng)` draws already made for the point estimate;
    `bary_w2_sq` (the draws' W2 barycenter to the truth, `metrics.w2_barycenter`) only with
    `barycenter` (NaN otherwise: it costs about a second per set)."""
    dom = sc.domain
    if kept is not None:
        ps, rng = kept
    else:
        ps = post.sample(model, obs, draws[0], draws[1], rng)
    w2 = lambda a, b: w2_squared(a, b, dom.points, dom.weights, C, W2_SUPPORT_TOL)  # noqa: E731
    fbar = ps.mean_source
    to_true = np.mean([w2(f, f_true) for f in ps.source])
    spread = np.mean([w2(f, fbar) for f in ps.source])
    cells, bary, noise = held
    tri = dom.triangles[cells]
    d = np.einsum("kv,kv->k", bary, u_true[tri]) + sc.sigma * noise
    fld = ps.field.reshape(-1, ps.field.shape[-1])
    pred = np.einsum("kv,skv->sk", bary, fld[:, tri])  # (S*T, K)
    sig = ps.sigma
    score = float(np.mean(mixture_log_density(pred, d, sig)))
    cover = predictive_coverage(pred, d, sig)
    bary = (
        w2_barycenter_to(ps.source, f_true, dom.points, dom.weights, rng) if barycenter else np.nan
    )
    return [to_true, w2(fbar, f_true), spread, score, cover, bary]


POSTERIOR_VARS = (
    "post_w2_sq",
    "post_mean_w2_sq",
    "spread_w2_sq",
    "log_score",
    "coverage90",
    "bary_w2_sq",
)


def _model_labels(models) -> tuple[list[str], list[str]]:
    """Entries `NAME` or `LABEL=NAME` (e.g. `cnwf_v1=cnwf`, to evaluate a second checkpoint of
    one model in the same run) -> labels and surrogate names; labels must be distinct."""
    labels, kinds = [], []
    for entry in models:
        label, _, name = entry.partition("=") if "=" in entry else (entry, "", entry)
        label, name = label.strip(), name.strip()
        if not label or not name:
            raise UserInputError(f"model entries are NAME or LABEL=NAME, got {entry!r}")
        labels.append(label)
        kinds.append(name)
    if len(set(labels)) != len(labels):
        raise UserInputError(f"model labels must be distinct, got {labels}")
    return labels, kinds


_CHUNK = 25  # instances per posterior seed (`_via_posterior`)


def evaluate(
    scenario: str = "circle",
    models: tuple[str, ...] = ("cnwf", "transformer"),
    n_test: int = 100,
    m_values: tuple[int, ...] = DEFAULT_M,
    test_seed: int = TEST_SEED,
    checkpoints: dict[str, str] | None = None,
    h: float | None = None,
    progress: bool = True,
    draws: tuple[int, int] | None = None,
    n_heldout: int = 50,
    posterior_configs: dict[str, dict] | None = None,
    first: int = 0,
) -> xr.Dataset:
    """Score `models` on test instances `first .. n_test - 1` of the seeded test set (all of
    them by default). Evaluation is deterministic per instance, so a run with `first = K`
    holds exactly instances K.. of the full run and can extend an earlier run of the first K
    (`xr.concat(..., dim="test")`); `first` must be a multiple of the 25-instance chunk the
    posterior seeds are drawn per."""
    from tqdm.auto import tqdm

    from .models import load_surrogate
    from .posteriors import get_posterior

    if n_test <= 0:
        raise UserInputError(f"n_test must be positive, got {n_test}")
    if not (0 <= first < n_test and first % _CHUNK == 0):
        raise UserInputError(
            f"first must be a multiple of {_CHUNK} in 0..n_test-1 = {n_test - 1}, got {first}"
        )
    if not m_values or min(m_values) < 1:
        raise UserInputError(f"sensor counts must be positive integers, got {m_values}")
    if not models:
        raise UserInputError("name at least one model to evaluate")
    if draws is not None and (len(draws) != 2 or min(draws) < 1 or n_heldout < 1):
        raise UserInputError(
            f"draws must be (S, T) with S, T >= 1 and n_heldout >= 1, got {draws}, {n_heldout}"
        )
    kw = {} if h is None else {"h": h}
    sc = get_scenario(scenario, **kw)
    dom = sc.domain
    checkpoints = checkpoints or {}
    labels, kinds = _model_labels(models)
    posteriors = {}
    via_posterior: set[str] = set()  # exact@POSTERIOR: point estimate = that posterior's mean
    for k, (label, name) in enumerate(zip(labels, kinds, strict=True)):
        name, _, pname = name.partition("@")
        kinds[k] = name
        if name == "exact" and not pname:  # the exact surrogate's default posterior (smc)
            pname = default_posterior(name)
        # exact@POSTERIOR and NAME@smc score the posterior's mean as the point estimate
        scored_by_mean = pname and (name == "exact" or pname == "smc")
        if pname and draws is None and not scored_by_mean:
            raise UserInputError(f"{label}: a posterior (@{pname}) is only used with draws=(S, T)")
        posteriors[label] = pname or default_posterior(name)
        if scored_by_mean:
            via_posterior.add(label)
    posterior_configs = posterior_configs or {}
    for what, given in (("checkpoints", checkpoints), ("posterior options", posterior_configs)):
        unknown = set(given) - set(labels)
        if unknown:
            raise UserInputError(
                f"{what} given for {sorted(unknown)}, which are not among the models {labels}"
            )
    if draws is None and set(posterior_configs) - via_posterior:
        raise UserInputError("posterior options are only used with draws=(S, T)")
    post = {k: get_posterior(v, **posterior_configs.get(k, {})) for k, v in posteriors.items()}
    kept_samples: dict = {}  # (label, i, j) -> draws of an exact@POSTERIOR entry, scored below
    loaded = {}
    for label, name in zip(labels, kinds, strict=True):
        opts = {"checkpoint": checkpoints[label]} if label in checkpoints else {}
        loaded[label] = load_surrogate(name, sc, **opts)
    for label in labels:  # every pair whose posterior is used, before any work (as `run`)
        if draws is not None or label in via_posterior:
            try:
                post[label].check(loaded[label])
            except UserInputError as exc:
                raise UserInputError(f"{label}: {exc}") from None
    models = tuple(labels)
    test = generate(scenario, n_test, test_seed, 1, progress, **kw)
    F, U = test["f"].values, test["u"].values
    sampler = ObservationSampler(dom, sigma=sc.sigma)
    idx = range(first, n_test)
    F, U = F[first:], U[first:]  # row k is instance first + k
    obs = {
        m: [sensor_set(sampler, U[i - first], m, (test_seed, i, m)) for i in idx] for m in m_values
    }
    shape = (len(models), len(idx), len(m_values))
    out = {k: np.full(shape, np.nan) for k in ("w2_sq", "field_error", "forward_error")}
    conv = np.ones(shape, dtype=bool)
    C = cost_matrix(dom.points)
    M = dom.space.M
    bar = tqdm(
        total=len(models) * len(m_values) * len(idx),
        desc=f"evaluate {scenario}",
        disable=not progress,
    )
    for a, name in enumerate(models):
        model = loaded[name]
        for j, m in enumerate(m_values):
            for s in range(first, n_test, _CHUNK):
                sl = slice(s - first, min(n_test, s + _CHUNK) - first)  # rows of the chunk
                if name in via_posterior:
                    f, u, fwd, cv = _via_posterior(
                        post[name],
                        model,
                        sc,
                        obs[m][sl],
                        F[sl],
                        (test_seed, s, m),
                        draws,
                        kept_samples,
                        (name, j),
                    )
                elif not model.learned:
                    f, u, fwd, cv = _exact(model, sc, obs[m][sl], F[sl])
                else:
                    f, u, fwd, cv = _learned(model, obs[m][sl], F[sl])
                out["field_error"][a, sl, j] = _rel(M, u, U[sl])
                if fwd is not None:
                    out["forward_error"][a, sl, j] = _rel(M, fwd, U[sl])
                conv[a, sl, j] = cv
                for k, i in enumerate(range(sl.start, sl.stop)):  # i: row
                    out["w2_sq"][a, i, j] = w2_squared(
                        f[k], F[i], dom.points, dom.weights, C, W2_SUPPORT_TOL
                    )
                    bar.update(1)
    bar.close()
    dims = ("model", "test", "m")
    post_vars = {}
    if draws is not None:
        vals = np.full((len(POSTERIOR_VARS), *shape), np.nan)
        held = {
            (i, j): heldout_set(sampler, (test_seed, i, m, 1), n_heldout)
            for j, m in enumerate(m_values)
            for i in idx
        }
        bar = tqdm(
            total=len(models) * len(m_values) * len(idx), desc="posteriors", disable=not progress
        )
        for a, name in enumerate(models):
            for j, m in enumerate(m_values):
                for i in idx:
                    rng = np.random.default_rng([test_seed, i, m, 2])
                    vals[:, a, i - first, j] = _posterior_metrics(
                        post[name],
                        loaded[name],
                        obs[m][i - first],
                        F[i - first],
                        U[i - first],
                        sc,
                        C,
                        draws,
                        held[i, j],
                        rng,
                        kept_samples.pop((name, j, i), None),
                        barycenter=name in via_posterior,
                    )
                    bar.update(1)
        bar.close()
        post_vars = {k: (dims, vals[q]) for q, k in enumerate(POSTERIOR_VARS)}
    ds = xr.Dataset(
        {
            "w2_sq": (dims, out["w2_sq"]),
            "w2": (dims, np.sqrt(np.clip(out["w2_sq"], 0, None))),
            "field_error": (dims, out["field_error"]),
            "forward_error": (dims, out["forward_error"]),
            "converged": (dims, conv),
            "n_sources": (("test",), test["n_sources"].values[first:]),
            **post_vars,
        },
        coords={"model": list(models), "test": np.arange(first, n_test), "m": list(m_values)},
        attrs={
            "study_type": "surrogate_evaluation",
            "scenario": scenario,
            "test_seed": int(test_seed),
            "coverage_estimator": COVERAGE_ESTIMATOR,
            "sigma": sc.sigma,
            "mesh_hash": dom.hash,
            "package_version": __version__,
            "error_metric": "w2_sq: exact W2^2 (POT emd2, squared Euclidean cost); w2 = sqrt(w2_sq)",
            "field_error": "relative M-norm error of G(f_hat) (not squared)",
            "forward_error": "relative M-norm error of G(f_true) (not squared); NaN without a forward model",
            "checkpoints": json.dumps({k: str(v) for k, v in checkpoints.items()}),
            "posteriors": json.dumps(posteriors if draws is not None else {}),
            "posterior_configs": json.dumps(posterior_configs),
            "config": json.dumps(
                {
                    "models": list(models),
                    "n_test": n_test,
                    "first": first,
                    "m": list(m_values),
                    "h": h,
                    "draws": None if draws is None else list(draws),
                    "n_heldout": n_heldout,
                }
            ),
        },
    )
    return ds


def summary_table(ds: xr.Dataset) -> str:
    """The evaluation's tables in markdown, rendered by the report's table functions (one
    rendering of Table I): W2² and W2 per model and m, forward-model errors, each model
    against the transformer, and the posterior scores when draws were scored."""
    from .reports.surrogate import (
        forward_error_table,
        posterior_table,
        surrogate_ratio_table,
        surrogate_w2_table,
    )
    from .reports.tables import Entry

    entry = [Entry(name="evaluation", ds=ds)]
    n = ds.sizes["test"]
    out = [
        f"Scenario `{ds.attrs['scenario']}`, {n} test instances (seed {ds.attrs['test_seed']}); "
        "W2² and W2 exact (POT emd2); field errors relative M-norm."
    ]
    for make in (surrogate_w2_table, forward_error_table, surrogate_ratio_table, posterior_table):
        table = make(entry)
        if table is not None:
            out += [f"**{table.title}**", table.to_markdown(), table.note]
    return "\n\n".join(out)
