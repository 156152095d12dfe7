"""CLI conventions: --help everywhere, exit code 2 and one clear line for a user's mistake."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from infotaxis_bench import cli
from infotaxis_bench.errors import SolverError

FIXTURES = Path(__file__).parent / "fixtures"
ACTIVE = FIXTURES / "active_small.nc"
SURROGATE = FIXTURES / "surrogate_small.nc"


def built_commands() -> list[str]:
    """The commands this install has (modules of commands not yet written are skipped)."""
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(sub.choices)


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        rc = cli.main(list(argv))
    except SystemExit as exc:  # argparse: --help (0) and usage errors (2)
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(err: str, *needles: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("infotaxis-bench ")
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_report_and_demo_are_commands():
    assert {"report", "demo"} <= set(built_commands())


def test_top_level_help(capsys):
    rc, out, _ = run_cli(capsys, "--help")
    assert rc == 0
    assert "report" in out and "demo" in out


@pytest.mark.parametrize("command", built_commands())
def test_every_command_has_help(capsys, command):
    rc, out, _ = run_cli(capsys, command, "--help")
    assert rc == 0
    assert out.startswith("usage: infotaxis-bench " + command)


TINY_NET = '{"d_model":8,"heads":2,"enc_depth":1,"extra":{"n_coarse":6}}'  # one argv word
TINY_STUDY = (
    "from infotaxis_bench.studies import Arm, Study\n"
    "study = Study(name='q', arms=[Arm('bald', posterior='gaussian')], scenario='circle', "
    "scenario_kwargs={'h': 0.2}, n_robots=2, n_iterations=1, n_trials=1, n_source=4, "
    "n_field=2, seed=3)\n"
)
# each command that has --quiet, run on tiny inputs in a folder holding what it reads
QUIET = {
    "generate": "generate --n 1 --h 0.3 --out d.nc",
    "train": "train --h 0.3 --n-train 8 --batch 2 --max-steps 2 --eval-every 2 --workers 1 "
    "--out r2 --model-config " + TINY_NET,
    "calibrate": "calibrate --model cnwf --checkpoint r/best.pt --h 0.3 --n-val 1 --m 5 "
    "--draws 2,1 --heldout 4 --out cal.json",
    "evaluate": "evaluate --models cnwf --checkpoint cnwf=r/best.pt --h 0.3 --n-test 1 --m 5 "
    "--out e.nc",
    "run": "run s.py --out x.nc",
    "scenario": "scenario check sq.toml",
}
# silenced where they are tested at length (the report's and the demo's own tests)
QUIET_ELSEWHERE = {"report": "test_report_ok_and_quiet", "demo": "test_demo_quiet_prints_nothing"}


@pytest.fixture(scope="module")
def quiet_folder(tmp_path_factory):
    """A folder with a tiny trained CNWF (`r/best.pt`), a study file and a scenario file."""
    work = tmp_path_factory.mktemp("quiet")
    (work / "s.py").write_text(TINY_STUDY)
    (work / "sq.toml").write_text("[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n")
    argv = QUIET["train"].replace("--out r2", f"--out {work / 'r'}").split() + ["--quiet"]
    assert cli.main(argv) == 0
    return work


def _has_quiet(parser) -> bool:
    sub = [a for a in parser._actions if a.dest == "command" or a.dest == "action"]
    if sub:  # `scenario check`: the option is the sub-command's
        return any(_has_quiet(p) for p in sub[0].choices.values())
    return any("--quiet" in a.option_strings for a in parser._actions)


def test_every_command_with_quiet_is_checked_for_silence():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    have = {name for name, p in sub.choices.items() if _has_quiet(p)}
    assert have == set(QUIET) | set(QUIET_ELSEWHERE)
    assert all(any(k.startswith(t) for k in globals()) for t in QUIET_ELSEWHERE.values())


@pytest.mark.parametrize("command", sorted(QUIET))
def test_quiet_flag(capsys, monkeypatch, quiet_folder, command):
    """--quiet prints nothing, on stdout or stderr (no progress bar, no summary), and the
    command still does its work."""
    monkeypatch.chdir(quiet_folder)
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(quiet_folder / "cache"))
    capsys.readouterr()
    rc, out, err = run_cli(capsys, *QUIET[command].split(), "--quiet")
    assert rc == 0, err
    assert out == "" and err == "", (out, err)
    # and without --quiet it says something (the check above is not vacuous)
    loud = QUIET[command].replace("--out ", "--out loud-")
    if command == "run":
        loud = loud.replace("loud-x.nc", "loud.nc")
    rc, out, err = run_cli(
        capsys, *loud.split(), *(["--overwrite"] if command == "generate" else [])
    )
    assert rc == 0, err
    assert out or err


def test_running_out_of_memory_is_one_line(capsys, monkeypatch):
    from infotaxis_bench.commands import generate

    def huge(args):
        raise MemoryError("Unable to allocate 3.77 TiB for an array")

    monkeypatch.setattr(generate, "run", huge)
    rc, out, err = run_cli(capsys, "generate", "--n", "1", "--out", "d.nc")
    assert rc == 1
    assert_one_line_error(err, "out of memory", "choose smaller sizes")


def test_no_command_is_bad_usage(capsys):
    rc, out, _ = run_cli(capsys)
    assert rc == 2
    assert "usage:" in out


def test_usage_error_exit_2(capsys):
    rc, _, err = run_cli(capsys, "report")  # RESULTS.nc missing
    assert rc == 2
    assert "required" in err
    rc, _, err = run_cli(capsys, "demo", "--trials", "many")
    assert rc == 2
    assert "invalid int value" in err


def test_missing_file(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "report", str(tmp_path / "nope.nc"), "--out", str(tmp_path / "r"))
    assert rc == 2
    assert_one_line_error(err, "no such file", "nope.nc")
    assert not (tmp_path / "r").exists()


def test_text_file(capsys, tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("not a netCDF file\n")
    rc, _, err = run_cli(capsys, "report", str(bad), "--out", str(tmp_path / "r"))
    assert rc == 2
    assert_one_line_error(err, "notes.txt", "is not a netCDF file")


def test_directory_instead_of_file(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "report", str(tmp_path), "--out", str(tmp_path / "r"))
    assert rc == 2
    assert_one_line_error(err, "is a directory")


def test_dataset_from_generate_is_refused(capsys, tmp_path):
    from infotaxis_bench.data import generate, write_dataset

    path = tmp_path / "dataset.nc"
    write_dataset(generate("circle", 2, 0, progress=False, h=0.3), path)
    rc, _, err = run_cli(capsys, "report", str(path), "--out", str(tmp_path / "r"))
    assert rc == 2
    assert_one_line_error(err, "dataset.nc", "not a results file", "study_type")
    assert not (tmp_path / "r").exists()


def test_unknown_study_type(capsys, tmp_path):
    path = tmp_path / "odd.nc"
    xr.Dataset({"a": ("t", np.zeros(2))}, attrs={"study_type": "weather"}).to_netcdf(path)
    rc, _, err = run_cli(capsys, "report", str(path), "--out", str(tmp_path / "r"))
    assert rc == 2
    assert_one_line_error(err, "'weather'", "active_sensing", "surrogate_evaluation")


def test_results_without_required_variables(capsys, tmp_path):
    path = tmp_path / "cut.nc"
    xr.load_dataset(ACTIVE).drop_vars(["position"]).to_netcdf(path)
    rc, _, err = run_cli(capsys, "report", str(path), "--out", str(tmp_path / "r"))
    assert rc == 2
    assert_one_line_error(err, "cut.nc", "position")


def test_mixed_study_types(capsys, tmp_path):
    rc, _, err = run_cli(
        capsys, "report", str(ACTIVE), str(SURROGATE), "--out", str(tmp_path / "r")
    )
    assert rc == 2
    assert_one_line_error(err, "different study types", "active_sensing", "surrogate_evaluation")
    assert not (tmp_path / "r").exists()


def test_trial_out_of_range(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "report", str(ACTIVE), "--trial", "99", "--out", str(tmp_path))
    assert rc == 2
    assert_one_line_error(err, "--trial 99", "out of range")


def test_out_is_a_file(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    rc, _, err = run_cli(capsys, "report", str(ACTIVE), "--out", str(f))
    assert rc == 2
    assert_one_line_error(err, "not a folder")


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--trials", "0"], "--trials"),
        (["--iterations", "-1"], "--iterations"),
        (["--robots", "0"], "--robots"),
        (["--seed", "-3"], "--seed"),
        (["--executor", "cloud"], "invalid choice"),
    ],
)
def test_demo_bad_values(capsys, tmp_path, args, needle):
    rc, _, err = run_cli(capsys, "demo", *args, "--out", str(tmp_path / "d"), "--quiet")
    assert rc == 2
    assert needle in err
    assert "Traceback" not in err
    assert not (tmp_path / "d").exists()


def test_report_ok_and_quiet(capsys, tmp_path):
    rc, out, err = run_cli(capsys, "report", str(ACTIVE), "--out", str(tmp_path / "r"))
    assert rc == 0, err
    ds = xr.load_dataset(ACTIVE)  # the printed winner is the lowest mean final W2 in the file
    best = str(ds["label"].values[np.argmin(ds["w2"].isel(iteration=-1).mean("trial").values)])
    assert f"Winner: {best}," in out and str(tmp_path / "r" / "report.html") in out
    rc, out, err = run_cli(capsys, "report", str(ACTIVE), "--out", str(tmp_path / "q"), "--quiet")
    assert rc == 0 and out == "" and err == ""
    # --quiet silences the command only: the same report is written
    md = (tmp_path / "q" / "report.md").read_text()
    assert md == (tmp_path / "r" / "report.md").read_text() and f"Winner: {best}," in md
    assert (tmp_path / "q" / "report.html").stat().st_size > 0


def test_demo_quiet_prints_nothing_and_loud_prints_the_summary(capsys, tmp_path):
    """The demo through the CLI on the tiny mesh (1 trial, no iterations: about 10 s on an idle core):
    `--quiet` shows no progress bar, no header, no summary, and still writes the results;
    the same command without it (the stored results reused) prints the header and the
    winner."""
    args = ["demo", "--trials", "1", "--iterations", "0", "--robots", "2", "--h", "0.2"]
    args += ["--executor", "serial", "--out", str(tmp_path / "d")]
    rc, out, err = run_cli(capsys, *args, "--quiet")
    assert rc == 0, err
    assert out == "" and err == ""
    assert (tmp_path / "d" / "results.nc").exists() and (tmp_path / "d" / "report.md").exists()
    rc, out, err = run_cli(capsys, *args)
    assert rc == 0, err
    assert out.startswith("demo: circle, 2 robots") and "winner smc-" in out


def test_numerical_failure_is_exit_1(capsys, tmp_path, monkeypatch):
    import infotaxis_bench.reports as reports

    def boom(*a, **k):
        raise SolverError("Newton did not converge in 50 steps")

    monkeypatch.setattr(reports, "write_report", boom)
    rc, _, err = run_cli(capsys, "report", str(ACTIVE), "--out", str(tmp_path))
    assert rc == 1
    assert_one_line_error(err, "numerical failure", "Newton")


def test_console_exit_code_in_a_real_process(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "infotaxis_bench.cli", "report", str(tmp_path / "missing.nc")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2
    assert_one_line_error(res.stderr, "no such file")


def test_a_command_module_that_fails_to_import_fails_the_cli_loudly(monkeypatch):
    import sys

    from infotaxis_bench import cli

    monkeypatch.setattr(cli, "COMMANDS", (*cli.COMMANDS, "no_such_command"))
    with pytest.raises(ModuleNotFoundError, match="no_such_command"):
        cli.build_parser()
    monkeypatch.setattr(cli, "COMMANDS", ("demo",))
    monkeypatch.setitem(sys.modules, "infotaxis_bench.commands.demo", None)  # import fails
    with pytest.raises(ImportError):
        cli.build_parser()


@pytest.mark.slow
def test_train_then_evaluate_through_the_cli_on_a_tiny_mesh(tmp_path, capsys):
    """The user's path from nothing to a Table-I number: train a tiny CNWF (data generated
    on the fly), export it, evaluate it next to the exact reference."""
    import xarray as xr

    run, model = tmp_path / "run", tmp_path / "tiny.pt"
    rc = cli.main(
        ["train", "--model", "cnwf", "--h", "0.2", "--n-train", "24", "--max-steps", "6",
         "--batch", "4", "--eval-every", "3", "--workers", "1", "--threads", "1",
         "--model-config", '{"d_model": 16, "heads": 2, "enc_depth": 1, "extra": {"n_coarse": 6}}',
         "--out", str(run), "--export", str(model), "--quiet"]
    )  # fmt: skip
    assert rc == 0 and model.exists()
    out = tmp_path / "table.nc"
    rc = cli.main(
        ["evaluate", "--models", "cnwf,exact", "--checkpoint", f"cnwf={model}", "--h", "0.2",
         "--n-test", "3", "--m", "5,10", "--out", str(out), "--quiet"]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    ds = xr.load_dataset(out)
    assert set(map(str, ds["model"].values)) == {"cnwf", "exact"}
    assert ds["w2_sq"].shape[-1] == 2 and np.all(np.isfinite(ds["w2_sq"].values))
