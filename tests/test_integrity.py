"""Integrity of what a study stores: the results file's checksum covers its data, coordinates
and attributes, and every reader checks it (docs/faults.md, "a damaged results file").

`run` never reuses, returns or re-writes a results file that no longer matches its checksum;
`report` refuses it. Everything runs on the tiny circle mesh.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import test_bad_input as table
import xarray as xr

from infotaxis_bench import cli
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.reports import open_results
from infotaxis_bench.studies import Arm, Study
from infotaxis_bench.studies.results import data_checksum, verify_checksum
from infotaxis_bench.studies.storage import StorageWarning


def tiny(**changes) -> Study:
    base = dict(
        name="tiny",
        arms=[
            Arm("bald", posterior="gaussian"),
            Arm("random", posterior="gaussian", acquisition="random"),
        ],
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


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    """A results file as `run` writes it (2 trials, arms bald and random)."""
    out = tmp_path_factory.mktemp("written") / "x.nc"
    tiny().run(out=out, progress=False)
    return out


def _rewrite(path: Path, edit) -> None:
    """Load `path`, apply `edit(ds) -> ds` and write it back (the old checksum kept)."""
    ds = xr.load_dataset(path)
    edit(ds).to_netcdf(path)


def _swap_labels(ds):
    return ds.assign_coords(label=("arm", ds["label"].values[::-1].copy()))


def _move_a_node(ds):
    x = ds["x"].values.copy()
    x[0] += 0.01
    return ds.assign_coords(x=("node", x))


def _edit_config(ds):
    cfg = json.loads(ds.attrs["config"])  # the first arm's acquisition renamed
    cfg["arms"][0]["acquisition"] = "variance"
    ds.attrs["config"] = json.dumps(cfg, sort_keys=True)
    return ds


def _drop_mesh_hash(ds):
    del ds.attrs["mesh_hash"]
    return ds


def _halve_a_w2(ds):
    ds["w2"][0, 0, -1] = ds["w2"][0, 0, -1] * 0.5
    return ds


EDITS = {
    "arm labels swapped": _swap_labels,
    "a node coordinate moved": _move_a_node,
    "the config attribute edited": _edit_config,
    "an attribute deleted": _drop_mesh_hash,
    "a W2 value halved": _halve_a_w2,
}


def test_a_written_file_verifies_and_its_checksum_is_version_2(written):
    ds = xr.load_dataset(written)
    assert ds.attrs["data_checksum"].startswith("v2:")
    verify_checksum(ds, written)
    open_results(written)  # the report's reader accepts it


@pytest.mark.parametrize("edit", list(EDITS), ids=list(EDITS))
def test_an_edit_anywhere_is_refused_by_report(tmp_path, written, edit):
    path = tmp_path / "x.nc"
    shutil.copy(written, path)
    _rewrite(path, EDITS[edit])
    with pytest.raises(UserInputError, match="do not match the checksum"):
        open_results(path)


@pytest.mark.parametrize("trials", [2, 3, 1], ids=["same", "more", "fewer"])
@pytest.mark.parametrize("edit", ["arm labels swapped", "a W2 value halved"])
def test_run_refuses_to_reuse_an_edited_file(tmp_path, written, edit, trials):
    """The same, more or fewer trials: an edited output is never returned, and never carried
    into a new file with a fresh checksum."""
    out = tmp_path / "x.nc"
    shutil.copy(written, out)
    _rewrite(out, EDITS[edit])
    before = out.read_bytes()
    ran = []
    with pytest.raises(UserInputError, match=r"x\.nc: its data do not match the checksum"):
        tiny(n_trials=trials).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == []
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.nc"]  # no parts, no lock


#: the study of `tiny()` as a study file, for the command line
TINY_STUDY_FILE = (
    "from infotaxis_bench.studies import Arm, Study\n"
    "study = Study(name='tiny', arms=[Arm('bald', posterior='gaussian'), Arm('random', posterior='gaussian', acquisition='random')], "
    "scenario='circle', scenario_kwargs={'h': 0.2}, n_robots=2, n_iterations=1, "
    "n_trials=2, n_source=4, n_field=2, seed=3)\n"
)


def test_cli_run_on_an_edited_file_is_one_line_and_nothing_changes(tmp_path, capsys, written):
    study = tmp_path / "s.py"
    study.write_text(TINY_STUDY_FILE)
    out = tmp_path / "x.nc"
    shutil.copy(written, out)
    _rewrite(out, _halve_a_w2)
    before = out.read_bytes()
    assert cli.main(["run", str(study), "--trials", "3", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "do not match the checksum" in err and "--overwrite" in err
    assert out.read_bytes() == before
    # --overwrite runs the study again: a fresh file of real results
    assert cli.main(["run", str(study), "--quiet", "--overwrite", "--out", str(out)]) == 0
    verify_checksum(xr.load_dataset(out), out)


def _unsealed_edit(ds):  # a value edited, then the checksum that would tell deleted
    ds = _halve_a_w2(ds)
    del ds.attrs["data_checksum"]
    return ds


@pytest.mark.parametrize("trials", [2, 3, 1], ids=["same", "more", "fewer"])
def test_run_refuses_a_file_without_a_checksum_unless_adopted(tmp_path, written, trials):
    """Deleting `data_checksum` after an edit must not get the edit re-sealed."""
    out = tmp_path / "x.nc"
    shutil.copy(written, out)
    _rewrite(out, _unsealed_edit)
    before = out.read_bytes()
    ran = []
    with pytest.raises(UserInputError, match=r"x\.nc has no data_checksum.*--adopt-unsealed"):
        tiny(n_trials=trials).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == [] and out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.nc"]  # no parts, no lock
    with warnings.catch_warnings():  # fewer: "holds 2 trials ... left as is"
        warnings.simplefilter("ignore", StorageWarning)
        ds = tiny(n_trials=trials).run(out=out, progress=False, adopt_unsealed=True)  # trusted
    assert ds.sizes["trial"] == trials


def test_cli_run_on_a_file_without_a_checksum_says_how_to_adopt_it(tmp_path, capsys, written):
    study = tmp_path / "s.py"
    study.write_text(TINY_STUDY_FILE)
    out = tmp_path / "x.nc"
    shutil.copy(written, out)
    _rewrite(out, _unsealed_edit)
    before = out.read_bytes()
    assert cli.main(["run", str(study), "--trials", "3", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--adopt-unsealed" in err, err
    assert out.read_bytes() == before
    argv = ["run", str(study), "--trials", "3", "--quiet", "--adopt-unsealed", "--out", str(out)]
    assert cli.main(argv) == 0
    verify_checksum(xr.load_dataset(out), out)  # adopted: now sealed


# ---- files written before coordinates and attributes were covered ----------------------------
def _as_version_1(ds):
    ds.attrs["data_checksum"] = data_checksum(ds, version=1)
    return ds


def test_a_version_1_file_is_read_and_checked_on_its_data_variables(tmp_path, written):
    path = tmp_path / "x.nc"
    shutil.copy(written, path)
    _rewrite(path, _as_version_1)
    ds = xr.load_dataset(path)
    assert len(ds.attrs["data_checksum"]) == 16  # bare hex digits, as older files carry
    open_results(path)
    same = tiny().run(out=path, progress=False)  # reused as it is
    assert same.attrs["data_checksum"] == ds.attrs["data_checksum"]
    _rewrite(path, _halve_a_w2)
    with pytest.raises(UserInputError, match="over every data variable but wall_time"):
        open_results(path)


def test_a_checksum_of_an_unknown_version_is_refused(tmp_path, written):
    path = tmp_path / "x.nc"
    shutil.copy(written, path)

    def future(ds):
        ds.attrs["data_checksum"] = "v9:0123456789abcdef"
        return ds

    _rewrite(path, future)
    with pytest.raises(UserInputError, match="not one this version of infotaxis_bench knows"):
        open_results(path)


def test_the_checksum_survives_a_netcdf_round_trip_of_every_dtype(tmp_path, written):
    ds = xr.load_dataset(written)
    assert ds["label"].dtype.kind == "U" and ds["converged"].dtype == bool
    as_objects = ds.assign_coords(label=("arm", np.asarray(ds["label"].values, dtype=object)))
    assert data_checksum(as_objects) == ds.attrs["data_checksum"]


# ---- stored parts: trial index and content checksum --------------------------------------------
class Stop(Exception):
    pass


def _stop_after(trial: int):
    def on_trial(t, result):
        if t == trial:
            raise Stop

    return on_trial


@pytest.fixture(scope="module")
def uninterrupted() -> xr.Dataset:
    return tiny(n_trials=3).run(progress=False)


def _parts_of_three(tmp_path) -> tuple[Path, Path]:
    """An output whose run was interrupted after storing trials 0, 1 and 2."""
    out = tmp_path / "x.nc"
    with pytest.raises(Stop):
        tiny(n_trials=3).run(out=out, progress=False, on_trial=_stop_after(2))
    parts = out.with_name(out.name + ".parts")
    assert sorted(p.name for p in parts.glob("trial-*.npz")) == [
        f"trial-0000{i}.npz" for i in range(3)
    ]
    return out, parts


def _resave(part: Path, change) -> None:
    """Load a part, let `change(dict)` edit its arrays and save it again (the old checksum
    kept unless `change` sets another)."""
    with np.load(part) as z:
        blob = {k: z[k] for k in z.files}
    change(blob)
    with open(part, "wb") as fh:
        np.savez(fh, **blob)


def _copied_from_trial_0(parts: Path) -> None:
    shutil.copy(parts / "trial-00000.npz", parts / "trial-00002.npz")


def _edited_w2(parts: Path) -> None:
    def change(b):
        b["w2"] = b["w2"] * 0.5

    _resave(parts / "trial-00002.npz", change)


def _no_checksum(parts: Path) -> None:
    _resave(parts / "trial-00002.npz", lambda b: b.pop("checksum"))


def _wrong_shape_with_its_checksum(parts: Path) -> None:
    from infotaxis_bench.studies.results import TRIAL_KEYS
    from infotaxis_bench.studies.storage import part_checksum

    def change(b):
        b["w2"] = b["w2"][:, :1]  # one iteration of two
        b["checksum"] = np.array(part_checksum(str(b["config_hash"]), 2, b))
        assert set(TRIAL_KEYS) <= set(b)

    _resave(parts / "trial-00002.npz", change)


PART_DAMAGE = {
    "copied from trial 0": (_copied_from_trial_0, "holds trial 0, not trial 2"),
    "w2 edited and re-saved": (_edited_w2, "does not match its checksum"),
    "no checksum": (_no_checksum, "has no content checksum"),
    "w2 of another shape": (_wrong_shape_with_its_checksum, r"its w2 has shape \(2, 1\)"),
}


@pytest.mark.parametrize("damage", list(PART_DAMAGE), ids=list(PART_DAMAGE))
def test_an_untrusted_part_is_skipped_and_its_trial_recomputed(tmp_path, uninterrupted, damage):
    out, parts = _parts_of_three(tmp_path)
    damage_it, why = PART_DAMAGE[damage]
    damage_it(parts)
    ran = []
    with pytest.warns(StorageWarning, match=rf"damaged part .*trial-00002\.npz \(.*{why}"):
        ds = tiny(n_trials=3).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == [2]  # only that trial ran again; 0 and 1 were reused
    xr.testing.assert_identical(
        ds.drop_vars("wall_time"), uninterrupted.drop_vars("wall_time").assign_attrs(ds.attrs)
    )


def test_cli_an_edited_part_is_one_warning_line(tmp_path, capsys):
    out, parts = _parts_of_three(tmp_path)
    _edited_w2(parts)
    study = tmp_path / "s.py"
    study.write_text(
        "from infotaxis_bench.studies import Arm, Study\n"
        "study = Study(name='tiny', arms=[Arm('bald', posterior='gaussian'), Arm('random', posterior='gaussian', acquisition='random')], "
        "scenario='circle', scenario_kwargs={'h': 0.2}, n_robots=2, n_iterations=1, "
        "n_trials=3, n_source=4, n_field=2, seed=3)\n"
    )
    assert cli.main(["run", str(study), "--quiet", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("infotaxis-bench run: warning: skipping the damaged part ")
    assert "trial-00002.npz" in err and "does not match its checksum" in err


# ---- the bad-input table's invariant (one line, exit 2, the folder unchanged) ------------------
def _edited_results(edit):
    """A writer of `r.nc`: the results of the table's study file `s.py`, then edited."""

    def write(path: Path) -> None:
        from infotaxis_bench.studies import load_study

        load_study(path.parent / "s.py").run(out=path, progress=False)
        _rewrite(path, edit)

    return write


CASES = [
    table.case(
        "run-edited-output",
        "run s.py --out r.nc",
        "r.nc: its data do not match the checksum",
        "--overwrite",
        files={**table.S, "r.nc": _edited_results(_halve_a_w2)},
    ),
    table.case(
        "run-edited-output-more-trials",
        "run s.py --trials 2 --out r.nc",
        "r.nc: its data do not match the checksum",
        files={**table.S, "r.nc": _edited_results(_halve_a_w2)},
    ),
    table.case(
        "report-moved-node",
        "report r.nc --out rep",
        "r.nc: its data do not match the checksum",
        files={**table.S, "r.nc": _edited_results(_move_a_node)},
    ),
    table.case(
        "report-edited-config",
        "report r.nc --out rep",
        "do not match the checksum",
        files={**table.S, "r.nc": _edited_results(_edit_config)},
    ),
]


@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_bad_input(c, tmp_path, monkeypatch, capsys):
    table.test_bad_input(c, tmp_path, monkeypatch, capsys)


def test_the_demo_refuses_its_own_edited_results(tmp_path, written):
    from infotaxis_bench.commands.demo import _check_intact

    path = tmp_path / "results.nc"
    shutil.copy(written, path)
    _check_intact(path)
    _rewrite(path, _halve_a_w2)
    with pytest.raises(UserInputError, match="do not match the checksum.*pass --rerun"):
        _check_intact(path)
