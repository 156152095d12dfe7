"""Reports: tables reproduce stored numbers, figures are real PNGs, comparison and the demo."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy import stats

from infotaxis_bench.reports import load_entries, write_report
from infotaxis_bench.reports import tables as T
from infotaxis_bench.reports.figures import domain_of, utility_gradient

FIXTURES = Path(__file__).parent / "fixtures"
ACTIVE = FIXTURES / "active_small.nc"
GOSSIP = FIXTURES / "gossip_small.nc"
SURROGATE = FIXTURES / "surrogate_small.nc"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 5000, (path, len(data))  # a drawn figure, not an empty canvas


def assert_self_contained(files) -> None:
    html = files.html.read_text()
    imgs = re.findall(r'<img[^>]*src="([^"]+)"', html)
    assert len(imgs) == len(files.figures) > 0
    for src in imgs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == PNG_MAGIC
    md = files.markdown.read_text()
    for f in files.figures:
        assert_png(f)
        assert f"]({f.name})" in md
    assert not [p for p in files.out.iterdir() if p.name.endswith(".tmp")]  # atomic writes


def md_table(md: str, header_start: str) -> list[list[str]]:
    """The rows of the markdown table whose header line starts with `header_start`."""
    lines = md.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[i + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])  # cells may be empty
    return rows


# ---- statistics ----------------------------------------------------------------------------------
def test_mean_interval_is_the_student_t_interval(rng):
    x = rng.normal(3.0, 2.0, size=(4, 17))
    m, lo, hi, n = T.mean_interval(x, axis=1)
    for i in range(4):
        a, b = stats.t.interval(0.95, 16, loc=x[i].mean(), scale=stats.sem(x[i]))
        assert m[i] == pytest.approx(x[i].mean())
        assert (lo[i], hi[i]) == pytest.approx((a, b))
    assert np.all(n == 17)


def test_nonnegative_interval_is_clipped_at_zero():
    x = np.array([0.01, 0.02, 1.0])
    _, lo, hi, _ = T.mean_interval(x, axis=0)
    _, lo0, hi0, _ = T.mean_interval(x, axis=0, nonnegative=True)
    assert lo < 0 and lo0 == 0.0 and hi0 == hi


def test_mean_interval_ignores_nan_and_single_values():
    m, lo, hi, n = T.mean_interval(np.array([[1.0, np.nan, 3.0], [5.0, np.nan, np.nan]]), axis=1)
    assert m.tolist() == [2.0, 5.0] and n.tolist() == [2, 1]
    assert np.isfinite(lo[0]) and np.isnan(lo[1]) and np.isnan(hi[1])
    assert T.fmt_interval(m[1], lo[1], hi[1]) == "5"


def test_iterations_to_reach():
    its = np.arange(5)
    assert T.iterations_to_reach([1.0, 0.5, 0.4, 0.3, 0.2], its, 0.4) == 2
    assert T.iterations_to_reach([1.0, 0.9, 0.8, 0.7, 0.6], its, 0.4) is None


def test_ratio_interval_is_a_paired_95_percent_interval():
    """Against the delta method (the influence of pair i on mean(num) / mean(den) is
    `(num_i - r den_i) / mean(den)`): each half-width within 25 % of 1.96 standard errors, for
    independent sides and for sides that move together, where resampling pairs matters (an
    unpaired bootstrap is about 20x wider there)."""
    rng = np.random.default_rng(0)
    z = stats.norm.ppf(0.975)
    for paired in (False, True):
        den = rng.lognormal(1, 0.3, 50)
        num = 0.5 * den * rng.lognormal(0, 0.02, 50) if paired else rng.lognormal(0, 0.3, 50)
        r, lo, hi = T.ratio_interval(num, den)
        assert r == pytest.approx(num.mean() / den.mean())
        se = np.std(num - r * den, ddof=1) / np.sqrt(len(num)) / den.mean()
        assert (r - lo) / (z * se) == pytest.approx(1.0, abs=0.25), paired
        assert (hi - r) / (z * se) == pytest.approx(1.0, abs=0.25), paired
        assert T.ratio_interval(num, den) == (r, lo, hi)  # fixed seed: deterministic


# ---- active-sensing report on the stored fixture -------------------------------------------------
def test_report_table_format_snapshot(tmp_path):
    """A format snapshot, not a check of the numbers: `fixtures/expected_w2_table.md` was
    written by this code, so it pins only the layout (columns, significant figures, interval
    style) against unintended change. The numbers are checked against a recomputation from
    the stored file in `test_w2_table_matches_numbers_recomputed_from_the_file`. After a
    deliberate format change, rewrite the snapshot and review its diff."""
    files = write_report([ACTIVE], tmp_path / "r")
    md = files.markdown.read_text()
    expected = (FIXTURES / "expected_w2_table.md").read_text().strip()
    assert expected in md


def test_w2_table_matches_numbers_recomputed_from_the_file(tmp_path):
    ds = xr.load_dataset(ACTIVE)
    files = write_report([ACTIVE], tmp_path / "r")
    rows = md_table(files.markdown.read_text(), "| iteration |")
    labels = [str(v) for v in ds["label"].values]
    assert len(rows) == ds.sizes["iteration"]
    for j, row in enumerate(rows):
        assert int(row[0]) == int(ds["iteration"].values[j])
        for a, lab in enumerate(labels):
            w = ds["w2"].isel(arm=a, iteration=j).values
            w = w[np.isfinite(w)]
            lo, hi = stats.t.interval(0.95, len(w) - 1, loc=w.mean(), scale=stats.sem(w))
            lo = max(lo, 0.0)  # W2 >= 0: the report clips the lower end
            got = re.match(r"(\S+) \[(\S+), (\S+)\]", row[1 + a]).groups()
            assert [float(g) for g in got] == pytest.approx([w.mean(), lo, hi], rel=5e-3), lab


def test_iterations_to_reach_column(tmp_path):
    ds = xr.load_dataset(ACTIVE)
    files = write_report([ACTIVE], tmp_path / "r")
    md = files.markdown.read_text()
    header = next(line for line in md.splitlines() if line.startswith("| arm |"))
    col = [c.strip() for c in header.strip("|").split(" | ")].index("iterations to reach target")
    rows = md_table(md, "| arm |")
    mean = ds["w2"].mean("trial").transpose("arm", "iteration").values
    target = mean[:, 1].min()
    for a, row in enumerate(rows):
        hit = np.flatnonzero(mean[a] <= target * (1 + 1e-12))
        want = str(int(hit[0])) if len(hit) else "not reached"
        assert row[col] == want, row


def _winner(md: str) -> str:
    return re.search(r"Winner: (\S+), with the lowest mean final W2", md).group(1)


def test_active_report_files(tmp_path):
    files = write_report([ACTIVE], tmp_path / "r")
    names = {f.name for f in files.figures}
    assert {"error_vs_iteration.png", "trial_map.png", "utility_map.png"} <= names
    assert_self_contained(files)
    cfg = (files.out / "config.json").read_text()
    assert '"study_type": "active_sensing"' in cfg
    # the winner is the arm of the lowest mean final W2 in the file, wherever it stands
    ds = xr.load_dataset(ACTIVE)
    final = ds["w2"].isel(iteration=-1).mean("trial").values
    assert _winner(files.markdown.read_text()) == str(ds["label"].values[np.argmin(final)])
    shuffled = tmp_path / "shuffled.nc"
    order = [1, 2, 0]
    assert np.argmin(final[order]) != 0  # the winner is no longer the first arm
    ds.isel(arm=order).to_netcdf(shuffled)
    md = write_report([shuffled], tmp_path / "s").markdown.read_text()
    assert _winner(md) == str(ds["label"].values[np.argmin(final)])


def test_report_is_a_function_of_the_file(tmp_path):
    a = write_report([ACTIVE], tmp_path / "a")
    b = write_report([ACTIVE], tmp_path / "b")
    assert a.markdown.read_text() == b.markdown.read_text()
    for fa, fb in zip(a.figures, b.figures, strict=True):
        assert fa.read_bytes() == fb.read_bytes()


def test_gossip_sections(tmp_path):
    files = write_report([GOSSIP], tmp_path / "g")
    names = {f.name for f in files.figures}
    assert {"gossip_errors.png", "knowledge_vs_lag.png"} <= names
    md = files.markdown.read_text()
    assert "per-robot error against the centralised error" in md
    ds = xr.load_dataset(GOSSIP)
    # the team's value per trial first (robots of one trial are not independent), then a
    # t interval over trials; the knowledge interval is clipped to [0, 1]
    k = ds["knowledge"].isel(arm=1).transpose("lag", "trial", "robot").values
    rows = md_table(md, "| lag |")
    assert len(rows) == ds.sizes["lag"]
    for j, row in enumerate(rows):
        want = _t_interval(k[j].mean(1))
        want[2] = min(want[2], 1.0)
        assert _cell(row[1]) == pytest.approx(want, rel=5e-3), j
    w = ds["w2_robot"].isel(arm=1).transpose("iteration", "trial", "robot").values
    central = ds["w2"].isel(arm=0).transpose("iteration", "trial").values
    rows = md_table(md, "| iteration | gossip: per-robot W2")
    assert len(rows) == ds.sizes["iteration"]
    for j, row in enumerate(rows):
        assert _cell(row[1]) == pytest.approx(_t_interval(w[j].mean(1)), rel=5e-3), j
        per_robot = w[j].mean(0)  # each robot's mean over trials
        lo, hi = (float(v) for v in row[2].split(" – "))
        assert (lo, hi) == pytest.approx((per_robot.min(), per_robot.max()), rel=5e-3), j
        assert _cell(row[3]) == pytest.approx(_t_interval(central[j]), rel=5e-3), j
    assert_self_contained(files)


def test_multi_file_comparison(tmp_path):
    files = write_report([ACTIVE, GOSSIP], tmp_path / "cmp")
    md = files.markdown.read_text()
    header = next(line for line in md.splitlines() if line.startswith("| iteration |"))
    for col in ("active_small: bald", "active_small: random", "gossip_small: gossip"):
        assert col in header
    # every cell is its own file's arm's mean W2 at that iteration; past a file's last
    # iteration its cells are empty
    cols = [c.strip() for c in header.strip("|").split(" | ")]
    rows = md_table(md, "| iteration |")
    files_ds = {"active_small": xr.load_dataset(ACTIVE), "gossip_small": xr.load_dataset(GOSSIP)}
    assert len(rows) == max(d.sizes["iteration"] for d in files_ds.values())
    for c, col in enumerate(cols[1:], start=1):
        name, label = col.split(": ")
        ds = files_ds[name]
        arm = [str(v) for v in ds["label"].values].index(label)
        mean = ds["w2"].isel(arm=arm).mean("trial").values
        for j, row in enumerate(rows):
            if j < len(mean):
                assert float(row[c].split()[0]) == pytest.approx(mean[j], rel=5e-3), (col, j)
            else:
                assert row[c] == "", (col, j)
    names = {f.name for f in files.figures}
    assert {
        "error_vs_iteration.png",
        "active_small-trial_map.png",
        "gossip_small-trial_map.png",
        "gossip_small-gossip_errors.png",
    } <= names
    assert_self_contained(files)


def test_rewriting_a_report_removes_its_stale_figures_only(tmp_path):
    out = tmp_path / "r"
    first = write_report([ACTIVE, GOSSIP], out)
    stale = out / "gossip_small-gossip_errors.png"
    assert stale in first.figures
    (out / "notes.txt").write_text("mine")  # a user's file in the report folder
    second = write_report([ACTIVE], out)
    assert not stale.exists()  # that figure belonged to the earlier report only
    assert (out / "notes.txt").read_text() == "mine"
    on_disk = {p.name for p in out.glob("*.png")}
    assert on_disk == {f.name for f in second.figures}


def test_same_file_twice_gets_distinct_names():
    entries = load_entries([ACTIVE, ACTIVE])
    assert [e.name for e in entries] == ["active_small", "active_small-2"]


# ---- surrogate evaluation ------------------------------------------------------------------------
def _t_interval(w: np.ndarray) -> list[float]:
    """Mean and 95 % Student-t interval of `w`, the lower end clipped at 0 (errors >= 0)."""
    lo, hi = stats.t.interval(0.95, len(w) - 1, loc=w.mean(), scale=stats.sem(w))
    return [w.mean(), max(lo, 0.0), hi]


def _cell(text: str) -> list[float]:
    """`'0.0103 [0.00716, 0.0135]'` -> `[0.0103, 0.00716, 0.0135]`."""
    return [float(g) for g in re.match(r"(\S+) \[(\S+), (\S+)\]", text).groups()]


def test_surrogate_report(tmp_path):
    """Every row of the Table-I, ratio and forward-model tables against the stored numbers:
    per (model, m) the t intervals of W2^2 and of W2 (its own per-instance values, not the
    root of the W2^2 mean), the ratio of means to the last model, and n/a where a model has
    no forward error."""
    ds = xr.load_dataset(SURROGATE)
    files = write_report([SURROGATE], tmp_path / "s")
    md = files.markdown.read_text()
    names = [str(v) for v in ds["model"].values]
    ms = [int(v) for v in ds["m"].values]
    rows = md_table(md, "| model |")
    assert [(r[0], int(r[1])) for r in rows] == [(n, m) for m in ms for n in names]
    fwd = md_table(md, "| model | sensors m | field error")
    for row, f in zip(rows, fwd, strict=True):
        sel = ds.sel(model=row[0], m=int(row[1]))
        assert _cell(row[2]) == pytest.approx(_t_interval(sel["w2_sq"].values), rel=5e-3)
        assert _cell(row[3]) == pytest.approx(_t_interval(sel["w2"].values), rel=5e-3)
        assert int(row[4]) == ds.sizes["test"]
        assert (f[0], f[1]) == (row[0], row[1])
        assert _cell(f[2]) == pytest.approx(_t_interval(sel["field_error"].values), rel=5e-3)
        e = sel["forward_error"].values
        if np.isnan(e).all():
            assert f[3] == "n/a"
        else:
            assert _cell(f[3]) == pytest.approx(_t_interval(e), rel=5e-3)
    ratio = md_table(md, "| models |")
    assert len(ratio) == len(ms)
    for row, m in zip(ratio, ms, strict=True):
        assert row[0] == f"{names[0]} / {names[1]}" and int(row[1]) == m
        for col, var in ((2, "w2_sq"), (3, "w2")):
            c, t = (ds[var].sel(model=n, m=m).values for n in names)
            r, lo, hi = _cell(row[col])
            assert r == pytest.approx(c.mean() / t.mean(), rel=5e-3) and lo < r < hi
    assert "Forward-model error" in md
    assert {"error_histograms.png", "error_vs_m.png"} <= {f.name for f in files.figures}
    assert_self_contained(files)


def test_surrogate_ratios_divide_by_the_named_baseline(tmp_path):
    """With two transformers in one file (an old and a retrained one), the ratio table divides
    by the one the `baseline` attribute names, not by the first transformer."""
    ds = xr.load_dataset(SURROGATE)
    new = ds.sel(model=["transformer"]).assign_coords(model=["transformer_v3"])
    new["w2_sq"] = new["w2_sq"] * 2.0
    both = xr.concat([ds, new], dim="model")
    both = both.assign_coords(model=np.array(["cnwf", "transformer", "transformer_v3"], object))
    both.attrs = dict(ds.attrs)
    for baseline, t in ((None, "transformer"), ("transformer_v3", "transformer_v3")):
        if baseline:
            both.attrs["baseline"] = baseline
        path = tmp_path / f"{t}.nc"
        both.to_netcdf(path)
        rows = md_table(write_report([path], tmp_path / t).markdown.read_text(), "| models |")
        assert rows and all(r[0].endswith(f" / {t}") for r in rows)
        for r in (r for r in rows if r[0] == f"cnwf / {t}"):
            c, b = (both["w2_sq"].sel(model=n, m=int(r[1])).values for n in ("cnwf", t))
            assert _cell(r[2])[0] == pytest.approx(c.mean() / b.mean(), rel=5e-3)


def test_surrogate_report_shows_posterior_scores_when_present(tmp_path):
    ds = xr.load_dataset(SURROGATE)
    rng = np.random.default_rng(0)
    shape = ds["w2_sq"].shape
    dims = ds["w2_sq"].dims
    for k in ("post_w2_sq", "post_mean_w2_sq", "spread_w2_sq", "coverage90"):
        ds[k] = (dims, rng.uniform(0.1, 0.9, shape))
    ds["log_score"] = (dims, rng.normal(-2.0, 0.3, shape))
    names = [str(v) for v in ds["model"].values]
    ds.attrs["posteriors"] = json.dumps({n: "mc_dropout" for n in names})
    path = tmp_path / "post.nc"
    ds.to_netcdf(path)
    md = write_report([path], tmp_path / "s").markdown.read_text()
    assert "## Posteriors" in md
    rows = md_table(md, "| model (posterior) |")
    assert [(r[0], int(r[1])) for r in rows] == [
        (f"{n} (mc_dropout)", int(m)) for m in ds["m"].values for n in names
    ]
    for row in rows:
        sel = ds.sel(model=row[0].split()[0], m=int(row[1]))
        for col, var in ((2, "post_w2_sq"), (3, "post_mean_w2_sq"), (4, "spread_w2_sq")):
            assert _cell(row[col]) == pytest.approx(_t_interval(sel[var].values), rel=5e-3)
        ratio = sel.post_mean_w2_sq.mean() / sel.spread_w2_sq.mean()
        assert float(row[5]) == pytest.approx(float(ratio), rel=5e-3)  # 3 significant digits
        for col, var in ((6, "log_score"), (7, "coverage90")):  # not clipped at 0
            v = sel[var].values
            lo, hi = stats.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=stats.sem(v))
            assert _cell(row[col]) == pytest.approx([v.mean(), lo, hi], rel=5e-3), var
    # a model scored without draws at some m (joined from another run) has no row there
    for k in ("post_w2_sq", "post_mean_w2_sq", "spread_w2_sq", "coverage90", "log_score"):
        ds[k].loc[{"model": names[1], "m": int(ds["m"][0])}] = np.nan
    ds.to_netcdf(tmp_path / "joined.nc")
    md = write_report([tmp_path / "joined.nc"], tmp_path / "j").markdown.read_text()
    rows = md_table(md, "| model (posterior) |")
    assert len(rows) == len(names) * ds.sizes["m"] - 1
    assert (f"{names[1]} (mc_dropout)", str(int(ds["m"][0]))) not in {(r[0], r[1]) for r in rows}
    # an evaluation without posterior scores has no such section
    plain = write_report([SURROGATE], tmp_path / "p").markdown.read_text()
    assert "## Posteriors" not in plain


# ---- the information gradient --------------------------------------------------------------------
def test_utility_gradient_of_a_linear_field_is_exact():
    ds = xr.load_dataset(ACTIVE)
    dom = domain_of(ds)
    u = 2.0 * ds["x"].values - 3.0 * ds["y"].values + 1.0
    xy = np.array([[0.1, 0.2], [-0.3, 0.0], [0.4, -0.4]])
    assert utility_gradient(dom, u, xy) == pytest.approx(np.tile([2.0, -3.0], (3, 1)))


# ---- the demo, end to end ------------------------------------------------------------------------
@pytest.mark.slow
def test_demo_end_to_end(tmp_path):
    from infotaxis_bench.commands import demo

    res = demo.run_demo(
        trials=1,
        iterations=1,
        h=0.2,
        n_robots=2,
        n_source=4,
        n_field=2,
        executor="serial",
        out=tmp_path,
        quiet=True,
    )
    ds = xr.load_dataset(tmp_path / "results.nc")
    assert ds.attrs["study_type"] == "active_sensing"
    # no CNWF checkpoint for this mesh: the exact-posterior arms only
    assert [str(v) for v in ds["label"].values] == ["smc-bald", "smc-variance", "smc-random"]
    assert set(ds["posterior"].values.tolist()) == {"smc"}
    assert ds.sizes["iteration"] == 2 and ds.sizes["robot"] == 2
    assert np.all(np.isfinite(ds["w2"].values))
    assert (tmp_path / "report.md").exists() and (tmp_path / "report.html").exists()
    assert len(res.report.figures) >= 3
    assert_self_contained(res.report)
    assert "On the exact posterior (exact@smc): winner smc-" in res.summary
    assert res.surrogate == "none" and "did not load" in res.summary
    # the same call again reuses the stored results
    again = demo.run_demo(
        trials=1,
        iterations=1,
        h=0.2,
        n_robots=2,
        n_source=4,
        n_field=2,
        executor="serial",
        out=tmp_path,
        quiet=True,
    )
    assert again.reused
    assert again.dataset["w2"].values.tolist() == ds["w2"].values.tolist()


@pytest.mark.slow
def test_demo_runs_on_the_shipped_cnwf(tmp_path):
    """On the default mesh the demo runs the shipped CNWF with MC dropout (the paper's method)
    next to the exact posterior, and says how far the one is from the other."""
    from infotaxis_bench.commands import demo

    res = demo.run_demo(
        trials=1,
        iterations=1,
        n_robots=2,
        n_source=2,
        n_field=2,
        executor="serial",
        out=tmp_path,
        quiet=True,
    )
    assert res.surrogate == "cnwf"
    ds = res.dataset
    assert [str(v) for v in ds["label"].values] == [
        "cnwf-bald",
        "cnwf-random",
        "smc-bald",
        "smc-variance",
        "smc-random",
    ]
    assert set(ds["surrogate"].values.tolist()) == {"cnwf", "exact"}
    assert set(ds["posterior"].values.tolist()) == {"mc_dropout", "smc"}
    assert np.all(np.isfinite(ds["w2"].values)) and bool(ds["converged"].all())
    # the numbers the summary states are the dataset's: each group's winner is its arm of
    # least final W2 and states that W2; the ratio is cnwf-bald's over smc-bald's
    import re

    final = dict(
        zip(
            [str(v) for v in ds["label"].values],
            ds["w2"].isel(iteration=-1).mean("trial").values.astype(float),
            strict=True,
        )
    )
    for group, prefix in (
        ("cnwf + mc_dropout", "cnwf-"),
        ("the exact posterior (exact@smc)", "smc-"),
    ):
        m = re.search(
            rf"On {re.escape(group)}: winner (\S+), final W2 ([0-9][0-9.e+-]*[0-9])", res.summary
        )
        assert m is not None, res.summary
        arms = {k: v for k, v in final.items() if k.startswith(prefix)}
        assert m.group(1) == min(arms, key=arms.get)
        assert float(m.group(2)) == pytest.approx(arms[m.group(1)], rel=5e-3)
    m = re.search(
        r"The paper's method \(cnwf-bald\) ends at ([0-9.]+)x the error of BALD on the exact "
        r"posterior \(([0-9.]+) vs ([0-9.]+)\)",
        res.summary,
    )
    assert m is not None, res.summary
    ratio, ours, limit = (float(g) for g in m.groups())
    assert ours == pytest.approx(final["cnwf-bald"], abs=5e-4)
    assert limit == pytest.approx(final["smc-bald"], abs=5e-4)
    assert ratio == pytest.approx(final["cnwf-bald"] / final["smc-bald"], abs=0.05)
    assert_self_contained(res.report)
