"""Faults around a study's output: fewer trials, damaged parts, empty runs, locks, signals.

What each case must do is in docs/faults.md. Everything runs on the tiny circle mesh.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import pytest
import xarray as xr

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.studies import Arm, Study, load_study
from infotaxis_bench.studies.storage import OutputLock, StorageWarning


def tiny(**changes) -> Study:
    base = dict(
        name="tiny",
        arms=[Arm("bald", posterior="gaussian")],
        scenario="circle",
        scenario_kwargs={"h": 0.2},
        n_robots=2,
        n_iterations=1,
        n_trials=2,
        n_source=4,
        n_field=2,
        seed=3,
    )
    base.update(changes)
    return Study(**base)


def parts_of(out: Path) -> Path:
    return out.with_name(out.name + ".parts")


def same(a: xr.Dataset, b: xr.Dataset) -> None:
    xr.testing.assert_identical(a.drop_vars("wall_time"), b.drop_vars("wall_time"))


class Stop(Exception):
    pass


def stop_at(trial: int):
    def on_trial(t, result):
        if t == trial:
            raise Stop

    return on_trial


@pytest.fixture(scope="module")
def three() -> xr.Dataset:
    return tiny(n_trials=3).run(progress=False)


# ---- fewer trials: nothing is destroyed ------------------------------------------------------
def test_fewer_trials_leave_a_finished_output_untouched(tmp_path, three):
    out = tmp_path / "x.nc"
    tiny(n_trials=3).run(out=out, progress=False)
    before = out.read_bytes()
    ran = []
    with pytest.warns(StorageWarning, match="holds 3 trials.*left as is.*first 2"):
        ds = tiny(n_trials=2).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == []
    assert out.read_bytes() == before  # not rewritten
    same(ds, tiny(n_trials=2).run(progress=False))  # what a 2-trial run gives
    same(ds, three.isel(trial=[0, 1]).assign_attrs(ds.attrs))


def test_fewer_trials_keep_the_parts_beyond(tmp_path, three):
    out = tmp_path / "x.nc"
    with pytest.raises(Stop):  # interrupted after trial 2 was stored: parts 0, 1, 2
        tiny(n_trials=3).run(out=out, progress=False, on_trial=stop_at(2))
    with pytest.warns(StorageWarning, match="kept 1 stored trial"):
        two = tiny(n_trials=2).run(out=out, progress=False)
    assert two.sizes["trial"] == 2
    names = sorted(p.name for p in parts_of(out).iterdir())
    assert names == ["study.json", "trial-00002.npz"]  # trial 2 is still there
    ran = []
    ds = tiny(n_trials=3).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == []  # trials 0-1 from the file, trial 2 from its part
    same(ds, three)
    assert not parts_of(out).exists()


def test_overwrite_rewrites_with_fewer_trials(tmp_path):
    out = tmp_path / "x.nc"
    tiny(n_trials=3).run(out=out, progress=False)
    tiny(n_trials=2).run(out=out, progress=False, overwrite=True)
    with xr.open_dataset(out) as ds:
        assert ds.sizes["trial"] == 2


# ---- damaged parts ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "damage",
    [
        lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]),  # truncated
        lambda p: p.write_bytes(b""),  # empty
        lambda p: p.write_bytes(b"not a zip file at all"),
    ],
    ids=["truncated", "empty", "garbage"],
)
def test_a_damaged_part_is_skipped_with_a_warning_and_recomputed(tmp_path, three, damage):
    out = tmp_path / "x.nc"
    with pytest.raises(Stop):
        tiny(n_trials=3).run(out=out, progress=False, on_trial=stop_at(1))
    part = parts_of(out) / "trial-00000.npz"
    damage(part)
    ran = []
    with pytest.warns(StorageWarning, match=r"damaged part .*trial-00000\.npz"):
        ds = tiny(n_trials=3).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert sorted(ran) == [0, 2]
    same(ds, three)


def test_a_damaged_part_and_no_study_json_still_checks_the_others(tmp_path):
    out = tmp_path / "x.nc"
    with pytest.raises(Stop):
        tiny(n_trials=3).run(out=out, progress=False, on_trial=stop_at(1))
    (parts_of(out) / "study.json").unlink()
    (parts_of(out) / "trial-00000.npz").write_bytes(b"")
    with pytest.raises(UserInputError, match="different study configuration"):
        tiny(n_trials=3, seed=4).run(out=out, progress=False)


# ---- a run that stores nothing ---------------------------------------------------------------
def test_a_run_that_stores_no_trial_leaves_no_parts(tmp_path, monkeypatch):
    import infotaxis_bench.studies.runner as runner

    def fail(ctx, trial):
        raise Stop

    out = tmp_path / "x.nc"
    monkeypatch.setattr(runner, "run_trial", fail)
    with pytest.raises(Stop):
        tiny().run(out=out, progress=False)
    assert list(tmp_path.iterdir()) == []  # no parts folder, no study.json, no lock
    monkeypatch.undo()
    tiny(seed=9).run(out=out, progress=False)  # another study at that --out is not refused


def test_a_stale_study_json_without_parts_does_not_refuse_another_study(tmp_path):
    out = tmp_path / "x.nc"
    parts_of(out).mkdir()
    (parts_of(out) / "study.json").write_text('{"config_hash": "0123456789abcdef"}')
    tiny(n_trials=1).run(out=out, progress=False)
    assert out.exists() and not parts_of(out).exists()


# ---- the lock on --out -----------------------------------------------------------------------
def test_a_second_run_into_the_same_output_fails_at_once(tmp_path):
    out = tmp_path / "x.nc"
    refused = []

    def second(t, r):
        try:
            tiny(seed=5).run(out=out, progress=False)
        except UserInputError as exc:
            refused.append(str(exc))

    tiny(n_trials=1).run(out=out, progress=False, on_trial=second)
    assert len(refused) == 1 and "is being written by another run" in refused[0]
    assert f"PID {os.getpid()}" in refused[0]
    with xr.open_dataset(out) as ds:  # the first run's result, not mixed
        assert ds.attrs["seed"] == 3 and ds.sizes["trial"] == 1
    assert not Path(f"{out}.lock").exists()


def test_a_live_lock_of_another_process_is_refused(tmp_path):
    out = tmp_path / "x.nc"
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        Path(f"{out}.lock").write_text(f"{os.uname().nodename} {other.pid} {time.time():.0f}\n")
        with pytest.raises(UserInputError, match=f"PID {other.pid}.*remove .*x.nc.lock"):
            tiny(n_trials=1).run(out=out, progress=False)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["x.nc.lock"]  # nothing written
    finally:
        other.kill()
        other.wait()


def test_a_stale_lock_of_a_killed_run_is_taken_over(tmp_path):
    out = tmp_path / "x.nc"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    Path(f"{out}.lock").write_text(f"{os.uname().nodename} {dead.pid} {time.time():.0f}\n")
    tiny(n_trials=1).run(out=out, progress=False)
    assert out.exists() and not Path(f"{out}.lock").exists()


def test_a_lock_from_another_host_is_not_taken_over(tmp_path):
    out = tmp_path / "x.nc"
    Path(f"{out}.lock").write_text(f"some-other-host 1 {time.time():.0f}\n")
    with pytest.raises(UserInputError, match="on some-other-host"):
        OutputLock(out).acquire()


@pytest.mark.parametrize("link", ["folder", "file"])
def test_two_spellings_of_one_output_share_one_lock(tmp_path, link):
    """A train folder (or a results file) reached through a symbolic link is locked by its
    resolved path: the second writer is refused, not the last writer winning."""
    real = tmp_path / "run"
    real.mkdir()
    alias = tmp_path / "alias"
    if link == "folder":  # `train --out run` and `train --out alias`, alias -> run
        alias.symlink_to(real, target_is_directory=True)
        first, second = real, alias
    else:  # `run --out run/x.nc` and `run --out y.nc`, y.nc -> run/x.nc
        (real / "x.nc").write_bytes(b"")
        (tmp_path / "y.nc").symlink_to(real / "x.nc")
        first, second = real / "x.nc", tmp_path / "y.nc"
    with OutputLock(first):
        with pytest.raises(UserInputError, match="is being written by"):
            OutputLock(second).acquire()
    with OutputLock(second):  # released: free again, under either spelling
        pass


# ---- signals: pool workers die with their parent ---------------------------------------------
LONG_STUDY = """
from infotaxis_bench.studies import Arm, Study

study = Study(
    name="long", arms=[Arm("bald", posterior="gaussian")], scenario_kwargs={"h": 0.2},
    n_robots=2, n_iterations=30, n_trials=40, n_source=4, n_field=2,
)
"""


def _children(pid: int) -> set[int]:
    found = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            found.add(int(entry.name))
    return found


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(pid)
    return alive


def _start_pool_run(tmp_path) -> tuple[subprocess.Popen, set[int]]:
    study = tmp_path / "long.py"
    study.write_text(textwrap.dedent(LONG_STUDY))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "infotaxis_bench.cli", "run", str(study), "--quiet"]
    cmd += ["--executor", "processes", "--workers", "2", "--out", str(tmp_path / "long.nc")]
    parent = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    workers: set[int] = set()
    while time.time() < deadline and parent.poll() is None:
        # the resource tracker and the two spawned workers
        workers = _children(parent.pid)
        if len(workers) >= 3 and (tmp_path / "long.nc.parts").exists():
            break
        time.sleep(0.5)
    assert parent.poll() is None, parent.stderr.read()
    assert len(workers) >= 3, workers
    return parent, workers


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_of_a_pool_run_leaves_no_worker(tmp_path):
    parent, workers = _start_pool_run(tmp_path)
    parent.send_signal(signal.SIGTERM)
    rc = parent.wait(timeout=60)
    err = parent.stderr.read()
    assert rc == 143, err
    assert "infotaxis-bench run: terminated" in err and "Traceback" not in err
    deadline = time.time() + 10
    while _alive(workers) and time.time() < deadline:
        time.sleep(0.2)
    assert not _alive(workers)
    assert not (tmp_path / "long.nc.lock").exists()
    assert list((tmp_path / "long.nc.parts").glob("trial-*.npz"))  # finished trials are kept


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG")
def test_kill_9_of_a_pool_run_leaves_no_worker(tmp_path, monkeypatch):
    """kill -9 of the parent once a trial is stored: the workers die with it, its lock stays
    behind (stale), and the next run takes the lock over and resumes: the stored trial is
    read back, not run again. (The long study with 2 iterations a trial, so the first trial
    is stored soon; 40 trials still outlast the kill.)"""
    monkeypatch.setattr(
        sys.modules[__name__], "LONG_STUDY", LONG_STUDY.replace("n_iterations=30", "n_iterations=2")
    )
    parent, workers = _start_pool_run(tmp_path)
    first = tmp_path / "long.nc.parts" / "trial-00000.npz"
    deadline = time.time() + 240
    while not first.exists() and parent.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert first.exists(), "no trial was stored before the kill"
    parent.kill()
    parent.wait(timeout=60)
    deadline = time.time() + 10
    while _alive(workers) and time.time() < deadline:
        time.sleep(0.2)
    assert not _alive(workers)
    lock = tmp_path / "long.nc.lock"
    assert lock.exists()  # nothing released it
    ran = []
    study = load_study(tmp_path / "long.py").replace(n_trials=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = study.run(
            out=tmp_path / "long.nc", progress=False, on_trial=lambda t, r: ran.append(t)
        )
    assert ran == []  # trial 0 came from its part
    assert ds.sizes["trial"] == 1 and ds["w2"].notnull().all()
    assert not lock.exists()


# ---- the same through the command line -------------------------------------------------------
STUDY_FILE = """
from infotaxis_bench.studies import Arm, Study

study = Study(
    name="cli", arms=[Arm("bald", posterior="gaussian")], scenario_kwargs={"h": 0.2},
    n_robots=2, n_iterations=1, n_trials=3, n_source=4, n_field=2, seed=3,
)
"""


def test_cli_rerun_with_fewer_trials_keeps_the_file_and_says_so(tmp_path, capsys):
    from infotaxis_bench.cli import main

    study = tmp_path / "s.py"
    study.write_text(STUDY_FILE)
    out = tmp_path / "r.nc"
    assert main(["run", str(study), "--quiet", "--out", str(out)]) == 0
    before = out.read_bytes()
    capsys.readouterr()
    assert main(["run", str(study), "--trials", "2", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert out.read_bytes() == before
    assert f"kept {out} (it holds 3 trials); the first 2 trials x 1 arms" in captured.out
    warning = [line for line in captured.err.splitlines() if "warning" in line]
    assert len(warning) == 1 and warning[0].startswith("infotaxis-bench run: warning: ")
    assert "holds 3 trials" in warning[0]


def test_cli_damaged_part_is_one_warning_line(tmp_path, capsys):
    from infotaxis_bench.cli import main

    study = tmp_path / "s.py"
    study.write_text(STUDY_FILE)
    out = tmp_path / "r.nc"
    with pytest.raises(Stop):
        load_study(study).run(out=out, progress=False, on_trial=stop_at(0))
    (parts_of(out) / "trial-00000.npz").write_bytes(b"\0" * 10)
    capsys.readouterr()
    assert main(["run", str(study), "--quiet", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("infotaxis-bench run: warning: skipping the damaged part ")
    assert "trial-00000.npz" in err
    with xr.open_dataset(out) as ds:
        assert ds.sizes["trial"] == 3


# ---- a kill during a write; integrity of the written file ------------------------------------
def test_hidden_tmp_files_of_a_run_killed_mid_write_are_removed(tmp_path):
    out = tmp_path / "x.nc"
    with pytest.raises(Stop):
        tiny().run(out=out, progress=False, on_trial=stop_at(0))
    stale = [tmp_path / ".x.nc.k1ll3d.tmp", parts_of(out) / ".trial-00001.npz.abc123.tmp"]
    for p in stale:
        p.write_bytes(b"half a file")
    other = tmp_path / ".y.nc.k1ll3d.tmp"  # another output's: not ours to remove
    other.write_bytes(b"x")
    tiny().run(out=out, progress=False)
    assert not any(p.exists() for p in stale) and other.exists()


def test_a_written_file_carries_the_checksum_of_its_data(tmp_path):
    from infotaxis_bench.studies.results import data_checksum, verify_checksum

    out = tmp_path / "x.nc"
    ds = tiny().run(out=out, progress=False)
    back = xr.load_dataset(out)
    assert back.attrs["data_checksum"] == ds.attrs["data_checksum"] == data_checksum(back)
    verify_checksum(back, out)
    back["w2"][0, 0, 0] = back["w2"][0, 0, 0] + 1e-9
    with pytest.raises(UserInputError, match="do not match the checksum"):
        verify_checksum(back, out)
    # timings differ between identical runs; they are not part of the checksum
    assert data_checksum(ds.assign(wall_time=ds["wall_time"] * 2)) == ds.attrs["data_checksum"]


# ---- a full disk: one line, exit 1, nothing stored lost (issue 41) ---------------------------
def _full_disk_at(monkeypatch, module, name_part: str, code: int | None = None) -> None:
    """Make `module.atomic_write` fail as a full disk (or, with `code`, another errno: an
    unwritable folder) does for a path containing `name_part`, before anything is in place."""
    import errno

    real = module.atomic_write
    code = errno.ENOSPC if code is None else code

    def atomic_write(path, write):
        if name_part in str(path):
            raise OSError(code, os.strerror(code), str(path))
        return real(path, write)

    monkeypatch.setattr(module, "atomic_write", atomic_write)


@pytest.mark.parametrize(
    "code, rc, says",
    [(28, 1, "No space left on device"), (13, 2, "Permission denied")],
    ids=["full-disk", "unwritable-folder"],
)
def test_a_full_disk_during_run_is_one_line_and_the_rerun_resumes(
    tmp_path, monkeypatch, capsys, three, code, rc, says
):
    from infotaxis_bench import cli
    from infotaxis_bench.studies import storage

    study = tmp_path / "s.py"
    study.write_text(
        "from infotaxis_bench.studies import Arm, Study\n"
        "study = Study(name='tiny', arms=[Arm('bald', posterior='gaussian')], scenario='circle', "
        "scenario_kwargs={'h': 0.2}, n_robots=2, n_iterations=1, n_trials=3, n_source=4, "
        "n_field=2, seed=3)\n"
    )
    out = tmp_path / "x.nc"
    _full_disk_at(monkeypatch, storage, "trial-00001", code)
    assert cli.main(["run", str(study), "--quiet", "--out", str(out)]) == rc
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and says in err, err
    assert sorted(p.name for p in parts_of(out).iterdir()) == ["study.json", "trial-00000.npz"]
    assert not Path(f"{out}.lock").exists() and not out.exists()
    monkeypatch.undo()
    assert cli.main(["run", str(study), "--quiet", "--out", str(out)]) == 0
    same(xr.load_dataset(out), three)


def test_a_writer_that_hides_a_full_disk_is_reported_as_one_and_keeps_the_old_file(
    tmp_path, monkeypatch
):
    import errno
    import shutil
    from collections import namedtuple

    from infotaxis_bench.paths import atomic_write

    target = tmp_path / "last.pt"
    target.write_bytes(b"the previous checkpoint")

    def torch_like(tmp):  # torch and netCDF raise their own errors on a full device
        Path(tmp).write_bytes(b"half")
        raise RuntimeError("PytorchStreamWriter failed writing file data/0: file write failed")

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10, 10, 0))
    with pytest.raises(OSError) as info:
        atomic_write(target, torch_like)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(target)
    assert target.read_bytes() == b"the previous checkpoint"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]  # no .tmp left


def test_a_full_disk_during_train_is_one_line_and_leaves_last_pt(tmp_path, monkeypatch, capsys):
    from infotaxis_bench import cli
    from infotaxis_bench.models import checkpoint

    _full_disk_at(monkeypatch, checkpoint, "best.pt")  # the first eval's best.pt fails
    out = tmp_path / "r"
    argv = [
        "train", "--h", "0.3", "--n-train", "8", "--batch", "2", "--max-steps", "2",
        "--eval-every", "2", "--workers", "1", "--quiet", "--out", str(out),
        "--model-config", '{"d_model": 8, "heads": 2, "enc_depth": 1, "extra": {"n_coarse": 6}}',
    ]  # fmt: skip
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err, err
    assert (out / "last.pt").is_file()  # written before best.pt: the run can resume
    assert not Path(f"{out}.lock").exists()
