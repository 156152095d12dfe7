"""CLI subcommands, one module each (`add_parser`, `run`)."""

from __future__ import annotations


def int_list(text: str, what: str, n: int | None = None) -> tuple[int, ...]:
    """`"5,10,20"` -> `(5, 10, 20)`; a clear `UserInputError` naming the option otherwise."""
    from ..errors import UserInputError

    try:
        vals = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise UserInputError(f"{what} must be a comma list of integers, got {text!r}") from None
    if n is not None and len(vals) != n:
        raise UserInputError(f"{what} needs {n} integers, got {text!r}")
    return vals
