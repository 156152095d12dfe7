"""A gmsh `.geo` file is a program: what it may do, checked before gmsh sees it.

gmsh's geometry language can run shell commands (`SystemCall`, `System`,
`NonBlockingSystemCall`, `Shell`), start other programs (`OnelabRun`, `OnelabAction`), write,
rename or delete files (`Save`, `Print`, `Printf(...) > "file"`, `CreateDir`, `DeleteFile`,
`RenameFile`), run plug-ins (`Plugin`), set the options that name executables and the files
gmsh writes on exit (`General.*`, `Solver.*`), pause (`Sleep`) or end the process (`Exit`),
and read other files (`Include`, `Merge`, `ShapeFromFile`, `ListFromFile`). A scenario file
is shared between users and re-opened by every worker process, so `check_gmsh_file` refuses,
before gmsh reads the file, every use of the first kind, and reads of files outside the
file's folder or of paths computed while gmsh runs; included and merged files are checked in
turn. A mesh needs none of these.

The check reads the text with gmsh's own lexical rules (`Parser/Gmsh.l`): `//` and `/* */`
comments, strings between `"` or `'` with no escapes, names `[A-Za-z_][A-Za-z0-9_]*`, so a
name inside a comment or a string is not a command. Two places where gmsh (some versions)
reads the text differently are covered: it skips a false `If` branch by scanning characters
without reading strings, so a string holding `EndIf` (or `Else`, `ElseIf`, `EndFor`,
`Return`) can end the skip inside the string: the text after each such word in a string or
comment is read as commands too; and it cuts strings at 1023 characters and reads the rest as
commands: longer strings are refused. A file starting with a mesh header (`$MeshFormat`,
`$NOD`) is read by gmsh as a mesh, never as commands; any other content is a program whatever
its suffix (gmsh reads a `.msh` it cannot parse as a mesh as a `.geo`).
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import UserInputError

#: names that reach outside the mesher -> what they do (refused anywhere outside comments and
#: strings; as in gmsh, names are case-sensitive)
FORBIDDEN = {
    "SystemCall": "runs a shell command",
    "System": "runs a shell command",
    "NonBlockingSystemCall": "runs a shell command",
    "NonBlockingSystem": "runs a shell command",
    "Shell": "runs a shell command",
    "OnelabRun": "starts another program",
    "OnelabAction": "drives other programs",
    "Save": "writes a file",
    "Print": "writes a file",
    "CreateDir": "creates a folder",
    "DeleteFile": "deletes a file",
    "RenameFile": "renames a file",
    "Plugin": "runs a gmsh plug-in (plug-ins write files and start solvers)",
    "General": "sets gmsh's general options (executables, files written on exit)",
    "Solver": "sets the solvers gmsh starts",
    "Sleep": "pauses gmsh",
    "Exit": "ends the process",
}
#: names that set the mesh's node counts or element kind directly, or mesh while gmsh reads
#: the file, around the size callback that keeps a mesh within the node cap
#: (`gmsh_sizes.py`): refused, as the others are (the `Mesh.*` options are allowed, and
#: capped once gmsh has read the file)
STRUCTURED = {
    "Transfinite": "sets explicit node counts, which the node cap cannot bound",
    "TransfQuadTri": "sets explicit node counts, which the node cap cannot bound",
    "Layers": "extrudes with explicit layer counts, which the node cap cannot bound",
    "Recombine": "recombines triangles into quadrangles (a scenario needs triangles)",
    "Smoothing": "sets a number of smoothing passes (use the capped Mesh.Smoothing option)",
    # meshing commands run while gmsh reads the file, before the node cap is checked
    "Mesh": "meshes while gmsh reads the file, before the node cap is checked",
    "RefineMesh": "refines the mesh while gmsh reads the file (4x the nodes per pass)",
    "OptimizeMesh": "optimizes the mesh while gmsh reads the file",
    "SetOrder": "sets the element order (a scenario needs 3-node triangles)",
    "RecombineMesh": "recombines the mesh into quadrangles (a scenario needs triangles)",
    "AdaptMesh": "adapts the mesh while gmsh reads the file",
}
#: names that read a file: a literal path inside the file's folder only
READS = {
    "Include": "includes",
    "Merge": "merges",
    "MergeWithBoundingBox": "merges",
    "ShapeFromFile": "reads",
    "ListFromFile": "reads",
}
INCLUDED_SUFFIXES = (".geo", ".msh")  # what Include and Merge may name (checked in turn)
MAX_STRING = 1000  # gmsh cuts a string at 1023 characters and reads the rest as commands
MESH_HEADERS = (b"$MeshFormat", b"$NOD")

_TOKEN = re.compile(
    r"""
      (?P<ws>\s+)
    | (?P<comment>//[^\n]*|/\*.*?(?:\*/|\Z))
    | (?P<string>"[^"]*(?:"|\Z)|'[^']*(?:'|\Z))
    | (?P<number>\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)
    | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
    | (?P<other>.)
    """,
    re.S | re.X,
)
# where gmsh's skipping of a false branch, a loop or a function body ends (`Parser/Gmsh.l`,
# `skip` and `skipTest`: the word not preceded or followed by a letter or `_`)
_RESUME = re.compile(r"(?<![A-Za-z_])(?:EndIf|ElseIf|Else|EndFor|Return)(?![A-Za-z_])")


def is_mesh_file(data: bytes) -> bool:
    """Whether gmsh reads these bytes as a mesh (a mesh header first), not as commands."""
    return data.lstrip().startswith(MESH_HEADERS)


def check_gmsh_file(path: str | Path) -> list[Path]:
    """Refuse a gmsh file that could do more than describe a geometry (module docstring);
    return every file gmsh will read for it: the file, then what it includes or merges.
    The error is one line naming the file, the line and the command."""
    path = Path(path).resolve()
    files: list[Path] = []
    _check(path, path.parent, files, [])
    return files


def _check(path: Path, root: Path, files: list[Path], stack: list[Path]) -> None:
    if path in stack:
        raise UserInputError(f"{path.name} includes itself (through {stack[-1].name})")
    if path in files:
        return
    files.append(path)
    data = path.read_bytes()
    if is_mesh_file(data):
        return
    text = data.decode("latin-1")  # gmsh reads bytes; every byte is one character here
    for kind, word, at, target in _commands(text):
        line = text.count("\n", 0, at) + 1
        where = f"{path.name}: line {line}"
        if kind == "forbidden":
            raise UserInputError(
                f"{where}: `{word}` {FORBIDDEN[word]}; a scenario's gmsh file may only "
                "describe a geometry and its mesh, so this is refused (docs/own-geometry.md)"
            )
        if kind == "structured":
            raise UserInputError(
                f"{where}: `{word}` {STRUCTURED[word]}; give mesh sizes instead (a point's lc, "
                "Mesh.MeshSizeMax or --h), so this is refused (docs/own-geometry.md)"
            )
        if kind == "long":
            raise UserInputError(
                f"{where}: a string of more than {MAX_STRING} characters (gmsh cuts it and "
                "reads the rest as commands)"
            )
        if kind == "printf":
            raise UserInputError(
                f"{where}: `Printf(...) >` writes a file; a scenario's gmsh file may only "
                "describe a geometry and its mesh (drop the redirection)"
            )
        if target is None:
            raise UserInputError(
                f"{where}: `{word}` {READS[word]} a path computed while gmsh runs; give the "
                "file name as a literal string"
            )
        other = (path.parent / target).resolve()
        if not other.is_relative_to(root):
            raise UserInputError(
                f"{where}: `{word}` {READS[word]} {target!r}, outside the scenario file's "
                f"folder {root}; only files in that folder (or below it) are read"
            )
        if not other.is_file():
            raise UserInputError(
                f"{where}: `{word}` {READS[word]} {target!r}, which does not exist"
            )
        if word in ("Include", "Merge", "MergeWithBoundingBox"):
            if other.suffix.lower() not in INCLUDED_SUFFIXES:
                raise UserInputError(
                    f"{where}: `{word}` {READS[word]} {target!r}; only .geo and .msh files "
                    "are included or merged (they are checked as this one is)"
                )
            _check(other, root, files, [*stack, path])
        elif other not in files:
            files.append(other)


def _commands(text: str):
    """`(kind, word, offset, path)` for each command of concern: `forbidden` names, `long`
    strings, `printf` redirections, and file `reads` with their literal path (None when the
    path is computed). The text is read from its start, and from after every word that can
    end one of gmsh's skips inside a string or a comment (until the reading falls back into
    step with the first one)."""
    starts: set[int] = set()  # token offsets of the reading from the start
    todo, seen = [0], set()
    while todo:
        begin = todo.pop()
        if begin in seen:
            continue
        seen.add(begin)
        tokens = []
        for m in _TOKEN.finditer(text, begin):
            if begin and m.start() in starts:
                break  # back in step with the reading from the start: the rest is the same
            if m.lastgroup == "ws":
                continue
            if not begin:
                starts.add(m.start())
            tokens.append(m)
            if m.lastgroup in ("string", "comment"):
                if m.lastgroup == "string" and len(m.group()) > MAX_STRING + 2:
                    yield "long", "", m.start(), None
                todo += [m.start() + r.end() for r in _RESUME.finditer(m.group())]
        yield from _uses(tokens)


def _uses(tokens):
    """The commands of concern in one reading's tokens (comments and strings skipped)."""
    code = [m for m in tokens if m.lastgroup != "comment"]
    for i, m in enumerate(code):
        if m.lastgroup != "name":
            continue
        word = m.group()
        if word in FORBIDDEN:
            yield "forbidden", word, m.start(), None
        elif word in STRUCTURED and not _option_of(code, i, "Mesh") and not _group(code, i):
            yield "structured", word, m.start(), None
        elif word in READS:
            yield "read", word, m.start(), _literal_path(code, i, word)
        elif word == "Printf" and _redirected(code, i):
            yield "printf", word, m.start(), None


def _group(code, i: int) -> bool:
    """Whether the name at `code[i]` names an option group (`Mesh` in `Mesh.Smoothing`)."""
    return i + 1 < len(code) and code[i + 1].group() == "."


def _option_of(code, i: int, group: str) -> bool:
    """Whether the name at `code[i]` is an option of `group` (`Mesh.Smoothing`)."""
    return i >= 2 and code[i - 1].group() == "." and code[i - 2].group() == group


def _literal_path(code, i: int, word: str) -> str | None:
    """The path of `Include "p";` / `Merge "p";` or `ShapeFromFile("p")`, or None when it is
    not one literal string."""
    after = code[i + 1 : i + 4]
    text, kinds = [m.group() for m in after], [m.lastgroup for m in after]
    if word in ("ShapeFromFile", "ListFromFile"):
        ok = text[:1] == ["("] and kinds[1:2] == ["string"] and text[2:3] == [")"]
        return text[1][1:-1] if ok else None
    ok = kinds[:1] == ["string"] and text[1:2] == [";"]
    return text[0][1:-1] if ok else None


def _redirected(code, i: int) -> bool:
    """Whether `Printf(...)` at `code[i]` is followed by `>` (written to a file)."""
    depth = 0
    for j in range(i + 1, len(code)):
        t = code[j].group()
        if t == "(":
            depth += 1
        elif t == ")":
            depth -= 1
            if depth == 0:
                return j + 1 < len(code) and code[j + 1].group() == ">"
        elif depth == 0:
            return False
    return False
