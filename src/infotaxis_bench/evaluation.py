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

Errors are relative M-norm errors (not squared). Results: an xarray Dataset with dims
`model`, `test`, `m` and attrs `study_type = "surrogate_evaluation"`.
"""

from __future__ import annotations

import json

import numpy as np
import torch
import xarray as xr

from . import __version__
from .data import generate
from .errors import UserInputError
from .metrics import cost_matrix, w2_squared
from .scenarios import get_scenario
from .sensing import Observations
from .training.sampler import ObservationSampler

DEFAULT_M = (5, 10, 20, 50, 100)
TEST_SEED = 2026
W2_SUPPORT_TOL = 1e-6  # drops nodes below 1e-6 of the largest node mass: < n * 1e-6 * max mass
# moved (< 2e-5 of the total on the default meshes), so the W2^2 error is < 1e-4 x diameter^2


def _rel(M, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    e = a - b
    return np.sqrt(np.einsum("bn,bn->b", e, (M @ e.T).T) / np.einsum("bn,bn->b", b, (M @ b.T).T))


@torch.no_grad()
def _learned(model, obs_list, f_true):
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
        flow = model.hypotheses[post.map_hypothesis()]
        f = post.source_estimate()
        fs.append(f)
        us.append(scenario.solve(f, flow))
        fw.append(scenario.solve(ft, flow))
    return np.array(fs), np.array(us), np.array(fw), np.ones(len(fs), dtype=bool)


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


def evaluate(
    scenario: str = "circle",
    models: tuple[str, ...] = ("cnwf", "transformer"),
    n_test: int = 100,
    m_values: tuple[int, ...] = DEFAULT_M,
    test_seed: int = TEST_SEED,
    checkpoints: dict[str, str] | None = None,
    h: float | None = None,
    progress: bool = True,
) -> xr.Dataset:
    from tqdm.auto import tqdm

    from .models import load_surrogate

    if n_test <= 0:
        raise UserInputError(f"n_test must be positive, got {n_test}")
    if not m_values or min(m_values) < 1:
        raise UserInputError(f"sensor counts must be positive integers, got {m_values}")
    if not models:
        raise UserInputError("name at least one model to evaluate")
    kw = {} if h is None else {"h": h}
    sc = get_scenario(scenario, **kw)
    dom = sc.domain
    checkpoints = checkpoints or {}
    labels, kinds = _model_labels(models)
    unknown = set(checkpoints) - set(labels)
    if unknown:
        raise UserInputError(
            f"checkpoints given for {sorted(unknown)}, which are not among the models {labels}"
        )
    loaded = {}
    for label, name in zip(labels, kinds, strict=True):
        opts = {"checkpoint": checkpoints[label]} if label in checkpoints else {}
        loaded[label] = load_surrogate(name, sc, **opts)
    models = tuple(labels)
    test = generate(scenario, n_test, test_seed, 1, progress, **kw)
    F, U = test["f"].values, test["u"].values
    sampler = ObservationSampler(dom, sigma=sc.sigma)
    obs = {}
    for m in m_values:
        obs[m] = []
        for i in range(n_test):
            rng = np.random.default_rng([test_seed, i, m])
            x, cells, bary = sampler.points(rng, m)
            vals = np.einsum("kv,kv->k", bary, U[i][dom.triangles[cells]])
            obs[m].append(Observations(x, vals + sc.sigma * rng.standard_normal(m), sc.sigma))
    shape = (len(models), n_test, len(m_values))
    out = {k: np.full(shape, np.nan) for k in ("w2_sq", "field_error", "forward_error")}
    conv = np.ones(shape, dtype=bool)
    C = cost_matrix(dom.points)
    M = dom.space.M
    bar = tqdm(
        total=len(models) * len(m_values) * n_test,
        desc=f"evaluate {scenario}",
        disable=not progress,
    )
    for a, name in enumerate(models):
        model = loaded[name]
        for j, m in enumerate(m_values):
            for s in range(0, n_test, 25):
                sl = slice(s, min(n_test, s + 25))
                if not hasattr(model, "context"):
                    f, u, fwd, cv = _exact(model, sc, obs[m][sl], F[sl])
                else:
                    f, u, fwd, cv = _learned(model, obs[m][sl], F[sl])
                out["field_error"][a, sl, j] = _rel(M, u, U[sl])
                if fwd is not None:
                    out["forward_error"][a, sl, j] = _rel(M, fwd, U[sl])
                conv[a, sl, j] = cv
                for k, i in enumerate(range(sl.start, sl.stop)):
                    out["w2_sq"][a, i, j] = w2_squared(
                        f[k], F[i], dom.points, dom.weights, C, W2_SUPPORT_TOL
                    )
                    bar.update(1)
    bar.close()
    dims = ("model", "test", "m")
    ds = xr.Dataset(
        {
            "w2_sq": (dims, out["w2_sq"]),
            "w2": (dims, np.sqrt(np.clip(out["w2_sq"], 0, None))),
            "field_error": (dims, out["field_error"]),
            "forward_error": (dims, out["forward_error"]),
            "converged": (dims, conv),
            "n_sources": (("test",), test["n_sources"].values),
        },
        coords={"model": list(models), "test": np.arange(n_test), "m": list(m_values)},
        attrs={
            "study_type": "surrogate_evaluation",
            "scenario": scenario,
            "test_seed": int(test_seed),
            "sigma": sc.sigma,
            "mesh_hash": dom.hash,
            "package_version": __version__,
            "error_metric": "w2_sq: exact W2^2 (POT emd2, squared Euclidean cost); w2 = sqrt(w2_sq)",
            "field_error": "relative M-norm error of G(f_hat) (not squared)",
            "forward_error": "relative M-norm error of G(f_true) (not squared); NaN without a forward model",
            "checkpoints": json.dumps({k: str(v) for k, v in checkpoints.items()}),
            "config": json.dumps(
                {"models": list(models), "n_test": n_test, "m": list(m_values), "h": h}
            ),
        },
    )
    return ds


def summary_table(ds: xr.Dataset) -> str:
    """Markdown table: mean and 95 % t-interval of W2^2, W2 and both field errors."""
    n = ds.sizes["test"]
    from .reports.tables import mean_interval

    def fmt(v: np.ndarray) -> str:
        mean, lo, hi, k = mean_interval(v)
        if not k:
            return "–"
        return f"{float(mean):.3g} ± {float(hi - mean):.2g}"

    lines = [
        f"Scenario `{ds.attrs['scenario']}`, {n} test instances (seed {ds.attrs['test_seed']}); "
        "mean ± 95 % interval. W2² and W2 exact (POT emd2); field errors relative M-norm.",
        "",
        "| m | model | W2² | W2 | field error G(f̂) | forward error G(f_true) | Newton converged |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in ds["m"].values:
        for model in ds["model"].values:
            sel = ds.sel(m=m, model=model)
            lines.append(
                f"| {m} | {model} | {fmt(sel.w2_sq.values)} | {fmt(sel.w2.values)} | "
                f"{fmt(sel.field_error.values)} | {fmt(sel.forward_error.values)} | "
                f"{float(sel.converged.mean()):.0%} |"
            )
    models = [str(v) for v in ds["model"].values]
    if "transformer" in models:
        others = [k for k in models if k not in ("transformer", "exact")]
        if others:
            from .reports.tables import ratio_interval

            head = " | ".join(f"{k} / transformer" for k in others)
            lines += [
                "",
                "W2² ratio of means to the transformer (95 % paired bootstrap interval over the test instances):",
                "",
                f"| m | {head} |",
                "|---|" + "---|" * len(others),
            ]
            for m in ds["m"].values:
                den = ds.w2_sq.sel(m=m, model="transformer").values
                cells = []
                for k in others:
                    r, lo, hi = ratio_interval(ds.w2_sq.sel(m=m, model=k).values, den)
                    cells.append(f"{r:.3f} [{lo:.3f}, {hi:.3f}]")
                lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
