"""Exceptions shared by the package.

`UserInputError` marks a mistake of the caller (bad name, bad value, bad file); the CLI turns
it into a one-line message and exit code 2. `SolverError` marks a numerical failure (a solve
that did not converge); it is never swallowed into a silent number.
"""

from __future__ import annotations


class UserInputError(ValueError):
    """The caller asked for something invalid; the message says what and what is expected."""


class SolverError(RuntimeError):
    """A numerical solve failed or did not converge to the requested tolerance."""


def unknown_name(kind: str, name: str, known: list[str] | tuple[str, ...]) -> UserInputError:
    """Error for an unknown registry name, listing the known ones."""
    return UserInputError(f"unknown {kind} {name!r}; known: {', '.join(sorted(known))}")
