"""One configuration system for every component: a frozen dataclass `Config` per class.

Posteriors, acquisitions and controllers subclass `Configurable`: they are built from a
`Config` instance or from keyword options, unknown keys are refused listing the known ones,
and the dataclass' `__post_init__` validates the values. `self.config` holds the result.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from .errors import UserInputError


@dataclasses.dataclass(frozen=True)
class NoConfig:
    """A component without options."""


def build_config(config_cls: type, options: dict[str, Any], kind: str, name: str):
    """Build `config_cls(**options)`, turning unknown keys into a `UserInputError` that lists
    the known ones (the dataclass' `__post_init__` validates the values)."""
    known = [f.name for f in dataclasses.fields(config_cls)]
    bad = sorted(set(options) - set(known))
    if bad:
        raise UserInputError(
            f"unknown option(s) {', '.join(map(repr, bad))} for {kind} {name!r}; "
            f"known: {', '.join(known) if known else '(none)'}"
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
