"""Plug-ins: a study file's own components and installed packages' entry points reach the
workers of every executor; registering the same definition twice is a no-op, a clash fails.

Studies run on the tiny circle mesh (h = 0.2), 2 robots, 2 iterations, S = 4, T = 2.
"""

from __future__ import annotations

import os
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from infotaxis_bench import plugins
from infotaxis_bench.acquisitions import ACQUISITIONS, Acquisition
from infotaxis_bench.controllers.base import CONTROLLERS
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.base import SURROGATES
from infotaxis_bench.plugins import Plugins, PluginSource, load_entry_points, run_source
from infotaxis_bench.posteriors import POSTERIORS
from infotaxis_bench.scenarios.base import SCENARIOS
from infotaxis_bench.studies import Arm, Study, load_study

DOCS = Path(__file__).parents[1] / "docs" / "plugins.md"
EXAMPLE = re.search(r"```python\n(.*?)```", DOCS.read_text(), re.S).group(1)

OTHER_ACQUISITION = """
from infotaxis_bench.acquisitions import Acquisition, register_acquisition

@register_acquisition("spread_plus_mean")
class SpreadPlusMean(Acquisition):
    def utility(self, samples, rng):
        return samples.field.mean(axis=(0, 1))
"""


@pytest.fixture(autouse=True)
def clean_registries():
    """Plug-ins registered by a test leave no trace (conformance suites list every name)."""
    registries = (ACQUISITIONS, CONTROLLERS, POSTERIORS, SCENARIOS, SURROGATES)
    saved = [(r, dict(r._items), dict(r._origins)) for r in registries]
    run, modules = set(plugins._RUN), set(sys.modules)
    yield
    for r, items, origins in saved:
        r._items, r._origins = items, origins
    plugins._RUN.clear()
    plugins._RUN.update(run)
    for name in set(sys.modules) - modules:
        if name.startswith("tiny_plugin_pkg"):
            del sys.modules[name]


def without_wall_time(ds: xr.Dataset) -> xr.Dataset:
    return ds.drop_vars("wall_time")


def write_example(folder: Path) -> Path:
    path = folder / "my_study.py"
    path.write_text(EXAMPLE)
    return path


def test_a_study_files_acquisition_and_posterior_give_the_serial_result_on_every_executor(
    tmp_path,
):
    """The docs example under serial, processes and dask; the workers get the file's text,
    so it runs though the file is gone."""
    path = write_example(tmp_path)
    study = load_study(path)
    assert [a.acquisition for a in study.arms] == ["bald", "spread_plus_mean"]
    assert [a.posterior for a in study.arms] == ["gaussian", "tempered_gaussian"]
    serial = study.run(progress=False)
    path.unlink()  # as on a dask worker of another machine
    procs = study.run(executor="processes", workers=2, progress=False)
    xr.testing.assert_identical(without_wall_time(procs), without_wall_time(serial))
    dask = study.run(executor="dask", workers=2, progress=False)
    xr.testing.assert_identical(without_wall_time(dask), without_wall_time(serial))
    # the plug-in arm is not the built-in one under another name
    assert not np.array_equal(serial["w2"].isel(arm=0), serial["w2"].isel(arm=1))


def test_workers_are_shipped_the_text_and_run_it_once(tmp_path, monkeypatch):
    study = load_study(write_example(tmp_path))
    shipped = Plugins.needed(study)
    assert shipped.modules == ()
    assert [s.text for s in shipped.sources] == [EXAMPLE]  # one file for both plug-ins
    assert shipped.sources[0].path == str((tmp_path / "my_study.py").resolve())
    runs = []
    real = plugins.run_source
    monkeypatch.setattr(plugins, "run_source", lambda s: runs.append(s) or real(s))
    shipped.install()  # this process has run that text already (load_study)
    assert runs == []
    plugins._RUN.clear()  # a fresh worker (whose registries already hold the plug-ins)
    shipped.install()
    shipped.install()
    assert runs == list(shipped.sources)
    assert Plugins.needed(Study("builtin", arms=[Arm("bald", posterior="gaussian")])) == Plugins()


def test_the_same_file_imported_again_is_a_no_op_and_a_clash_fails_clearly(tmp_path):
    path = write_example(tmp_path)
    load_study(path)
    first = ACQUISITIONS.get("spread_plus_mean")
    load_study(path)  # the same file again
    copy = tmp_path / "copy"
    copy.mkdir()
    load_study(write_example(copy))  # the same text elsewhere (a worker's label)
    run_source(PluginSource("/nowhere/my_study.py", EXAMPLE))
    assert ACQUISITIONS.get("spread_plus_mean") is first
    assert POSTERIORS.origin("tempered_gaussian").text == EXAMPLE

    other = tmp_path / "other.py"
    other.write_text(OTHER_ACQUISITION)
    with pytest.raises(UserInputError) as err:
        run_source(PluginSource.read(other))
    message = str(err.value)
    assert "acquisition 'spread_plus_mean' is already registered" in message
    assert str(path.resolve()) in message and str(other.resolve()) in message
    assert "another name" in message
    assert ACQUISITIONS.get("spread_plus_mean") is first


def _interactive_acquisition(module: types.ModuleType, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "__main__", module)
    cls = type(
        "Mine",
        (Acquisition,),
        {"__module__": "__main__", "utility": lambda self, s, rng: s.field.mean(axis=(0, 1))},
    )
    ACQUISITIONS.register("mine_interactive")(cls)


def test_a_plugin_of_an_interactive_session_is_refused_before_workers_start(tmp_path, monkeypatch):
    _interactive_acquisition(types.ModuleType("__main__"), monkeypatch)  # no __file__
    study = Study(
        "interactive",
        arms=[Arm("mine", posterior="gaussian", acquisition="mine_interactive")],
        scenario_kwargs={"h": 0.2},
        n_robots=2,
        n_iterations=1,
        n_trials=1,
        n_source=4,
        n_field=2,
    )
    out = tmp_path / "res.nc"
    with pytest.raises(UserInputError, match="interactive session.*executor='serial'"):
        study.run(executor="processes", out=out, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_a_plugin_of_the_main_script_is_shipped_as_its_text(tmp_path, monkeypatch):
    script = tmp_path / "script.py"
    script.write_text("# the user's script\n")
    main = types.ModuleType("__main__")
    main.__file__ = str(script)
    _interactive_acquisition(main, monkeypatch)
    study = Study(
        "script", arms=[Arm("mine", posterior="gaussian", acquisition="mine_interactive")]
    )
    assert Plugins.needed(study) == Plugins((), (PluginSource.read(script),))


def _install_package(site: Path, body: str, entry_points: str, monkeypatch) -> None:
    """A package `tiny_plugin_pkg` with entry points, installed on sys.path."""
    (site / "tiny_plugin_pkg.py").write_text(body)
    info = site / "tiny_plugin_pkg-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tiny-plugin-pkg\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[infotaxis_bench.plugins]\n{entry_points}\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(plugins, "_ENTRY_POINTS_LOADED", False)


ENTRY_POINT_PACKAGE = """
import os

from infotaxis_bench.acquisitions import Acquisition, register_acquisition

def register():
    with open(os.environ["TINY_PLUGIN_CALLS"], "a") as fh:  # one line per call: its process
        fh.write(f"{os.getpid()}\\n")

    @register_acquisition("mean_field")
    class MeanField(Acquisition):
        def utility(self, samples, rng):
            return samples.field.mean(axis=(0, 1))
"""


def test_an_installed_packages_entry_point_registers_in_the_cli_and_in_workers(
    tmp_path, monkeypatch, capsys
):
    """The entry point is a function (importing its module registers nothing), so the pool's
    worker knows 'mean_field' only if it loaded the entry points itself."""
    _install_package(tmp_path, ENTRY_POINT_PACKAGE, "mean = tiny_plugin_pkg:register", monkeypatch)
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv("TINY_PLUGIN_CALLS", str(calls))  # the workers inherit it
    study_file = tmp_path / "study.py"
    study_file.write_text(
        "from infotaxis_bench.studies import Arm, Study\n"
        "study = Study('ep', arms=[Arm('mean', posterior='gaussian', acquisition='mean_field')],\n"
        "              scenario_kwargs={'h': 0.2}, n_robots=2, n_iterations=1, n_trials=1,\n"
        "              n_source=4, n_field=2)\n"
    )
    from infotaxis_bench.cli import main

    out = tmp_path / "res.nc"
    args = ["run", str(study_file), "--out", str(out), "--executor", "processes", "--quiet"]
    assert main([*args, "--workers", "1"]) == 0, capsys.readouterr().err
    assert "mean_field" in ACQUISITIONS
    assert ACQUISITIONS.origin("mean_field").module == "tiny_plugin_pkg"
    with xr.open_dataset(out) as ds:
        assert list(ds["label"].values) == ["mean"]
    pids = [int(v) for v in calls.read_text().split()]
    # once in this process, once in the one worker (which ran the trial: it loaded them itself)
    assert len(pids) == 2 and pids.count(os.getpid()) == 1, pids
    load_entry_points()  # once per process: not called again
    assert plugins._ENTRY_POINTS_LOADED
    assert [int(v) for v in calls.read_text().split()] == pids


def test_a_broken_entry_point_stops_the_cli_with_one_line(tmp_path, monkeypatch, capsys):
    _install_package(
        tmp_path, "raise ImportError('no numpy here')\n", "bad = tiny_plugin_pkg", monkeypatch
    )
    from infotaxis_bench.cli import main

    assert main(["run", str(tmp_path / "x.py"), "--out", str(tmp_path / "x.nc")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "plug-in 'bad' (tiny_plugin_pkg) of package tiny-plugin-pkg" in err
    assert "no numpy here" in err and "infotaxis_bench.plugins" in err
    assert not plugins._ENTRY_POINTS_LOADED  # reported again next time
