"""Predictive calibration of learned posteriors (posteriors/calibration.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.posteriors import PosteriorSamples
from infotaxis_bench.posteriors.calibration import (
    Calibration,
    calibration_path,
    coverage,
    fit,
    mean_log_score,
    resolve,
    write_calibration,
)


def test_apply_scales_the_spread_about_the_mean_and_adds_the_discrepancy_to_sigma(rng):
    ps = PosteriorSamples(rng.random((4, 10)), rng.normal(size=(4, 3, 10)), 0.02)
    out = Calibration(2.5, 0.05).apply(ps)
    np.testing.assert_allclose(out.field.mean(axis=(0, 1)), ps.field.mean(axis=(0, 1)))
    dev, dev0 = out.field - out.field.mean((0, 1)), ps.field - ps.field.mean((0, 1))
    np.testing.assert_allclose(dev, 2.5 * dev0)
    assert out.sigma == pytest.approx(math.hypot(0.02, 0.05))
    np.testing.assert_array_equal(out.source, ps.source)  # sources are left as drawn
    assert Calibration().apply(ps).sigma == ps.sigma


def test_fit_recovers_the_inflation_and_discrepancy_that_generated_the_readings():
    """Draws with point-to-point varying spread s_k, truths from N(mu, (a s_k)^2 + sigma^2 +
    tau^2): the log-score maximiser recovers (a, tau) — the method's identity test."""
    gen = np.random.default_rng(0)
    N, R, K, sigma, a, tau = 200, 256, 30, 0.02, 3.0, 0.05
    mu = gen.normal(size=(N, 1, K))
    s = gen.uniform(0.002, 0.06, size=(N, 1, K))
    pred = mu + s * gen.standard_normal((N, R, K))
    d = (mu + np.sqrt((a * s) ** 2 + sigma**2 + tau**2) * gen.standard_normal((N, 1, K)))[:, 0]
    cal = fit(pred, d, sigma)
    assert cal.inflation == pytest.approx(a, rel=0.1)
    assert cal.discrepancy == pytest.approx(tau, rel=0.1)
    assert mean_log_score(pred, d, sigma, cal.inflation, cal.discrepancy) > mean_log_score(
        pred, d, sigma, 1.0, 0.0
    )
    cover = coverage(pred, d, sigma, cal.inflation, cal.discrepancy)
    assert 0.87 < cover < 0.93  # calibrated: the 90 % interval holds 90 %


def test_a_calibrated_posterior_needs_no_correction():
    gen = np.random.default_rng(3)
    N, R, K, sigma = 200, 256, 20, 0.02
    mu = gen.normal(size=(N, 1, K))
    s = gen.uniform(0.01, 0.1, size=(N, 1, K))
    pred = mu + s * gen.standard_normal((N, R, K))
    truth = mu[:, 0] + s[:, 0] * gen.standard_normal((N, K))  # like one more draw
    cal = fit(pred, truth + sigma * gen.standard_normal((N, K)), sigma)
    assert cal.inflation == pytest.approx(1.0, abs=0.08)
    # a little extra width only: a mixture of R draws is a kernel estimate whose bandwidth
    # sigma is narrower than the spread, and the score rewards smoothing it
    assert cal.discrepancy < 0.75 * sigma


def test_resolve_refuses_bad_specs_and_files_for_other_weights(tmp_path):
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"weights v1")

    class Sur:
        checkpoint_path = ckpt

    with pytest.raises(UserInputError, match="no calibration"):
        resolve("auto", Sur())
    rec = {"inflation": 2.0, "discrepancy": 0.03, "checkpoint": str(ckpt)}
    from infotaxis_bench.paths import file_digest

    path = write_calibration(
        {**rec, "checkpoint_digest": file_digest(ckpt)}, calibration_path(ckpt)
    )
    assert path == calibration_path(ckpt) == tmp_path / "model.calibration.json"
    assert resolve("auto", Sur()) == Calibration(2.0, 0.03)
    assert resolve(str(path), Sur()) == Calibration(2.0, 0.03)
    assert resolve({"inflation": 1.5}, None) == Calibration(1.5, 0.0)
    ckpt.write_bytes(b"weights v2, retrained")
    with pytest.raises(UserInputError, match="was fitted for checkpoint digest"):
        resolve("auto", Sur())
    with pytest.raises(UserInputError, match="must be > 0"):
        resolve({"inflation": -1.0}, None)
    with pytest.raises(UserInputError, match="takes 'inflation' and 'discrepancy'"):
        resolve({"temperature": 2.0}, None)
    (tmp_path / "junk.json").write_text(json.dumps({"inflation": 2.0}))
    with pytest.raises(UserInputError, match="is not a calibration file"):
        resolve(str(tmp_path / "junk.json"), Sur())


def test_table_interpolates_in_log_m_and_holds_its_ends():
    from infotaxis_bench.posteriors.calibration import CalibrationTable

    t = CalibrationTable((5, 20, 80), (4.0, 2.0, 1.0), (0.08, 0.04, 0.02))
    assert t.at(20) == Calibration(2.0, 0.04)
    mid = t.at(10)  # halfway between 5 and 20 in log m
    assert mid.inflation == pytest.approx(math.sqrt(8.0))
    assert mid.discrepancy == pytest.approx(0.06)
    assert t.at(1) == t.at(5) and t.at(1000) == t.at(80)
    with pytest.raises(UserInputError, match="increasing"):
        CalibrationTable((20, 5), (1.0, 1.0), (0.0, 0.0))


def test_every_shipped_checkpoint_pairs_with_its_calibration_file():
    """The shipped calibration files name the checkpoint whose bytes they were fitted on: a
    re-shipped model without a refit calibration is caught here (and refused at use)."""
    import json

    from infotaxis_bench.models.checkpoint import DEFAULT_DIR
    from infotaxis_bench.paths import file_digest
    from infotaxis_bench.posteriors.calibration import calibration_path

    checkpoints = sorted(DEFAULT_DIR.glob("*.pt"))
    assert checkpoints, f"no shipped checkpoints in {DEFAULT_DIR}"
    for ckpt in checkpoints:
        cal = calibration_path(ckpt)
        assert cal.exists(), f"{ckpt.name} ships without a calibration file"
        rec = json.loads(cal.read_text())
        assert rec["checkpoint"] == ckpt.name
        assert rec["checkpoint_digest"] == file_digest(ckpt), f"{cal.name} is for other weights"
        assert rec["model"] == ckpt.stem.split("-")[0]
