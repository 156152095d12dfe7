"""Console entry point `infotaxis-bench`.

Each subcommand lives in `infotaxis_bench.commands.<name>` with `add_parser(subparsers)` and
`run(args) -> int`. Exit codes: 0 ok, 2 bad usage or input (one-line reason, no traceback;
argparse's usage errors are 2 as well), 1 failure (a numerical failure is one line; anything
else is a bug and keeps its traceback), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .errors import SolverError, UserInputError

# OS errors about a path the user named (a missing folder, no permission) are input errors
_PATH_ERRORS = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)

COMMANDS = ("generate", "train", "evaluate", "calibrate", "run", "report", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="infotaxis-bench",
        description=(
            "Define, run and compare active source-localization studies (CNWF-BALD and "
            "rivals). Start with `infotaxis-bench demo`; `infotaxis-bench COMMAND --help` "
            "describes each command."
        ),
        epilog="exit codes: 0 ok, 2 bad usage or input, 1 failure",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"infotaxis_bench.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"infotaxis_bench.commands.{name}":
                continue  # command not built yet
            raise
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        from .plugins import load_entry_points

        load_entry_points()  # installed packages' plug-ins (docs/plugins.md), before any name
        return int(args._run(args) or 0)
    except UserInputError as exc:
        _error(args.command, exc)
        return 2
    except _PATH_ERRORS as exc:
        _error(args.command, exc)
        return 2
    except SolverError as exc:
        _error(args.command, f"numerical failure: {exc}")
        return 1
    except KeyboardInterrupt:
        print(f"infotaxis-bench {args.command}: interrupted", file=sys.stderr)
        return 130


def _error(command: str, exc: BaseException | str) -> None:
    """One line on stderr: `infotaxis-bench CMD: error: reason`."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    print(f"infotaxis-bench {command}: error: {text}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
