"""A gmsh file is a program: the commands that reach outside the mesher are refused before
gmsh sees the file (geometry/gmsh_script.py, docs/own-geometry.md "A .geo is a program").

The commands used here are harmless (`touch` of a file in the test's folder); each test checks
that the file was not created.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from test_own_geometry import GEO_OK

from infotaxis_bench import cli
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry.gmsh_file import file_digest_of
from infotaxis_bench.geometry.gmsh_script import check_gmsh_file
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.scenarios.user import scenario_digest


@pytest.fixture
def cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(root))
    return root


def _touching(marker: Path, command: str = "SystemCall") -> str:
    return GEO_OK + f'{command} "touch {marker}";\n'


def test_gmsh_itself_runs_the_command(tmp_path):
    """Why the check exists: opened by gmsh, the file runs its shell command."""
    import gmsh

    marker = tmp_path / "ran"
    geo = tmp_path / "m.geo"
    geo.write_text(_touching(marker))
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(geo))
    finally:
        gmsh.finalize()
    assert marker.exists()


def test_scenario_check_refuses_a_system_call_in_one_line_and_runs_nothing(
    tmp_path, cache, monkeypatch, capsys
):
    marker = tmp_path / "ran"
    work = tmp_path / "work"
    work.mkdir()
    (work / "m.geo").write_text(_touching(marker))
    monkeypatch.chdir(work)
    before = sorted(p.name for p in work.iterdir())
    assert cli.main(["scenario", "check", "m.geo"]) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("infotaxis-bench scenario: error: m.geo: line 10: `SystemCall`")
    assert "runs a shell command" in err
    assert not marker.exists()
    assert sorted(p.name for p in work.iterdir()) == before  # no picture
    assert not any(cache.rglob("*.npz"))  # nothing cached


@pytest.mark.parametrize(
    "name, text",
    [
        ("m.geo", None),  # the .geo itself
        ("m.msh", None),  # gmsh reads a .msh it cannot parse as a mesh as a .geo
        ("M.GEO", None),
        ("s.toml", '[geometry]\nfile = "m.geo"\n'),  # a floor plan naming the .geo
    ],
)
def test_every_way_in_refuses_it(tmp_path, cache, name, text):
    marker = tmp_path / "ran"
    target = tmp_path / name
    if text is None:
        target.write_text(_touching(marker))
    else:
        (tmp_path / "m.geo").write_text(_touching(marker))
        target.write_text(text)
    with pytest.raises(UserInputError, match="`SystemCall` runs a shell command"):
        get_scenario(str(target))
    assert not marker.exists()


def test_a_command_in_an_included_file_is_refused(tmp_path, cache):
    marker = tmp_path / "ran"
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "extra.geo").write_text(f'System "touch {marker}";\n')
    (tmp_path / "m.geo").write_text(GEO_OK + 'Include "parts/extra.geo";\n')
    with pytest.raises(UserInputError, match=r"extra\.geo: line 1: `System` runs a shell"):
        get_scenario(str(tmp_path / "m.geo"))
    assert not marker.exists()


REFUSED = {
    "system": ('System "touch x";', "`System` runs a shell command"),
    "non-blocking": ('NonBlockingSystemCall "touch x";', "`NonBlockingSystemCall` runs a shell"),
    "shell": ('Shell "touch x";', "`Shell` runs a shell command"),
    "onelab-run": ('OnelabRun("x", "touch x");', "`OnelabRun` starts another program"),
    "save": ('Save "x.msh";', "`Save` writes a file"),
    "print": ('Print "x.png";', "`Print` writes a file"),
    "printf-to-a-file": ('Printf("%g", 1) > "x.txt";', r"`Printf\(...\) >` writes a file"),
    "create-dir": ('CreateDir "x";', "`CreateDir` creates a folder"),
    "delete-file": ('DeleteFile "x";', "`DeleteFile` deletes a file"),
    "plugin": ("Plugin(Crack).Run;", "`Plugin` runs a gmsh plug-in"),
    "general-option": ('General.SessionFileName = "x";', "`General` sets gmsh's general"),
    "solver-option": ('Solver.Executable0 = "touch";', "`Solver` sets the solvers"),
    "exit": ("Exit;", "`Exit` ends the process"),
    "sleep": ("Sleep 1e9;", "`Sleep` pauses gmsh"),
    "glued-to-a-number": ("x = 1SystemCall;", "`SystemCall`"),
    "include-above": ('Include "../other.geo";', "outside the scenario file's folder"),
    "include-absolute": ('Include "/etc/hostname";', "outside the scenario file's folder"),
    "include-computed": ('Include StrCat("a", ".geo");', "a path computed while gmsh runs"),
    "merge-above": ('Merge "../other.msh";', "outside the scenario file's folder"),
    "shape-from-file-above": ('v() = ShapeFromFile("../x.step");', "outside the scenario"),
    "include-missing": ('Include "nope.geo";', "which does not exist"),
    "include-itself": ('Include "m.geo";', "m.geo includes itself"),
    "include-a-text-file": ('Include "notes.txt";', "only .geo and .msh files"),
    "skipped-branch-ending-in-a-string": (
        "If (0)\n  s = \"EndIf SystemCall 'touch x'; \";\nEndIf",
        "line 11: `SystemCall`",
    ),
    "string-gmsh-cuts": ('s = "' + "a" * 1200 + '";', "a string of more than 1000 characters"),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_what_reaches_outside_the_mesher_is_refused(tmp_path, case):
    line, message = REFUSED[case]
    (tmp_path / "notes.txt").write_text("x = 1;\n")
    (tmp_path / "m.geo").write_text(GEO_OK + line + "\n")
    with pytest.raises(UserInputError, match=message) as err:
        check_gmsh_file(tmp_path / "m.geo")
    assert "\n" not in str(err.value)


def test_comments_strings_and_plain_commands_are_not_refused(tmp_path, cache):
    text = (
        GEO_OK
        + '// SystemCall "touch x"; Include "/etc/passwd";\n'
        + '/* Save "x.msh";\n   Exit; */\n'
        + "name = 'System and Save are just words here';\n"
        + 'Printf("a mesh of %g points", 4);\n'
        + "Mesh.Algorithm = 6;\n"
    )
    (tmp_path / "m.geo").write_text(text)
    assert check_gmsh_file(tmp_path / "m.geo") == [(tmp_path / "m.geo").resolve()]
    assert get_scenario(str(tmp_path / "m.geo")).domain.n > 4


def test_an_included_file_in_the_folder_is_read_and_hashed(tmp_path, cache):
    walls = 'Physical Curve("wall") = {1, 3};\n'
    main = GEO_OK.replace(walls, 'Include "walls.geo";\n')
    assert main != GEO_OK
    (tmp_path / "m.geo").write_text(main)
    (tmp_path / "walls.geo").write_text(walls)
    sc = get_scenario(str(tmp_path / "m.geo"))
    assert sc.spec.files == [(tmp_path / "m.geo").resolve(), (tmp_path / "walls.geo").resolve()]
    digest, mesh_digest = scenario_digest(tmp_path / "m.geo"), file_digest_of(sc.spec.files, None)
    (tmp_path / "walls.geo").write_text(walls + "// edited\n")
    assert scenario_digest(tmp_path / "m.geo") != digest  # an edited include: another study
    assert file_digest_of(sc.spec.files, None) != mesh_digest  # ... and another cached mesh


def test_a_mesh_file_is_not_read_as_commands(tmp_path, cache):
    import gmsh

    geo = tmp_path / "m.geo"
    geo.write_text(GEO_OK)
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(geo))
        gmsh.model.mesh.generate(2)
        gmsh.write(str(tmp_path / "m.msh"))
    finally:
        gmsh.finalize()
    assert check_gmsh_file(tmp_path / "m.msh") == [(tmp_path / "m.msh").resolve()]
    assert get_scenario(str(tmp_path / "m.msh")).domain.n > 4
