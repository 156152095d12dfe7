"""One configuration system for every component: a frozen dataclass `Config` per class.

Posteriors, acquisitions and controllers subclass `Configurable`: they are built from a
`Config` instance or from keyword options, unknown keys are refused listing the known ones,
and the dataclass' `__post_init__` validates the values. `self.config` holds the result.
"""

from __future__ import annotations

import dataclasses
import re
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np

from .errors import UserInputError


# ---- what counts as a number (a boolean never does) -----------------------------------------
def is_number(v) -> bool:
    """A real number (int, float, numpy scalar), never a boolean (`True` is not 1 here)."""
    return isinstance(v, Real | np.number) and not isinstance(v, bool | np.bool_)


def is_integer(v) -> bool:
    """An integer (int or numpy integer), never a boolean."""
    return isinstance(v, Integral | np.integer) and not isinstance(v, bool | np.bool_)


def has_bool(value) -> bool:
    """Whether a value, or anything in it (nested lists, tuples, arrays), is a boolean: what
    `np.asarray(..., dtype=float)` would silently turn into 0 or 1."""
    if isinstance(value, bool | np.bool_):
        return True
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "b":
            return True
        return value.dtype.kind == "O" and any(has_bool(v) for v in value.ravel().tolist())
    if isinstance(value, list | tuple):
        return any(has_bool(v) for v in value)
    return False


def type_problem(value, annotation) -> str | None:
    """What `value` must do to fit the (string) annotation of a config field, or None if it
    fits. Checked: booleans where no `bool` is declared, null where no `None` is, numbers
    (`int`, `float`) and strings; other types are left to the dataclass' `__post_init__`."""
    kinds = set(re.findall(r"[A-Za-z_]+", str(annotation)))
    if "object" in kinds or "Any" in kinds:
        return None
    if value is None:
        return None if "None" in kinds else "not be null"
    if "bool" not in kinds and has_bool(value):
        return "not be a boolean"
    scalar = kinds - {"None"}
    if scalar == {"int"} and not is_integer(value):
        return "be an integer"
    if scalar in ({"float"}, {"int", "float"}) and not is_number(value):
        return "be a number"
    if scalar == {"str"} and not isinstance(value, str):
        return "be a string"
    return None


@dataclasses.dataclass(frozen=True)
class NoConfig:
    """A component without options."""


def build_config(config_cls: type, options: dict[str, Any], kind: str, name: str):
    """Build `config_cls(**options)`, turning unknown keys into a `UserInputError` that lists
    the known ones and values of the wrong type (a boolean for a number, a string for a
    number, ...: `type_problem`) into one naming the option; the dataclass' `__post_init__`
    validates the values."""
    known = [f.name for f in dataclasses.fields(config_cls)]
    bad = sorted(set(options) - set(known))
    if bad:
        raise UserInputError(
            f"unknown option(s) {', '.join(map(repr, bad))} for {kind} {name!r}; "
            f"known: {', '.join(known) if known else '(none)'}"
        )
    for f in dataclasses.fields(config_cls):
        if f.name in options:
            must = type_problem(options[f.name], f.type)
            if must is not None:
                null = " or null" if "None" in str(f.type) and must.startswith("be") else ""
                raise UserInputError(
                    f"{kind} {name!r}: option {f.name!r} must {must}{null}, got {options[f.name]!r}"
                )
    return config_cls(**options)


class Configurable:
    """Base of the configurable components: `Config` the options dataclass, `kind` the
    component kind named in errors ("posterior", "acquisition", "controller")."""

    name: ClassVar[str] = ""
    kind: ClassVar[str] = "component"
    Config: ClassVar[type] = NoConfig

    def __init__(self, config=None, **options) -> None:
        if config is not None and options:
            raise UserInputError("pass either a config object or keyword options, not both")
        if config is None:
            config = build_config(self.Config, options, self.kind, self.name)
        elif not isinstance(config, self.Config):
            raise UserInputError(
                f"{self.kind} {self.name!r} expects a {self.Config.__name__}, "
                f"got {type(config).__name__}"
            )
        self.config = config

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config})"
