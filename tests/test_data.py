"""Datasets: schema, netCDF round trip, determinism, workers, CLI refusals, atomic writes."""

from __future__ import annotations

import netCDF4
import numpy as np
import pytest
import xarray as xr
from conftest import TINY_H

from infotaxis_bench import __version__
from infotaxis_bench.cli import main
from infotaxis_bench.data import generate, load_dataset, write_dataset
from infotaxis_bench.errors import UserInputError


@pytest.fixture(scope="module")
def circle_ds() -> xr.Dataset:
    return generate("circle", 6, seed=3, h=TINY_H["circle"])


@pytest.fixture(scope="module")
def hallway_ds() -> xr.Dataset:
    return generate("hallway", 4, seed=3, h=TINY_H["hallway"])


def _check_schema(ds: xr.Dataset, n: int, flow_var: str) -> None:
    sizes = ds.sizes
    assert sizes["sample"] == n and sizes["vertex"] == 3 and sizes["component"] == 2
    assert sizes["source"] == 5
    nodes, cells = sizes["node"], sizes["cell"]
    assert ds["x"].dims == ds["y"].dims == ("node",)
    expected = {
        "triangles": ("cell", "vertex"),
        "boundary": ("node",),
        "f": ("sample", "node"),
        "u": ("sample", "node"),
        "velocity": ("sample", "node", "component"),
        "source_xy": ("sample", "source", "component"),
        "n_sources": ("sample",),
    }
    for name, dims in expected.items():
        assert ds[name].dims == dims, name
    assert np.issubdtype(ds["triangles"].dtype, np.integer)
    assert ds["triangles"].values.max() < nodes and len(ds["triangles"]) == cells
    assert ds["boundary"].dtype == bool
    ns = ds["n_sources"].values
    assert np.all((1 <= ns) & (ns <= 5))
    xy = ds["source_xy"].values
    for i, k in enumerate(ns):  # NaN padding after the real sources
        assert np.isfinite(xy[i, :k]).all() and np.isnan(xy[i, k:]).all()
    mass = (ds["weights"] * ds["f"]).sum("node").values
    np.testing.assert_allclose(mass, 1.0, rtol=1e-12)
    assert flow_var in ds
    for key in ("scenario", "Pe", "mesh_h", "mesh_hash", "seed", "package_version"):
        assert key in ds.attrs, key
    assert ds.attrs["package_version"] == __version__


def test_circle_schema(circle_ds):
    _check_schema(circle_ds, 6, "theta")
    assert circle_ds["theta"].dims == ("sample",)
    assert circle_ds.attrs["scenario"] == "circle" and circle_ds.attrs["seed"] == 3


def test_hallway_schema(hallway_ds):
    _check_schema(hallway_ds, 4, "open_outlets")
    oo = hallway_ds["open_outlets"]
    assert oo.dims == ("sample", "outlet") and oo.shape == (4, 6) and oo.dtype == bool
    assert oo.values.any(axis=1).all()


def test_sample_i_is_the_scenarios_instance_of_the_ith_spawned_seed(circle_ds, hallway_ds):
    """What a row holds: the instance `scenario.sample(default_rng(SeedSequence(seed).spawn(n)
    [i]))`, each field in its place (source centres and amplitudes, NaN padded; the flow's
    parameter and velocity; f and u)."""
    from infotaxis_bench.scenarios import get_scenario

    for ds, name in ((circle_ds, "circle"), (hallway_ds, "hallway")):
        sc = get_scenario(name, h=TINY_H[name])
        seeds = np.random.SeedSequence(3).spawn(ds.sizes["sample"])
        for i, seed in enumerate(seeds):
            inst = sc.sample(np.random.default_rng(seed))
            row = ds.isel(sample=i)
            k = int(row["n_sources"])
            assert k == len(inst.source_xy)
            np.testing.assert_array_equal(row["source_xy"].values[:k], inst.source_xy)
            np.testing.assert_array_equal(row["source_amplitude"].values[:k], inst.amplitudes)
            assert np.isnan(row["source_amplitude"].values[k:]).all()
            np.testing.assert_array_equal(row["f"].values, inst.f)
            np.testing.assert_array_equal(row["u"].values, inst.u)
            np.testing.assert_array_equal(row["velocity"].values, inst.velocity)
            if name == "circle":
                assert float(row["theta"]) == inst.flow.params["theta"]
            else:
                mask = row["open_outlets"].values
                np.testing.assert_array_equal(mask, inst.flow.params["open_outlets"])
                np.testing.assert_array_equal(row["velocity"].values, sc.velocity(mask))
        # and the mesh it lives on
        np.testing.assert_array_equal(np.column_stack([ds["x"], ds["y"]]), sc.domain.points)
        np.testing.assert_array_equal(ds["triangles"].values, sc.domain.triangles)
        np.testing.assert_array_equal(ds["weights"].values, sc.domain.weights)
        np.testing.assert_array_equal(ds["boundary"].values, sc.domain.boundary)


def test_netcdf_round_trip(circle_ds, tmp_path):
    path = write_dataset(circle_ds, tmp_path / "c.nc")
    back = load_dataset(path)
    xr.testing.assert_identical(back, circle_ds)
    # readable without this package or xarray
    with netCDF4.Dataset(path) as nc:
        assert nc.dimensions["sample"].size == 6
        np.testing.assert_array_equal(nc["u"][:], circle_ds["u"].values)
        assert nc.getncattr("scenario") == "circle"


def test_hallway_round_trip(hallway_ds, tmp_path):
    back = load_dataset(write_dataset(hallway_ds, tmp_path / "h.nc"))
    xr.testing.assert_identical(back, hallway_ds)


def test_same_seed_same_dataset(circle_ds):
    again = generate("circle", 6, seed=3, h=TINY_H["circle"])
    xr.testing.assert_identical(again, circle_ds)
    other = generate("circle", 6, seed=4, h=TINY_H["circle"])
    assert not np.array_equal(other["u"].values, circle_ds["u"].values)


def test_workers_do_not_change_the_dataset():
    one = generate("circle", 9, seed=8, workers=1, h=TINY_H["circle"])
    two = generate("circle", 9, seed=8, workers=2, h=TINY_H["circle"])
    xr.testing.assert_identical(one, two)


@pytest.mark.parametrize("n", [0, -3])
def test_nonpositive_n_refused(n, tmp_path):
    with pytest.raises(UserInputError, match="positive integer"):
        generate("circle", n, h=TINY_H["circle"])
    out = tmp_path / "x.nc"
    assert main(["generate", "--n", str(n), "--h", str(TINY_H["circle"]), "--out", str(out)]) == 2
    assert not out.exists()


def test_unknown_scenario_on_the_cli(tmp_path, capsys):
    out = tmp_path / "x.nc"
    assert main(["generate", "--scenario", "square", "--n", "2", "--out", str(out), "--quiet"]) == 2
    assert "known: circle, hallway" in capsys.readouterr().err


def test_existing_output_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "d.nc"
    out.write_bytes(b"precious")
    args = ["generate", "--n", "2", "--h", str(TINY_H["circle"]), "--out", str(out), "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--overwrite" in err
    assert out.read_bytes() == b"precious"
    assert main([*args, "--overwrite"]) == 0
    assert load_dataset(out).sizes["sample"] == 2
    with pytest.raises(UserInputError, match="exists"):
        write_dataset(load_dataset(out), out)


def test_wrong_suffix_refused(circle_ds, tmp_path):
    with pytest.raises(UserInputError, match=r"\.nc"):
        write_dataset(circle_ds, tmp_path / "d.csv")


def test_exception_during_generation_leaves_no_file(tmp_path, monkeypatch):
    from infotaxis_bench.scenarios import Circle

    calls = {"n": 0}
    original = Circle.sample

    def flaky(self, rng, n_sources=None):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("boom")
        return original(self, rng, n_sources)

    monkeypatch.setattr(Circle, "sample", flaky)
    out = tmp_path / "d.nc"
    with pytest.raises(RuntimeError, match="boom"):
        main(["generate", "--n", "5", "--h", str(TINY_H["circle"]), "--out", str(out), "--quiet"])
    assert list(tmp_path.iterdir()) == []


def test_interrupted_write_leaves_no_file(tmp_path, monkeypatch):
    def half_write(self, path, *args, **kwargs):
        with open(path, "wb") as fh:
            fh.write(b"CDF\x01 partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(xr.Dataset, "to_netcdf", half_write)
    out = tmp_path / "d.nc"
    rc = main(["generate", "--n", "2", "--h", str(TINY_H["circle"]), "--out", str(out), "--quiet"])
    assert rc == 130
    assert list(tmp_path.iterdir()) == []  # neither the file nor a temporary


def test_load_dataset_errors(tmp_path):
    with pytest.raises(UserInputError, match="does not exist"):
        load_dataset(tmp_path / "missing.nc")
    bad = tmp_path / "bad.nc"
    bad.write_bytes(b"junk")
    with pytest.raises(UserInputError, match="not a readable netCDF"):
        load_dataset(bad)
    other = tmp_path / "other.nc"
    xr.Dataset({"a": ("t", np.arange(3))}).to_netcdf(other)
    with pytest.raises(UserInputError, match="missing"):
        load_dataset(other)


def test_training_sensor_layouts(tiny_circle):
    """`uniform` sets are the original draws (no extra random numbers, so earlier runs resume
    bit for bit); `mixed` sets are half clustered, every point inside with its own barycentric
    coordinates reproducing its position; an unknown layout is refused."""
    from infotaxis_bench.errors import UserInputError
    from infotaxis_bench.training.sampler import ObservationSampler

    dom = tiny_circle.domain
    u = np.random.default_rng(0).random((40, dom.n))
    uni = ObservationSampler(dom)
    x, _, mask = uni.sample(np.random.default_rng(5), u, m=12)
    rng = np.random.default_rng(5)
    for b in range(3):  # the same stream as drawing the points one set at a time
        xb, _, _ = uni.points(rng, 12)
        rng.standard_normal(12)
        np.testing.assert_array_equal(x[b], xb)
    mixed = ObservationSampler(dom, layout="mixed")
    spreads = []
    for b in range(40):
        xb, cells, bary = mixed.clustered(np.random.default_rng(b), 12)
        assert np.all(cells >= 0)
        back = np.einsum("kv,kvd->kd", bary, dom.points[dom.triangles[cells]])
        np.testing.assert_allclose(back, xb, atol=1e-9)
        spreads.append(xb.std(0).sum())
    uniform_spread = np.mean([x[b].std(0).sum() for b in range(40)])
    assert np.median(spreads) < 0.8 * uniform_spread  # clustered sets are tighter
    xm, _, mm = mixed.sample(np.random.default_rng(5), u, m=12)
    assert mm.all() and not np.allclose(xm, x)
    with pytest.raises(UserInputError, match="sensor layout must be one of"):
        ObservationSampler(dom, layout="grid")
