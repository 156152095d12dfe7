"""Console entry point `infotaxis-bench`.

Each subcommand lives in `infotaxis_bench.commands.<name>` with `add_parser(subparsers)` and
`run(args) -> int`. Exit codes: 0 ok, 2 bad usage or input (one-line reason, no traceback;
argparse's usage errors are 2 as well), 1 failure (a numerical failure is one line; anything
else is a bug and keeps its traceback), 130 interrupted, 143 terminated (SIGTERM).

Numeric and JSON options are checked for every command by one table
(`commands.options.check_options`) before the command runs. The package's own warnings (a
damaged part skipped, a finished output kept) are printed as one line each:
`infotaxis-bench CMD: warning: ...`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

from . import __version__
from .errors import SolverError, UserInputError

# OS errors about a path the user named (a missing folder, no permission) are input errors
_PATH_ERRORS = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)

MAX_WARNING = 300  # characters of one warning line

COMMANDS = ("generate", "train", "evaluate", "calibrate", "run", "report", "demo", "scenario")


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
        # a command that fails to import fails the CLI loudly, never silently disappears
        module = importlib.import_module(f"infotaxis_bench.commands.{name}")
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
        from .commands.options import check_options
        from .plugins import load_entry_points

        check_options(args)  # nothing runs, nothing is written, if an option is bad
        load_entry_points()  # installed packages' plug-ins (docs/plugins.md), before any name
        with _one_line_warnings(args.command):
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
    except MemoryError:  # a size no cap foresaw: one line, not a traceback
        _error(
            args.command,
            "out of memory: the work asked for more memory than this machine has; choose "
            "smaller sizes (mesh size, draws, particles, batch) and run it again",
        )
        return 1
    except OSError as exc:  # a full disk, a read-only or vanished device while writing
        where = f" ({exc.filename})" if exc.filename else ""
        _error(
            args.command,
            f"{exc.strerror or exc}{where}; what was stored before is kept (finished trials, "
            "the last checkpoint): free space or choose another --out, then run the same "
            "command again to resume",
        )
        return 1
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM during a pool run (`Terminated`)
        code = getattr(exc, "exit_code", 130)
        what = "interrupted" if code == 130 else "terminated"
        print(f"infotaxis-bench {args.command}: {what}", file=sys.stderr)
        return code


class _one_line_warnings:
    """Every warning as one stderr line: `infotaxis-bench CMD: warning: ...` (the package's
    own as they are; another library's with its category and where it was raised), so a
    multi-line warning never breaks the one-line rule."""

    def __init__(self, command: str) -> None:
        self.command = command
        self._catch = warnings.catch_warnings()

    def __enter__(self):
        from .studies.storage import StorageWarning

        self._catch.__enter__()
        warnings.simplefilter("always", StorageWarning)  # each damaged part, every run

        def show(message, category, filename, lineno, file=None, line=None):
            text = " ".join(str(message).split())
            if not category.__module__.startswith("infotaxis_bench"):  # say whose it is
                where = f"{os.path.basename(str(filename))}:{lineno}"
                text = f"{category.__name__}: {text} ({where})"
            if len(text) > MAX_WARNING:
                text = text[: MAX_WARNING - 3] + "..."
            print(f"infotaxis-bench {self.command}: warning: {text}", file=sys.stderr)

        warnings.showwarning = show
        return self

    def __exit__(self, *exc):
        return self._catch.__exit__(*exc)


def _error(command: str, exc: BaseException | str) -> None:
    """One line on stderr: `infotaxis-bench CMD: error: reason`."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    print(f"infotaxis-bench {command}: error: {text}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
