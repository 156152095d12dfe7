"""A study's `Arm`: one compared variant (surrogate, posterior, acquisition, controller and
their configs), the posterior it gets when it names none (`DEFAULT_POSTERIOR`), the
combinations of fields (`Arm.product`), and a study's `arms` read as a list of `Arm`
(`_arms`). The `Study` that compares arms is `spec.py`'s.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, fields
from typing import Any

from ..errors import UserInputError
from ..posteriors.base import DEFAULT_POSTERIOR, default_posterior  # noqa: F401  (re-exported)


@dataclass(frozen=True)
class Arm:
    """One compared variant. `posterior=None` picks the surrogate's default posterior.

    The `*_config` dicts are keyword arguments of each component (`load_surrogate(name,
    scenario, **surrogate_config)`, `get_posterior(name, **posterior_config)`, ...).
    """

    label: str
    surrogate: str = "exact"
    posterior: str | None = None
    acquisition: str = "bald"
    controller: str = "global_waypoint"
    acquisition_config: dict = field(default_factory=dict)
    controller_config: dict = field(default_factory=dict)
    posterior_config: dict = field(default_factory=dict)
    surrogate_config: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.posterior is None:
            object.__setattr__(self, "posterior", default_posterior(self.surrogate))
        for name in (
            "acquisition_config",
            "controller_config",
            "posterior_config",
            "surrogate_config",
        ):
            value = getattr(self, name)
            if not isinstance(value, dict):
                raise UserInputError(f"arm {self.label!r}: {name} must be a dict, got {value!r}")
            object.__setattr__(self, name, dict(value))

    @classmethod
    def product(cls, label: str | None = None, **axes: Any) -> list[Arm]:
        """All combinations of the given fields; a list value is an axis, a scalar is fixed.

        `Arm.product(acquisition=["bald", "variance"], controller="global_waypoint")` gives two
        arms labelled "bald" and "variance". Labels join the varying values with "/" (or use
        `label`, a format string over the field names, e.g. "{acquisition}-{controller}").
        Config dicts are fixed values; pass a list of dicts to vary them.
        """
        known = {f.name for f in fields(cls)} - {"label"}
        bad = set(axes) - known
        if bad:
            raise UserInputError(
                f"unknown arm field(s) {', '.join(sorted(bad))}; known: {', '.join(sorted(known))}"
            )
        varying = [k for k, v in axes.items() if isinstance(v, list | tuple)]
        fixed = {k: v for k, v in axes.items() if k not in varying}
        arms = []
        for combo in itertools.product(*(axes[k] for k in varying)):
            kw = {**fixed, **dict(zip(varying, combo, strict=True))}
            if label is not None:
                try:
                    name = str(label).format(**{k: kw.get(k) for k in known})
                except (KeyError, IndexError, ValueError) as exc:
                    raise UserInputError(
                        f"label {label!r} is not a format string over the arm fields ({exc!r}); "
                        f"known fields: {', '.join(sorted(known))}"
                    ) from None
            elif varying:
                name = "/".join(str(v) for v in combo)
            else:
                name = str(kw.get("acquisition", "bald"))
            arms.append(cls(label=name, **kw))
        return arms


def _arm(i: int, a) -> Arm:
    if isinstance(a, Arm):
        return a
    if not isinstance(a, dict):
        raise UserInputError(f"arms[{i}] must be an Arm or a dict of Arm fields, got {a!r}")
    known = {f.name for f in fields(Arm)}
    bad = sorted(set(a) - known)
    if bad:
        raise UserInputError(
            f"arms[{i}]: unknown Arm field(s) {', '.join(map(str, bad))}; known: "
            f"{', '.join(sorted(known))}"
        )
    if "label" not in a:
        raise UserInputError(f"arms[{i}] needs a 'label'")
    return Arm(**a)


def _arms(arms) -> list[Arm]:
    """`Study.arms` as a list of `Arm`: one Arm (or dict) or a list of them."""
    if isinstance(arms, Arm | dict):
        arms = [arms]
    if not isinstance(arms, list | tuple):
        raise UserInputError(
            f"arms must be a list of Arm (or of dicts of Arm fields), got {arms!r}; e.g. "
            "arms=[Arm('bald')]"
        )
    return [_arm(i, a) for i, a in enumerate(arms)]
