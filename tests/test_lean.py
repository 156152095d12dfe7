"""The exact path without torch: a study, an `evaluate` and a gossip run on `exact@smc`, each in
a fresh process, never import torch or pyro; the registries still list every name, promised
names resolve on lookup and refuse impostors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.registry import Registry

HEAVY = ("torch", "pyro")
CFG = {"n_particles": 32, "n_moves": 1, "n_angles": 16}


def _study_file(tmp_path, name: str, controller: str) -> str:
    path = tmp_path / f"{name}.py"
    path.write_text(
        textwrap.dedent(
            f"""
            from infotaxis_bench.studies import Arm, Study

            study = Study(
                name={name!r},
                arms=[Arm("a", surrogate="exact", posterior="smc", controller={controller!r},
                          posterior_config={CFG!r})],
                scenario="circle",
                scenario_kwargs={{"h": 0.2}},
                n_robots=2,
                n_iterations=1,
                n_trials=1,
                n_source=4,
                n_field=1,
                seed=5,
            )
            """
        )
    )
    return str(path)


def _cli_modules(argv: list[str]) -> dict:
    """Run the CLI with `argv` in a fresh interpreter; return its exit code and which of
    `HEAVY` it had imported at the end."""
    code = textwrap.dedent(
        f"""
        import json, sys
        from infotaxis_bench.cli import main
        rc = main({argv!r})
        print(json.dumps({{"rc": rc, "heavy": [m for m in {HEAVY!r} if m in sys.modules]}}))
        """
    )
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_study_on_exact_smc_never_imports_torch(tmp_path):
    study = _study_file(tmp_path, "lean_study", "global_waypoint")
    got = _cli_modules(["run", study, "--executor", "serial", "--out", str(tmp_path / "s.nc")])
    assert got == {"rc": 0, "heavy": []}


def test_an_evaluate_of_exact_smc_never_imports_torch(tmp_path):
    argv = ["evaluate", "--models", "exact@smc", "--n-test", "1", "--m", "5", "--h", "0.2"]
    argv += [
        "--draws",
        "8,1",
        "--heldout",
        "2",
        "--posterior-config",
        f"exact@smc={json.dumps(CFG)}",
    ]
    got = _cli_modules([*argv, "--quiet", "--out", str(tmp_path / "e.nc")])
    assert got == {"rc": 0, "heavy": []}


def test_a_gossip_run_on_exact_smc_never_imports_torch(tmp_path):
    study = _study_file(tmp_path, "lean_gossip", "gossip")
    got = _cli_modules(["run", study, "--executor", "serial", "--out", str(tmp_path / "g.nc")])
    assert got == {"rc": 0, "heavy": []}


def test_process_workers_never_import_torch(tmp_path):
    """Under `processes` the trials run in spawned workers: a plug-in acquisition shipped to
    them refuses to run where torch or pyro is loaded."""
    study = _study_file(tmp_path, "lean_workers", "global_waypoint")
    text = open(study).read().replace('Arm("a", ', 'Arm("a", acquisition="bald_no_torch", ')
    plugin = textwrap.dedent(
        """
        import sys

        from infotaxis_bench.acquisitions import register_acquisition
        from infotaxis_bench.acquisitions.bald import BALD
        from infotaxis_bench.errors import UserInputError


        @register_acquisition("bald_no_torch")
        class BaldNoTorch(BALD):
            def utility(self, samples, rng):
                loaded = [m for m in ("torch", "pyro") if m in sys.modules]
                if loaded:
                    raise UserInputError(f"a worker imported {loaded}")
                return super().utility(samples, rng)
        """
    )
    open(study, "w").write(plugin + text)
    argv = ["run", study, "--executor", "processes", "--workers", "1"]
    got = _cli_modules([*argv, "--out", str(tmp_path / "w.nc")])
    assert got == {"rc": 0, "heavy": []}


def test_the_registries_list_every_name_without_importing_torch():
    code = textwrap.dedent(
        """
        import json, sys
        from infotaxis_bench.models import SURROGATES
        from infotaxis_bench.posteriors import POSTERIORS
        try:
            POSTERIORS.get("nope")
        except Exception as exc:
            err = str(exc)
        print(json.dumps({"s": SURROGATES.names(), "p": POSTERIORS.names(), "err": err,
                          "heavy": [m for m in ("torch", "pyro") if m in sys.modules]}))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["heavy"] == []
    assert {"cnwf", "transformer", "exact"} <= set(got["s"])
    assert {"mc_dropout", "refined", "variational", "smc", "gaussian"} <= set(got["p"])
    assert "unknown posterior 'nope'; known:" in got["err"] and "mc_dropout" in got["err"]


@pytest.fixture
def promise_module(tmp_path, monkeypatch):
    """A module `lean_promise_mod` on the path that registers 'promised' in `REG`."""
    (tmp_path / "lean_promise_mod.py").write_text(
        "from tests_lean_registry import REG\n\n@REG.register('promised')\nclass Promised:\n    pass\n"
    )
    reg_mod = type(sys)("tests_lean_registry")
    reg_mod.REG = Registry("thing")
    monkeypatch.setitem(sys.modules, "tests_lean_registry", reg_mod)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield reg_mod.REG
    sys.modules.pop("lean_promise_mod", None)


def test_a_promised_name_is_listed_and_imported_on_lookup(promise_module):
    reg = promise_module
    reg.register_lazy("promised", "lean_promise_mod")
    assert "promised" in reg and reg.names() == ["promised"]
    assert "lean_promise_mod" not in sys.modules
    cls = reg.get("promised")
    assert cls.__name__ == "Promised" and reg.origin("promised").module == "lean_promise_mod"
    assert reg.get("promised") is cls and reg.names() == ["promised"]


def test_a_promised_name_refuses_another_object(promise_module):
    reg = promise_module
    reg.register_lazy("promised", "lean_promise_mod")
    with pytest.raises(UserInputError, match="'promised' is already registered"):
        reg.register("promised")(type("Impostor", (), {}))
    with pytest.raises(UserInputError, match="already registered"):
        reg.register_lazy("promised", "elsewhere")


def test_a_broken_promise_fails_in_one_line():
    reg = Registry("thing")
    reg.register_lazy("missing", "no_such_module_for_lean")
    with pytest.raises(UserInputError, match="needs module no_such_module_for_lean"):
        reg.get("missing")
    reg.register_lazy("silent", "json")  # imports, registers nothing
    with pytest.raises(UserInputError, match="did not register it"):
        reg.get("silent")
    reg.unregister("silent")
    assert "silent" not in reg
    with pytest.raises(UserInputError, match="unknown thing 'x'; known: missing"):
        reg.get("x")
