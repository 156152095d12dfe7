"""Caps before work, and one line for what used to be a traceback (docs/faults.md, bad input).

Sizes estimated from the inputs and refused before anything is allocated: a source width or
margin whose admissible-region raster would take minutes and GBs, a `.geo` whose sizes (or
`--h`) ask for millions of nodes, a team of 10^6 robots. And gmsh files with a free curve in a
group or drawn in the x-z plane, amplitudes that overflow, a `make_study` that raises, a
study file that is a folder, a degenerate width in `generate`: one line, exit 2, the working
folder unchanged (the rows run through `test_bad_input`'s checks). Then the lock on `--out`
(an impossible PID, a PID reused by another process), a corrupt mesh cache, warnings of more
than one line and Ctrl-C while gmsh meshes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import psutil
import pytest
import test_bad_input as table
from test_own_geometry import GEO, GEO_OK

from infotaxis_bench import cli
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.studies.storage import OutputLock

SQ = "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n"


def toml(id, text, *needles, argv="scenario check s.toml"):
    return table.case(id, argv, *needles, files={"s.toml": text})


def geo(id, text, *needles, argv="scenario check m.geo"):
    return table.case(id, argv, *needles, files={"m.geo": text})


def study(id, kwargs, *needles, **changes):
    text = table.STUDY.replace("{H}", kwargs)
    for a, b in changes.items():
        text = text.replace(a, b)
    return table.case(id, "run s.py --out r.nc", *needles, files={"s.py": text})


GEO_FINE = GEO_OK.replace("0.25}", "1e-4}")  # every point's size 1e-4: 1.2e8 nodes
GEO_FREE_LINE = (  # a line that bounds no surface, put into `wall`
    GEO
    + "Point(5) = {2, 0, 0, 0.25}; Point(6) = {3, 0, 0, 0.25}; Line(5) = {5, 6};\n"
    + 'Physical Curve("wall") = {1, 2, 3, 4, 5};\nPhysical Surface("domain") = {1};\n'
)
GEO_XZ = GEO_OK.replace("{1, 1, 0, 0.25}", "{1, 0, 1, 0.25}").replace(
    "{0, 1, 0, 0.25}", "{0, 0, 1, 0.25}"
)  # the square drawn in the x-z plane

CASES = [
    # ---- item 8: the admissible-region raster (and a width the mesh cannot resolve)
    toml(
        "toml-width-below-the-mesh",
        SQ + "[sources]\nwidth = 0.003\n",
        "s.toml: source width (sources.width) 0.003 is below what the mesh resolves (h = 0.2)",
    ),
    toml("toml-width-1e-9", SQ + "[sources]\nwidth = 1e-9\n", "1e-09 is below what the mesh"),
    toml(
        "toml-margin-raster",
        SQ + "[sources]\nwidth = 0.1\nmargin = 1e-4\n",
        "sources.margin 0.0001 needs an admissible-region raster of about 6.4e+09 points",
        "more than 1,000,000; use a sources.margin of at least 0.008",
    ),
    toml(
        "generate-degenerate-width",
        SQ + "[sources]\nwidth = 1e-9\n",
        "is below what the mesh resolves",
        argv="generate --scenario s.toml --n 2 --out d.nc",
    ),
    study("run-width-below-the-mesh", '{"h": 0.2, "width": 1e-4}', "source width 0.0001 is below"),
    # ---- item 9: the node cap on .geo meshes
    geo(
        "geo-lc-1e-4",
        GEO_FINE,
        "m.geo: its mesh sizes (down to 0.0001) give about 120,000,000 nodes, more than 200,000",
    ),
    geo(
        "geo-h-1e-4",
        GEO_OK,
        "m.geo: mesh size h=0.0001 gives about 120,000,000 nodes",
        "choose a larger h",
        argv="scenario check m.geo --h 1e-4",
    ),
    # ---- what bypasses the size callback (issue 41): refused before gmsh meshes
    geo(
        "geo-transfinite",
        GEO_OK + "Transfinite Curve{1:4} = 1500; Transfinite Surface{1};\n",
        "m.geo: line 10: `Transfinite` sets explicit node counts, which the node cap cannot bound",
    ),
    geo("geo-recombine", GEO_OK + "Recombine Surface{1};\n", "`Recombine` recombines triangles"),
    geo(
        "geo-layers",
        GEO_OK + "Extrude {0, 0, 1} { Curve{1}; Layers{100000}; }\n",
        "`Layers` extrudes with explicit layer counts",
    ),
    geo("geo-smoothing-command", GEO_OK + "Smoothing Surface{1} = 100000000;\n", "`Smoothing`"),
    geo(
        "geo-mesh-smoothing",
        GEO_OK + "Mesh.Smoothing = 100000000;\n",
        "m.geo: Mesh.Smoothing = 1e+08 (smoothing passes); at most 100 is allowed",
    ),
    geo(
        "geo-mesh-smoothing-computed",
        GEO_OK + "n = 10^8;\nMesh.Smoothing = n;\n",
        "Mesh.Smoothing = 1e+08",
    ),
    geo("geo-element-order", GEO_OK + "Mesh.ElementOrder = 9;\n", "Mesh.ElementOrder = 9"),
    geo("geo-mesh-command", GEO_FINE + "Mesh 2;\n", "`Mesh` meshes while gmsh reads the file"),
    geo("geo-refine-mesh", GEO_OK + "RefineMesh;\n", "`RefineMesh` refines the mesh"),
    geo("geo-set-order", GEO_OK + "SetOrder 2;\n", "`SetOrder` sets the element order"),
    geo("geo-recombine-all", GEO_OK + "Mesh.RecombineAll = 1;\n", "Mesh.RecombineAll = 1"),
    # ---- item 11: robots
    study(
        "run-a-million-robots",
        '{"h": 0.3}',
        "n_robots (number of robots) must be at most 1,000, got 1,000,000",
        **{"n_robots=2": "n_robots=10**6"},
    ),
    table.case(
        "demo-a-million-robots",
        "demo --robots 1000000 --out d --quiet",
        "n_robots (number of robots) must be at most 1,000",
    ),
    # ---- item 12: gmsh files that used to raise KeyError or give degenerate cells
    geo(
        "geo-free-line-in-wall",
        GEO_FREE_LINE,
        "m.geo: physical group 'wall' holds curve 5, which bounds no meshed surface",
    ),
    geo("geo-xz-plane", GEO_XZ, "m.geo: the geometry is not flat in the x-y plane"),
    # ---- item 13: amplitudes refused by `scenario check`, not in the trial
    toml(
        "toml-amplitude-1e300",
        SQ + "[sources]\namplitude = [1e300, 1e300]\n",
        "s.toml: sources.amplitude must lie within 1e-100..1e+100, got [1e+300, 1e+300]",
    ),
    study(
        "run-amplitude-1e300",
        '{"h": 0.2, "amplitude_range": [1e300, 1e300]}',
        "amplitude_range must lie within 1e-100..1e+100",
    ),
    # ---- item 17 and the smaller ones
    table.case(
        "run-make-study-raises",
        "run s.py --out r.nc",
        "s.py: make_study(trials=...) failed: RuntimeError: no such site",
        files={"s.py": "def make_study(trials=None):\n    raise RuntimeError('no such site')\n"},
    ),
    table.case(
        "run-make-study-exits",
        "run s.py --out r.nc",
        "s.py: make_study(trials=...) exited with code 4",
        files={"s.py": "import sys\n\ndef make_study(trials=None):\n    sys.exit(4)\n"},
    ),
    table.case(
        "run-study-file-is-a-folder",
        "run s.py --out r.nc",
        "study file s.py is a folder; give the study's .py file",
        files={"s.py": lambda p: p.mkdir()},
    ),
]


@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_bad_input(c, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    t0 = time.perf_counter()
    table.test_bad_input(c, tmp_path, monkeypatch, capsys)
    assert time.perf_counter() - t0 < 120  # refused from an estimate, not after the work
    assert not list((tmp_path / "cache").rglob("user-*"))  # nothing cached for a refused file


def test_a_geo_under_the_cap_still_meshes_as_before(tmp_path, monkeypatch):
    """The trial mesh only estimates: the mesh itself is gmsh's own for the file's sizes."""
    import gmsh

    from infotaxis_bench.geometry.gmsh_file import read_gmsh_file

    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "m.geo"
    path.write_text(GEO_OK.replace("0.25}", "0.05}"))
    mesh, _ = read_gmsh_file(path)
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.option.setNumber("Mesh.RandomSeed", 1)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.open(str(path))
        gmsh.model.mesh.generate(2)
        plain = len(gmsh.model.mesh.getNodes()[0])
    finally:
        gmsh.finalize()
    assert len(mesh.points) == plain > 400


# ---- item 15: the lock on --out --------------------------------------------------------------
def _lock(out: Path, pid: int, since: float) -> None:
    Path(f"{out}.lock").write_text(f"{os.uname().nodename} {pid} {since:.0f}\n")


def test_a_geo_with_a_few_smoothing_passes_still_meshes(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    geo = tmp_path / "m.geo"
    geo.write_text(GEO_OK + "Mesh.Smoothing = 5;\n")
    assert get_scenario(str(geo)).domain.n > 10


def test_meshing_past_the_time_limit_ends_gmsh_with_one_line(tmp_path, monkeypatch, capsys):
    from infotaxis_bench.geometry import gmsh_sizes

    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(gmsh_sizes, "MAX_MESH_SECONDS", 0.0)
    (tmp_path / "m.geo").write_text(GEO_OK)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["scenario", "check", "m.geo"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "m.geo: meshing took more than 0 s and was stopped" in err
    import gmsh

    assert not gmsh.isInitialized()  # finalized: the next mesh starts clean
    monkeypatch.setattr(gmsh_sizes, "MAX_MESH_SECONDS", 60.0)
    assert get_scenario(str(tmp_path / "m.geo")).domain.n > 10


def test_a_lock_naming_a_pid_that_cannot_exist_is_taken_over(tmp_path):
    out = tmp_path / "x.nc"
    _lock(out, 99999999999, time.time())
    lock = OutputLock(out).acquire()
    try:
        assert Path(f"{out}.lock").read_text().split()[1] == str(os.getpid())
    finally:
        lock.release()


def test_a_lock_naming_a_live_process_started_after_it_is_taken_over(tmp_path):
    """The PID of a dead run, now another program's: it started after the lock was written."""
    out = tmp_path / "x.nc"
    _lock(out, os.getpid(), psutil.Process().create_time() - 3600)
    lock = OutputLock(out).acquire()
    try:
        assert Path(f"{out}.lock").read_text().split()[1] == str(os.getpid())
    finally:
        lock.release()
    _lock(out, os.getpid(), time.time())  # written by this process: still busy
    with pytest.raises(Exception, match="is being written by another run"):
        OutputLock(out).acquire()


# ---- smaller: a corrupt mesh cache, warnings, Ctrl-C while meshing ------------------------------
def test_a_corrupt_user_mesh_cache_is_rewritten(tmp_path, monkeypatch):
    from infotaxis_bench.scenarios import get_scenario

    cache = tmp_path / "cache"
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(cache))
    plan = tmp_path / "s.toml"
    plan.write_text(SQ)
    get_scenario(str(plan))
    (stored,) = cache.rglob("user-*.npz")
    stored.write_bytes(b"not an npz")
    with pytest.warns(UserWarning, match="rebuilding it"):
        get_scenario(str(plan))
    assert stored.read_bytes() != b"not an npz"  # rewritten ...
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        get_scenario(str(plan))  # ... so the next run reads it without a word


def test_a_multi_line_warning_of_another_library_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.py").write_text(
        "import warnings\nwarnings.warn('first line\\n  second line', RuntimeWarning)\n"
        "raise RuntimeError('stop here')\n"
    )
    assert cli.main(["run", "s.py", "--out", "r.nc"]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert lines == [
        "infotaxis-bench run: warning: RuntimeWarning: first line second line (s.py:2)",
        f"infotaxis-bench run: error: {Path('s.py')} failed to load: RuntimeError: stop here",
    ]


CTRL_C = """
import os, signal, sys
from infotaxis_bench import cli
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.geometry import gmsh_sizes

# as at a terminal: a process started in the background of a non-interactive shell (nohup,
# `cmd &`, some CI runners) inherits SIGINT ignored, and then Ctrl-C rightly does nothing
signal.signal(signal.SIGINT, signal.default_int_handler)

# Ctrl-C arrives inside gmsh, deterministically: the 50th call of the mesh-size callback of
# the PHASE-th meshing (1 the trial mesh, 2 the mesh itself) sends SIGINT to this process
PHASE = int(sys.argv[1])
state = {"phase": 0, "calls": 0}
real_generate, real_call = gmsh_sizes._generate, gmsh_sizes._Sizes.__call__

def generate(*args):
    state["phase"] += 1
    state["calls"] = 0
    return real_generate(*args)

def call(self, *args):
    state["calls"] += 1
    if state["phase"] == PHASE and state["calls"] == 50:
        print("signalled", flush=True)
        os.kill(os.getpid(), signal.SIGINT)
    return real_call(self, *args)

gmsh_sizes._generate = generate
gmsh_sizes._Sizes.__call__ = call
sys.exit(cli.main(["scenario", "check", "m.geo", "--quiet"]))
"""


@pytest.mark.parametrize("phase", [1, 2])  # in the trial mesh, in the mesh itself
def test_ctrl_c_while_gmsh_meshes_says_interrupted(tmp_path, phase):
    """gmsh resets SIGINT to the default action unless told not to: the process then died of
    the signal with no line. Now the mesher returns, and the CLI says `interrupted` (130)."""
    (tmp_path / "m.geo").write_text(GEO_OK.replace("0.25}", "0.05}"))
    env = {**os.environ, "INFOTAXIS_BENCH_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(CTRL_C), str(phase)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.stdout.split() == ["signalled"], (proc.stdout, proc.stderr)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip().splitlines() == ["infotaxis-bench scenario: interrupted"]
    assert not list(tmp_path.glob("*.png"))
