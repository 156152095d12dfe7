"""One check of the numeric and JSON command-line options, shared by every command.

`check_options(args)` runs before a command does anything (nothing is computed or written when
it fails): each option is checked by the rule for its name in `RULES` (seeds are integers
>= 0, counts, sizes, rates and thread counts positive and finite, comma lists of positive
integers, JSON options objects with known keys, `--out` in a writable folder). A failure is a one-line `UserInputError`
naming the option, what it must be and what was given; the CLI turns it into exit code 2.
Commands read the parsed values with the same functions (`draws`, `json_object`, ...).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Callable, Iterable
from dataclasses import fields
from pathlib import Path

from ..errors import UserInputError

#: the `--scenario` help of every command
SCENARIO_HELP = (
    "a built-in scenario (circle, hallway) or a scenario file (.toml, .geo, .msh; "
    "docs/own-geometry.md); default circle"
)


def option_name(dest: str) -> str:
    """`"lambda_ot"` -> `"--lambda-ot"` (every option's flag is its dest with dashes)."""
    return "--" + dest.replace("_", "-")


# ---- rules ---------------------------------------------------------------------------------------
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def nonneg_int(opt: str, v) -> None:
    if not _is_int(v) or v < 0:
        raise UserInputError(f"{opt} must be an integer >= 0, got {v!r}")


def positive_int(opt: str, v) -> None:
    if not _is_int(v) or v < 1:
        raise UserInputError(f"{opt} must be a positive integer, got {v!r}")


def positive_float(opt: str, v) -> None:
    if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise UserInputError(f"{opt} must be a finite positive number, got {v!r}")


def nonneg_float(opt: str, v) -> None:
    if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
        raise UserInputError(f"{opt} must be a finite number >= 0, got {v!r}")


def unit_interval(opt: str, v) -> None:
    if not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
        raise UserInputError(f"{opt} must be a number in [0, 1], got {v!r}")


def positive_ints(opt: str, text: str, n: int | None = None) -> tuple[int, ...]:
    """`"5,10,20"` -> `(5, 10, 20)`: a comma list of positive integers (`n` of them if given)."""
    try:
        vals = tuple(int(v) for v in str(text).split(","))
    except ValueError:
        vals = ()
    if not vals or min(vals) < 1 or (n is not None and len(vals) != n):
        what = f"{n} positive integers" if n else "a comma list of positive integers"
        raise UserInputError(f"{opt} expects {what}, got {text!r}")
    if max(vals) > MAX_SENSORS or len(vals) > MAX_LIST:
        raise UserInputError(
            f"{opt} expects at most {MAX_LIST} counts of at most {MAX_SENSORS:,} each, got {text!r}"
        )
    return vals


def draws(opt: str, text: str) -> tuple[int, int]:
    """`"8,4"` -> `(8, 4)`: S source x T field draws, positive integers."""
    try:
        vals = tuple(int(v) for v in str(text).split(","))
    except ValueError:
        vals = ()
    if len(vals) != 2 or min(vals) < 1:
        raise UserInputError(f"{opt} expects S,T with positive integers, got {text!r}")
    from ..studies.spec import MAX_DRAW_PAIRS, MAX_DRAWS

    if max(vals) > MAX_DRAWS or vals[0] * vals[1] > MAX_DRAW_PAIRS:
        raise UserInputError(
            f"{opt} expects S,T of at most {MAX_DRAWS:,} each and {MAX_DRAW_PAIRS:,} in all "
            f"(S x T fields over the mesh per posterior evaluation), got {text!r}"
        )
    return vals


def labels(opt: str, text: str) -> list[str]:
    """`"bald,random"` -> `["bald", "random"]`: arm labels, each once, none empty and none with
    blanks around it (`" bald"` is not the label `bald`: refused, not trimmed)."""
    items = str(text).split(",")
    for item in items:
        if not item:
            raise UserInputError(f"{opt} has an empty label in {text!r}; expected LABEL,LABEL,...")
        if item != item.strip():
            raise UserInputError(
                f"{opt}: label {item!r} has blanks around it; write labels without spaces"
            )
    twice = sorted({item for item in items if items.count(item) > 1})
    if twice:
        raise UserInputError(f"{opt} names {', '.join(map(repr, twice))} twice in {text!r}")
    return items


def json_object(opt: str, text: str, known: Iterable[str] | None = None) -> dict:
    """A JSON object (with keys among `known`, if given)."""
    try:
        value = json.loads(text)
    except (json.JSONDecodeError, TypeError) as exc:
        raise UserInputError(f"{opt} is not valid JSON ({exc}): {text!r}") from None
    if not isinstance(value, dict):
        raise UserInputError(f'{opt} must be a JSON object ({{"key": value, ...}}), got {text!r}')
    if known is not None:
        known = sorted(known)
        bad = sorted(set(value) - set(known))
        if bad:
            raise UserInputError(
                f"{opt}: unknown key(s) {', '.join(bad)}; known: {', '.join(known)}"
            )
    return value


def labelled_json_objects(opt: str, items: list[str]) -> dict[str, dict]:
    """`["cal={...}", ...]` -> `{"cal": {...}}`: LABEL=JSON object, once per label."""
    out: dict[str, dict] = {}
    for item in items:
        label, sep, text = str(item).partition("=")
        if not sep or not label:
            raise UserInputError(f"{opt} expects LABEL={{JSON object}}, got {item!r}")
        if label in out:
            raise UserInputError(f"{opt} gives {label!r} twice")
        out[label] = json_object(f"{opt} {label}", text)
    return out


def _model_config_keys() -> list[str]:
    from ..models.learned import SurrogateConfig

    return [f.name for f in fields(SurrogateConfig)]


def model_config(opt: str, text: str) -> dict:
    """`train --model-config`: a JSON object of `SurrogateConfig` fields (`extra` an object),
    checked as a recipe's `[train.model_config]` is (`training.settings.check_model_config`)."""
    from ..training.settings import check_model_config

    return check_model_config(json_object(opt, text, _model_config_keys()), f"{opt}: ")


def _posterior_config(opt: str, value) -> None:
    if isinstance(value, list):  # evaluate: LABEL=JSON, repeatable
        labelled_json_objects(opt, value)
    else:  # run: one JSON object
        json_object(opt, value)


def writable_output(opt: str, path: str) -> None:
    """`--out`: the folder it goes in (or its nearest existing ancestor, created on writing)
    must be a folder this process can write, so a run is not refused after all its work."""
    parent = Path(path).parent
    for d in (parent, *parent.parents):
        if d.exists():
            if not d.is_dir():
                raise UserInputError(f"{opt} {path}: {d} is a file, not a folder")
            if not os.access(d, os.W_OK | os.X_OK):
                raise UserInputError(f"{opt} {path}: cannot write into {d} (permission denied)")
            return


def _brief(exc: BaseException, limit: int = 200) -> str:
    """The gist of a (torch) error in one short line: its first specific line, capped."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    lines = [line for line in lines if not line.startswith("Error(s) in loading")] or lines
    text = " ".join((lines[0] if lines else type(exc).__name__).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_checkpoint(opt: str, path: str, kind: str, scenario) -> None:
    """A user's checkpoint for model `kind` on `scenario`: loads, its weights fit its config,
    and every weight is finite; else a one-line `UserInputError` naming the option."""
    import torch

    from ..models.checkpoint import load_checkpoint

    if not Path(path).is_file():
        raise UserInputError(f"{opt}: checkpoint {path} does not exist")
    try:  # torch's own reason is a page of text about pickling: name its kind only
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # and its warnings about pickle protocols
            torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any failure to unpickle
        raise UserInputError(
            f"{opt}: {path} is not a readable checkpoint ({type(exc).__name__}); expected an "
            "undamaged .pt file written by `infotaxis-bench train`"
        ) from None
    try:
        model, _ = load_checkpoint(path, scenario, expect=kind)
    except UserInputError as exc:
        raise UserInputError(f"{opt}: {_brief(exc, 300)}") from None
    except (RuntimeError, TypeError, ValueError, KeyError) as exc:  # load_state_dict, config
        raise UserInputError(
            f"{opt}: the weights in {path} do not fit the model its config describes "
            f"({_brief(exc)}); pass a checkpoint written by `infotaxis-bench train`"
        ) from None
    bad = [
        name
        for name, t in model.state_dict().items()
        if torch.is_floating_point(t) and not bool(torch.isfinite(t).all())
    ]
    if bad:
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        raise UserInputError(
            f"{opt}: {path} holds NaN or infinite weights ({bad[0]}{more}); it cannot be used"
        )


Rule = Callable[[str, object], object]

MAX_SENSORS = 100_000  # a sensor count (--m)
MAX_LIST = 100  # how many of them
#: the largest value of each count option (a value beyond it is refused before any work: it
#: would need more memory or time than a machine gives); train's come from its settings' caps
MAX_COUNT: dict[str, int] = {
    "n": 1_000_000,
    "n_test": 100_000,
    "n_val": 100_000,
    "trials": 100_000,
    "iterations": 100_000,
    "workers": 1024,
    "threads": 1024,
    "heldout": 1_000_000,
}

# option dest -> rule; None values (an option not given) are not checked
RULES: dict[str, Rule] = {
    **dict.fromkeys(("seed", "data_seed", "trial", "iterations"), nonneg_int),
    **dict.fromkeys(
        (
            "n",
            "n_train",
            "n_test",
            "n_val",
            "trials",
            "robots",
            "workers",
            "threads",
            "batch",
            "max_steps",
            "eval_every",
            "patience",
            "heldout",
        ),
        positive_int,
    ),
    **dict.fromkeys(("h", "lr", "max_minutes", "ot_eps"), positive_float),
    **dict.fromkeys(("lambda_ot", "teacher", "velocity_weight"), nonneg_float),
    "source_coupling": unit_interval,
    "m": positive_ints,
    "draws": draws,
    "arms": labels,
    "model_config": model_config,
    "posterior_config": _posterior_config,
    "out": writable_output,
}


def scenario_option(args) -> None:
    """`--scenario PATH` (a `.toml`, `.geo` or `.msh` file): made absolute, so worker processes
    find it, and parsed and checked (no meshing yet), so a bad file fails before any work."""
    name = getattr(args, "scenario", None)
    from ..scenarios.user import is_scenario_file, read_spec, resolve_scenario_path

    if isinstance(name, str) and is_scenario_file(name):
        try:
            args.scenario = resolve_scenario_path(name)
            read_spec(args.scenario, getattr(args, "h", None))
        except UserInputError as exc:
            raise UserInputError(f"--scenario {name}: {exc}") from None


def check_options(args) -> None:
    """Check every option of the parsed `args` that has a rule (see `RULES`), and a scenario
    file given as `--scenario`."""
    from ..training.settings import CAPS

    caps = {**MAX_COUNT, **CAPS} if getattr(args, "command", None) == "train" else MAX_COUNT
    for dest, rule in RULES.items():
        value = getattr(args, dest, None)
        if value is not None:
            rule(option_name(dest), value)
            if dest in caps and _is_int(value) and value > caps[dest]:
                raise UserInputError(
                    f"{option_name(dest)} must be at most {caps[dest]:,}, got {value:,} "
                    "(beyond it the work needs more memory or time than a machine gives)"
                )
    scenario_option(args)
