"""The one check of a training run's settings, shared by `train`'s options, a recipe file's
`[train]` table and `TrainConfig` itself: every value typed as its field declares (a boolean
is not a number, `2.5` is not a step count, `"16"` is not a batch), every size and step count
capped, and `model_config` checked key by key against `SurrogateConfig`. A failure is one
`UserInputError` line naming where the value came from (`--recipe r.toml: lr must be a
number, got True`), raised before any data is generated or any folder is made.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from ..config import is_integer, type_problem
from ..errors import UserInputError

#: the largest values a user can type for the sizes and step counts of a run (the defaults are
#: 4096 samples, batch 16, 20,000 steps): beyond them a run needs the memory of a cluster or
#: months, so they are refused before anything is generated
CAPS: dict[str, int] = {
    "n_train": 1_000_000,
    "n_val": 100_000,
    "batch": 4096,
    "max_steps": 10_000_000,
    "eval_every": 10_000_000,
    "checkpoint_every": 10_000_000,
    "keep_every": 10_000_000,
    "warmup_steps": 10_000_000,
    "patience": 1_000_000,
    "workers": 256,
}
MAX_SENSORS = 100_000  # m_range's and val_m's sensor counts
MAX_VAL_M = 100  # how many validation sensor counts
#: SurrogateConfig's sizes (the shipped models use d_model 48..128, depths 1..4)
MODEL_CAPS: dict[str, int] = {
    "d_model": 4096,
    "heads": 256,
    "enc_depth": 64,
    "dec_depth": 64,
    "n_fourier": 65_536,
}


def _counts(where: str, name: str, value, n: int | None = None) -> None:
    """A list of sensor counts (`n` of them if given): integers in 1..MAX_SENSORS."""
    if not isinstance(value, list | tuple) or (n is not None and len(value) != n):
        what = f"{n} integers" if n else "a list of integers"
        raise UserInputError(f"{where}{name} must be {what}, got {value!r}")
    if not value or len(value) > MAX_VAL_M:
        raise UserInputError(f"{where}{name} must list 1..{MAX_VAL_M} counts, got {len(value)}")
    for v in value:
        if not is_integer(v) or not 1 <= v <= MAX_SENSORS:
            raise UserInputError(
                f"{where}{name} must hold integers in 1..{MAX_SENSORS:,}, got {value!r}"
            )


def check_model_config(value, where: str = "") -> dict:
    """`model_config`: an object of `SurrogateConfig` fields, each of its declared type and
    within `MODEL_CAPS`, that `SurrogateConfig` accepts; `where` prefixes the message
    ("--model-config: ", "--recipe r.toml: [train.model_config] ")."""
    from ..models.learned import SurrogateConfig

    if not isinstance(value, dict):
        raise UserInputError(f"{where}must be a table of model settings, got {value!r}")
    fields = {f.name: f for f in dataclasses.fields(SurrogateConfig)}
    bad = sorted(set(value) - set(fields))
    if bad:
        raise UserInputError(
            f"{where}unknown key(s) {', '.join(bad)}; known: {', '.join(sorted(fields))}"
        )
    for key, v in value.items():
        must = type_problem(v, fields[key].type)
        if must is None and fields[key].type in ("dict", "dict | None") and not isinstance(v, dict):
            must = "be an object (a table)"
        if must is not None:
            raise UserInputError(f"{where}{key} must {must}, got {v!r}")
        if key in MODEL_CAPS and is_integer(v) and v > MODEL_CAPS[key]:
            raise UserInputError(f"{where}{key} must be at most {MODEL_CAPS[key]:,}, got {v:,}")
    try:  # the values too, before any data is generated
        SurrogateConfig(**value)
    except UserInputError as exc:
        raise UserInputError(f"{where}{exc}") from None
    except (TypeError, ValueError) as exc:  # a value SurrogateConfig cannot even look at
        raise UserInputError(f"{where}{exc}") from None
    return value


def check_train_settings(
    settings: dict[str, Any], config_type: type, where: str = "", as_options: bool = False
) -> None:
    """Refuse (one `UserInputError` line, prefixed by `where`) an unknown setting, a value
    not of its field's type in the dataclass `config_type` (`TrainConfig`, passed in so that
    this module stays below the trainer), or a size or step count beyond `CAPS`; the ranges
    (`lr > 0`, `field_weight` in [0, 100], `source_loss` ot or l2, ...) are
    `TrainConfig.validate`'s. `as_options`: name the settings as command-line options
    (`--max-steps`)."""
    fields = {f.name: f for f in dataclasses.fields(config_type)}
    bad = sorted(set(settings) - set(fields))
    if bad:
        raise UserInputError(
            f"{where}unknown setting(s) {', '.join(map(repr, bad))}; known: "
            f"{', '.join(sorted(fields))}"
        )
    for name, value in settings.items():
        shown = "--" + name.replace("_", "-") if as_options else name
        if name == "model_config":
            check_model_config(value, f"{where}[train.model_config] " if where else f"{shown}: ")
        elif name in ("m_range", "val_m"):
            _counts(where, shown, value, 2 if name == "m_range" else None)
        elif name in ("out", "dataset", "init_from") and isinstance(value, os.PathLike):
            continue  # a Path from Python is as good as the str a recipe or the CLI gives
        else:
            must = type_problem(value, fields[name].type)
            if must is not None:
                null = (
                    " or null" if "None" in str(fields[name].type) and must.startswith("be") else ""
                )
                raise UserInputError(f"{where}{shown} must {must}{null}, got {value!r}")
            if name in CAPS and is_integer(value) and value > CAPS[name]:
                raise UserInputError(
                    f"{where}{shown} must be at most {CAPS[name]:,}, got {value:,} (beyond it "
                    "a run needs more memory or time than a machine gives)"
                )
