"""Caches no one else can write: the project's cache (meshes, flows, temper fits) and numba's
kernel cache are private to the user, refused when another user could write them, and every
mesh or flow entry is checked against the checksum of what it holds (docs/faults.md)."""

from __future__ import annotations

import os
import stat
import tempfile
import warnings

import numba
import numpy as np
import pytest

from infotaxis_bench import cli
from infotaxis_bench.geometry.mesh import load_mesh
from infotaxis_bench.models import kernels
from infotaxis_bench.paths import CacheError, cache_dir, save_checked_npz
from infotaxis_bench.scenarios import flows as flow_cache
from infotaxis_bench.scenarios import get_scenario


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_cache_folders_are_created_owner_only(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    path = cache_dir("meshes")
    assert mode(tmp_path / "cache") == mode(path) == 0o700


@pytest.mark.parametrize("where", ["root", "sub"])
def test_a_cache_others_can_write_is_refused_with_the_fix(tmp_path, monkeypatch, where):
    root = tmp_path / "cache"
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(root))
    cache_dir("meshes")
    loose = root if where == "root" else root / "meshes"
    os.chmod(loose, 0o777)
    with pytest.raises(CacheError, match=f"{loose} is writable by group or others .*chmod go-w"):
        cache_dir("meshes")


def test_a_cache_owned_by_someone_else_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    cache_dir("flows")
    monkeypatch.setattr(os, "getuid", lambda: os.stat(tmp_path).st_uid + 4242)
    with pytest.raises(CacheError, match="is owned by another user.*INFOTAXIS_BENCH_CACHE"):
        cache_dir("flows")


def test_a_cache_in_a_folder_anyone_may_rename_in_is_refused(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)  # no sticky bit: anyone can swap our folder for theirs
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(shared / "cache"))
    with pytest.raises(CacheError, match="which anyone may write"):
        cache_dir("temper")
    os.chmod(shared, 0o1777)  # like /tmp: entries are renamed only by their owner
    assert mode(cache_dir("temper")) == 0o700


@pytest.fixture
def fresh_process(monkeypatch):
    """`generate` keeps one scenario per process (with its mesh): start without any."""
    import importlib

    monkeypatch.setattr(importlib.import_module("infotaxis_bench.data.generate"), "_SCENARIOS", {})


def test_the_cli_refuses_an_unsafe_cache_in_one_line(tmp_path, monkeypatch, capsys, fresh_process):
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    os.chmod(root, 0o775)
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(root))
    monkeypatch.chdir(tmp_path)
    rc = cli.main(["generate", "--n", "1", "--h", "0.3", "--out", "d.nc", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "writable by group or others" in err, err
    assert not (tmp_path / "d.nc").exists() and not (root / "meshes").exists()


# ---- numba's kernel cache (its index is a pickle: a planted one runs code) ---------------------
def test_kernel_cache_skips_an_in_tree_cache_others_can_write(tmp_path, monkeypatch):
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    tree = tmp_path / "pkg" / "__pycache__"
    tree.mkdir(parents=True)
    os.chmod(tree, 0o777)
    path = kernels._place_cache(str(tree))
    assert path == str(tmp_path / "cache" / "numba") == numba.config.CACHE_DIR
    assert mode(path) == 0o700
    os.chmod(tree, 0o755)
    os.chmod(tree.parent, 0o777)  # its folder writable by others: __pycache__ can be swapped
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    assert kernels._place_cache(str(tree)) == str(tmp_path / "cache" / "numba")


def test_kernel_cache_refuses_a_project_cache_others_can_write(tmp_path, monkeypatch):
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    root = tmp_path / "cache"
    (root / "numba").mkdir(parents=True)
    os.chmod(root / "numba", 0o777)
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(root))
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(CacheError, match="numba is writable by group or others"):
        kernels._place_cache(str(blocker / "__pycache__"))


def test_kernel_cache_refuses_a_numba_cache_dir_others_can_write(tmp_path, monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir()
    os.chmod(mine, 0o777)
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(mine))
    with pytest.raises(CacheError, match="NUMBA_CACHE_DIR .* is writable by group or others"):
        kernels._place_cache(str(tmp_path / "pkg" / "__pycache__"))


def test_no_writable_kernel_cache_is_a_private_fresh_folder_never_a_predictable_one(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(blocker / "cache"))  # cannot be created
    with pytest.warns(UserWarning, match="no writable kernel cache"):
        path = kernels._place_cache(str(blocker / "__pycache__"))
    assert path == numba.config.CACHE_DIR
    assert path != os.path.join(tempfile.gettempdir(), "infotaxis_bench-numba")
    assert os.path.basename(path).startswith("infotaxis_bench-numba-") and mode(path) == 0o700


# ---- entries checked against what they claim ------------------------------------------------
def test_a_mesh_cache_entry_with_scaled_points_is_rebuilt_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path))
    first = load_mesh("circle", 0.3)
    (path,) = (tmp_path / "meshes").glob("circle-*.npz")
    with np.load(path) as z:
        arrays = dict(z)
    arrays["points"] = arrays["points"] * 1.01  # a valid mesh, but not the one it claims
    np.savez(path, **arrays)  # the old checksum kept: it no longer matches
    with pytest.warns(UserWarning, match="does not match its checksum"):
        again = load_mesh("circle", 0.3)
    np.testing.assert_array_equal(again.points, first.points)
    with warnings.catch_warnings():  # rewritten: good on the next load
        warnings.simplefilter("error")
        np.testing.assert_array_equal(load_mesh("circle", 0.3).points, first.points)


def test_a_mesh_cache_entry_without_a_checksum_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path))
    first = load_mesh("circle", 0.3)
    (path,) = (tmp_path / "meshes").glob("circle-*.npz")
    np.savez(path, points=first.points * 1.01, triangles=first.triangles)
    with pytest.warns(UserWarning, match="no content checksum"):
        np.testing.assert_array_equal(load_mesh("circle", 0.3).points, first.points)


def test_a_flow_cache_entry_edited_is_rebuilt_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    sc = get_scenario("hallway", h=0.35)
    mask = np.array([True, False, False, False, False, True])
    v = np.array(sc.velocity(mask))
    (path,) = (tmp_path / "flows").glob("hallway-*.npz")
    with np.load(path) as z:
        arrays = dict(z)
    arrays["velocity"] = arrays["velocity"][::-1]  # the same mean speed, another flow
    np.savez(path, **arrays)
    monkeypatch.setattr(flow_cache, "_FLOWS", {})
    with pytest.warns(UserWarning, match="flow cache .*does not match its checksum"):
        np.testing.assert_array_equal(sc.velocity(mask), v)


def test_a_checked_entry_round_trips(tmp_path):
    from infotaxis_bench.paths import load_checked_npz

    a = {"x": np.arange(5.0), "name": np.array("abc")}
    save_checked_npz(tmp_path / "e.npz", a)
    back = load_checked_npz(tmp_path / "e.npz")
    assert set(back) == {"x", "name"}
    np.testing.assert_array_equal(back["x"], a["x"])


def test_a_cache_that_cannot_be_made_is_one_line(tmp_path, monkeypatch, capsys, fresh_process):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(blocker / "cache"))  # under a file
    monkeypatch.chdir(tmp_path)
    rc = cli.main(["generate", "--n", "1", "--h", "0.3", "--out", "d.nc", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert str(blocker) in err and not (tmp_path / "d.nc").exists()
