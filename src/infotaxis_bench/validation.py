"""Seeded sensor sets of test and validation instances, and the calibration fit that runs on
them.

`evaluate` (test seed) and `calibrate` (validation seed, never the test one) draw their
readings with the same rules: `sensor_set` gives `m` sensors of one instance at seeded
uniform positions, `heldout_set` the held-out points a predictive is scored at. `calibrate`
draws an MC-dropout predictive at held-out points of validation instances and fits the
`posteriors.calibration` object to it.
"""

from __future__ import annotations

import numpy as np

from . import __version__
from .data import generate
from .errors import UserInputError
from .paths import file_digest
from .posteriors.calibration import (
    VALIDATION_SEED,
    Calibration,
    coverage,
    fit,
    mean_log_score,
)
from .sensing import Observations
from .training.sampler import ObservationSampler


def sensor_set(sampler: ObservationSampler, u: np.ndarray, m: int, seed) -> Observations:
    """`m` sensors of one instance at seeded uniform positions (`seed`, a sequence of ints),
    reading the field `u` with the sampler's noise."""
    dom = sampler.domain
    rng = np.random.default_rng(list(seed))
    x, cells, bary = sampler.points(rng, m)
    vals = np.einsum("kv,kv->k", bary, u[dom.triangles[cells]])
    return Observations(x, vals + sampler.sigma * rng.standard_normal(m), sampler.sigma)


def heldout_set(sampler: ObservationSampler, seed, n: int):
    """`(cells, bary, noise)`: `n` seeded held-out points and standard-normal noise draws."""
    rng = np.random.default_rng(list(seed))
    _, cells, bary = sampler.points(rng, n)
    return cells, bary, rng.standard_normal(n)


def heldout_predictive(
    posterior,
    surrogate,
    scenario,
    n_val: int,
    m_values,
    seed: int,
    draws: tuple[int, int],
    n_heldout: int,
    h: float | None = None,
    progress: bool = False,
):
    """Draws at held-out points for `n_val` instances of `seed` and each sensor count, seeded
    as `evaluate` seeds its sets: `{m: (pred (n_val, S*T, K), d (n_val, K))}`."""
    from tqdm.auto import tqdm

    dom = scenario.domain
    U = generate(scenario.name, n_val, seed, 1, False, **({} if h is None else {"h": h}))[
        "u"
    ].values
    sampler = ObservationSampler(dom, sigma=scenario.sigma)
    out = {}
    bar = tqdm(total=n_val * len(m_values), desc="calibration draws", disable=not progress)
    for m in m_values:
        P, D = [], []
        for i in range(n_val):
            obs = sensor_set(sampler, U[i], m, (seed, i, m))
            cells, bary, noise = heldout_set(sampler, (seed, i, m, 1), n_heldout)
            tri = dom.triangles[cells]
            D.append(np.einsum("kv,kv->k", bary, U[i][tri]) + scenario.sigma * noise)
            rng = np.random.default_rng([seed, i, m, 2])
            ps = posterior.sample(surrogate, obs, draws[0], draws[1], rng)
            fld = ps.field.reshape(-1, ps.field.shape[-1])
            P.append(np.einsum("kv,skv->sk", bary, fld[:, tri]))
            bar.update(1)
        out[m] = (np.array(P), np.array(D))
    bar.close()
    return out


def calibrate(
    model: str,
    scenario: str,
    checkpoint: str | None = None,
    n_val: int = 50,
    m_values=(5, 10, 20, 50, 100),
    seed: int = VALIDATION_SEED,
    draws: tuple[int, int] = (8, 4),
    n_heldout: int = 50,
    masks: str = "shared",
    h: float | None = None,
    progress: bool = True,
) -> dict:
    """Fit the MC-dropout calibration of a learned surrogate on validation instances; returns
    the record `write_calibration` stores (factors, digest, settings, per-m scores)."""
    import time

    from .models import load_surrogate
    from .posteriors.mc_dropout import MCDropoutPosterior
    from .scenarios import get_scenario

    if n_val < 1 or n_heldout < 1 or min(draws) < 1 or not m_values:
        raise UserInputError(
            f"need n_val, n_heldout >= 1, draws (S, T) >= 1 and sensor counts; got {n_val}, "
            f"{n_heldout}, {draws}, {m_values}"
        )
    t0 = time.perf_counter()
    sc = get_scenario(scenario, **({} if h is None else {"h": h}))
    sur = load_surrogate(model, sc, **({} if checkpoint is None else {"checkpoint": checkpoint}))
    post = MCDropoutPosterior(masks=masks)
    per_m = heldout_predictive(post, sur, sc, n_val, m_values, seed, draws, n_heldout, h, progress)
    pred = np.concatenate([p for p, _ in per_m.values()])
    d = np.concatenate([q for _, q in per_m.values()])
    cal = fit(pred, d, sc.sigma)
    table = {m: fit(p, q, sc.sigma) for m, (p, q) in per_m.items()}
    scores = {}
    for m, (p, q) in per_m.items():
        row = {}
        for key, c in (("raw", Calibration()), ("pooled", cal), ("by_m", table[m])):
            row[f"log_score_{key}"] = mean_log_score(p, q, sc.sigma, c.inflation, c.discrepancy)
            row[f"coverage90_{key}"] = coverage(p, q, sc.sigma, c.inflation, c.discrepancy)
        scores[str(m)] = row
    ms = sorted(table)
    return {
        "model": model,
        "scenario": scenario,
        "checkpoint": sur.checkpoint_path.name,  # the weights are identified by the digest
        "checkpoint_digest": file_digest(sur.checkpoint_path),
        "posterior": "mc_dropout",
        "masks": masks,
        "inflation": cal.inflation,  # pooled over the sensor counts
        "discrepancy": cal.discrepancy,
        "by_m": {
            "m": ms,
            "inflation": [table[m].inflation for m in ms],
            "discrepancy": [table[m].discrepancy for m in ms],
        },
        "sigma": sc.sigma,
        "validation": {
            "seed": seed,
            "n_instances": n_val,
            "m": list(m_values),
            "draws": list(draws),
            "n_heldout": n_heldout,
        },
        "scores": scores,
        "package_version": __version__,
        "seconds": round(time.perf_counter() - t0, 1),
    }
