"""Loading a study from a Python file (`load_study`), with the command line's overrides."""

from __future__ import annotations

from dataclasses import replace

from ..errors import UserInputError
from .arm import default_posterior
from .spec import Study


def load_study(
    path,
    trials: int | None = None,
    seed: int | None = None,
    surrogate: str | None = None,
    draws: tuple[int, int] | None = None,
    posterior: str | None = None,
    posterior_config: dict | None = None,
    arms: list[str] | None = None,
) -> Study:
    """The study defined by a Python file: a module-level `study = Study(...)` or a function
    `make_study(trials=None)`. `trials` / `seed` override the file's values; `surrogate` puts
    every arm on that surrogate with its default posterior (and its name into the study's,
    `NAME-SURROGATE`), e.g. the paper studies on the shipped CNWF instead of the reference;
    `draws = (S, T)` sets the posterior draws per update (`n_source`, `n_field`); `posterior`
    puts every arm on that posterior (with `posterior_config`, default none) and its name into
    the study's, e.g. the paper studies on `smc`. An unknown posterior fails listing the known
    ones before anything runs. `arms` keeps only the arms of those labels (in the file's
    order; its name becomes `NAME-LABEL+LABEL`): trial i of the subset has the same instance,
    starts and per-arm draws as in the whole study, since seeds are per trial and per label.
    Components the file registers (plug-ins) reach the workers of
    every executor: the runner ships the file's text (`plugins`, docs/plugins.md)."""
    from pathlib import Path

    from ..plugins import PluginSource, load_entry_points, run_source

    load_entry_points()  # installed plug-ins first: the file may use their names
    path = Path(path)
    if path.is_dir():
        raise UserInputError(f"study file {path} is a folder; give the study's .py file")
    if not path.is_file():
        raise UserInputError(f"study file {path} does not exist")
    if path.suffix != ".py":
        raise UserInputError(f"study file must be a Python file (.py), got {path}")
    source = PluginSource.read(path)
    try:
        namespace = run_source(source)  # as module `__study__`; workers get the same text
    except UserInputError as exc:
        raise UserInputError(f"{path}: {exc}") from None
    except SystemExit as exc:  # sys.exit() in the file: say so instead of exiting silently
        code = exc.code if exc.code is not None else 0
        raise UserInputError(
            f"study file {path} exited with code {code} while loading (sys.exit); a study "
            "file defines `study = Study(...)` or `make_study(trials=None)`"
        ) from None
    except Exception as exc:  # a broken study file is the user's to fix: say where, briefly
        raise UserInputError(f"{path} failed to load: {type(exc).__name__}: {exc}") from None
    has_make = "make_study" in namespace and callable(namespace["make_study"])
    if has_make and "study" in namespace:
        raise UserInputError(
            f"{path} defines both `study` and `make_study`; keep one of them (which one is "
            "run would otherwise be a guess)"
        )
    if has_make:
        try:
            study = namespace["make_study"](trials=trials)
        except UserInputError as exc:
            raise UserInputError(f"{path}: {exc}") from None
        except TypeError as exc:
            raise UserInputError(f"{path}: make_study(trials=...) failed: {exc}") from None
        except SystemExit as exc:
            code = exc.code if exc.code is not None else 0
            raise UserInputError(
                f"{path}: make_study(trials=...) exited with code {code} (sys.exit)"
            ) from None
        except Exception as exc:  # the file's own function: the user's to fix, said briefly
            raise UserInputError(
                f"{path}: make_study(trials=...) failed: {type(exc).__name__}: {exc}"
            ) from None
    elif "study" in namespace:
        study = namespace["study"]
    else:
        found = sorted(
            k for k, v in namespace.items() if isinstance(v, Study) and not k.startswith("__")
        )
        what = (
            f"; it defines Study object(s) named {', '.join(found)}: name the one to run `study`"
            if found
            else ""
        )
        raise UserInputError(
            f"{path} defines neither `study = Study(...)` nor `make_study(trials=None)`{what}"
        )
    if not isinstance(study, Study):
        raise UserInputError(f"{path}: `study` is a {type(study).__name__}, expected a Study")
    changes = {}
    if arms is not None:
        labels = [a.label for a in study.arms]
        unknown = [a for a in arms if a not in labels]
        if not arms:
            raise UserInputError(f"{path}: --arms names no arm; its arms are {', '.join(labels)}")
        if unknown:
            raise UserInputError(
                f"{path}: no arm labelled {', '.join(map(repr, unknown))}; its arms are "
                f"{', '.join(labels)}"
            )
        changes["arms"] = [a for a in study.arms if a.label in arms]
        changes["name"] = f"{study.name}-{'+'.join(a.label for a in changes['arms'])}"
    if trials is not None:
        changes["n_trials"] = trials
    if seed is not None:
        changes["seed"] = seed
    if surrogate is not None:
        changes["arms"] = [
            replace(a, surrogate=surrogate, posterior=default_posterior(surrogate))
            for a in changes.get("arms", study.arms)
        ]
        changes["name"] = f"{changes.get('name', study.name)}-{surrogate}"
    if posterior is not None:
        from ..posteriors import POSTERIORS

        POSTERIORS.get(posterior)  # unknown: fails listing the known ones
        cfg = dict(posterior_config or {})
        changes["arms"] = [
            replace(a, posterior=posterior, posterior_config=cfg)
            for a in changes.get("arms", study.arms)
        ]
        changes["name"] = f"{changes.get('name', study.name)}-{posterior}"
    elif posterior_config is not None:
        raise UserInputError("posterior options need a posterior (--posterior NAME)")
    if draws is not None:
        changes["n_source"], changes["n_field"] = (int(v) for v in draws)
    return replace(study, **changes) if changes else study
