"""Plug-ins: components registered outside the package, available in every worker process.

A plug-in is a scenario, surrogate, posterior, acquisition or controller registered with the
registries' decorators (e.g. `@register_acquisition("spread_plus_mean")`) from

- a study file: `load_study` runs its text (`run_source`, module name `__study__`); the
  runner ships that text (not the path: it need not exist on a dask worker) to the workers,
  which run it once per process before they rebuild the study;
- an installed package, through an entry point of the group `infotaxis_bench.plugins`
  (`load_entry_points`, once per process: in the CLI, in `load_study`, in `run_study` and in
  every worker); the entry point names a module, imported, or a function, called with no
  arguments;
- any other importable module (imported again by name in the workers), or the `__main__`
  script (shipped as text, as for a study file).

`Plugins.needed(study)` collects what a study's names need; `Plugins.install()` makes a
worker ready. See docs/plugins.md.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import linecache
import os
import sys
import threading
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from .errors import UserInputError
from .registry import Registry, defining_from, text_digest

ENTRY_POINT_GROUP = "infotaxis_bench.plugins"
STUDY_MODULE = "__study__"  # the module name a study file runs under
_MAIN_MODULES = ("__main__", "__mp_main__")  # a script (a spawned worker names it __mp_main__)

_LOCK = threading.RLock()
_RUN: set[str] = set()  # digests of the sources run in this process
_ENTRY_POINTS_LOADED = False


@dataclass(frozen=True)
class PluginSource:
    """A study file's text and the path it was read from (only a label on another machine)."""

    path: str
    text: str

    @property
    def digest(self) -> str:
        return text_digest(self.text)

    @classmethod
    def read(cls, path: str | os.PathLike) -> PluginSource:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise UserInputError(f"cannot read plug-in file {path}: {exc}") from None
        return cls(str(path.resolve()), text)


def run_source(source: PluginSource) -> dict:
    """Run a study file's text as module `__study__`; return its namespace.

    What it registers is attributed to this text, so running the same text again (in this
    process or a worker that already ran it) registers nothing new and fails nothing.
    Exceptions of the file propagate unchanged.
    """
    module = types.ModuleType(STUDY_MODULE)
    module.__file__ = source.path
    if not os.path.exists(source.path):  # shipped text: tracebacks and `inspect` still show it
        lines = source.text.splitlines(keepends=True)
        linecache.cache[source.path] = (len(source.text), None, lines, source.path)
    code = compile(source.text, source.path, "exec")
    with _LOCK, defining_from(source.path, source.text):
        saved = sys.modules.get(STUDY_MODULE)
        sys.modules[STUDY_MODULE] = module  # dataclasses and typing look the module up
        try:
            exec(code, module.__dict__)
        finally:
            if saved is None:
                sys.modules.pop(STUDY_MODULE, None)
            else:
                sys.modules[STUDY_MODULE] = saved
        _RUN.add(source.digest)
    return dict(module.__dict__)


def load_plugin_file(path: str | os.PathLike) -> dict:
    """Run a plug-in file (e.g. one of the repository's `acquisitions/`) by path, from a study
    file or a script; return its namespace. What it registers is attributed to its text, so
    the runner ships that text to every worker as it does a study file's; running the same
    file again registers nothing new."""
    source = PluginSource.read(path)
    try:
        return run_source(source)
    except UserInputError as exc:
        raise UserInputError(f"{source.path}: {exc}") from None


def load_entry_points() -> None:
    """Import the plug-ins of installed packages (group `infotaxis_bench.plugins`), once."""
    global _ENTRY_POINTS_LOADED
    with _LOCK:
        if _ENTRY_POINTS_LOADED:
            return
        _ENTRY_POINTS_LOADED = True  # a plug-in that uses a registry does not re-enter
        try:
            eps = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
            for ep in sorted(eps, key=lambda ep: (ep.name, ep.value)):
                _load_entry_point(ep)
        except BaseException:
            _ENTRY_POINTS_LOADED = False  # the next call reports it again
            raise


def _load_entry_point(ep: importlib.metadata.EntryPoint) -> None:
    dist = getattr(getattr(ep, "dist", None), "name", None) or "?"
    try:
        obj = ep.load()
        if callable(obj) and not isinstance(obj, type):
            obj()  # a `register()` function
    except UserInputError as exc:
        raise UserInputError(f"plug-in {ep.name!r} ({ep.value}, package {dist}): {exc}") from None
    except Exception as exc:
        raise UserInputError(
            f"plug-in {ep.name!r} ({ep.value}) of package {dist}, entry point group "
            f"{ENTRY_POINT_GROUP!r}, failed to load: {type(exc).__name__}: {exc}; expected a "
            "module or a function without arguments that registers components (fix or "
            "uninstall that package)"
        ) from None


class StudyNames(Protocol):
    """What this module reads of a `studies.Study`: the names of its scenario and of its arms'
    components (the studies package imports this module, so it does not import them)."""

    scenario: str
    arms: list


def _registries(study: StudyNames) -> list[tuple[Registry, str]]:
    """(registry, name) for every component name `study` uses."""
    from .acquisitions.base import ACQUISITIONS
    from .controllers.base import CONTROLLERS
    from .models.base import SURROGATES
    from .posteriors.base import POSTERIORS
    from .scenarios.base import SCENARIOS

    out: list[tuple[Registry, str]] = [(SCENARIOS, study.scenario)]
    for arm in study.arms:
        out += [
            (SURROGATES, arm.surrogate),
            (POSTERIORS, arm.posterior),
            (ACQUISITIONS, arm.acquisition),
            (CONTROLLERS, arm.controller),
        ]
    return out


@dataclass(frozen=True)
class Plugins:
    """What a worker imports before it rebuilds a study: module names, then study files."""

    modules: tuple[str, ...] = ()
    sources: tuple[PluginSource, ...] = ()

    @classmethod
    def needed(cls, study: StudyNames) -> Plugins:
        """The modules and study-file texts that define the components `study` names.

        Components of the package itself need nothing (workers import it). A component
        defined in an interactive session cannot be shipped and is refused.
        """
        modules: dict[str, None] = {}
        sources: dict[str, PluginSource] = {}
        for registry, name in _registries(study):
            if name not in registry:  # found lazily by name, as a worker finds it too
                continue
            origin = registry.origin(name)
            if origin.text is not None:
                source = PluginSource(origin.file or STUDY_MODULE, origin.text)
                sources.setdefault(source.digest, source)
            elif origin.module in _MAIN_MODULES:
                if origin.file is None:
                    raise UserInputError(
                        f"{registry.kind} {name!r} ({origin.qualname}) is defined in an "
                        "interactive session, which worker processes cannot import; define it "
                        "in the study file or in a module, or use executor='serial'"
                    )
                source = PluginSource.read(origin.file)
                sources.setdefault(source.digest, source)
            elif origin.module.partition(".")[0] != "infotaxis_bench":
                modules.setdefault(origin.module)
        return cls(tuple(modules), tuple(sources.values()))

    def install(self) -> None:
        """Load entry points, import the modules, run the study files not yet run here."""
        load_entry_points()
        for name in self.modules:
            try:
                importlib.import_module(name)
            except ImportError as exc:
                raise UserInputError(
                    f"plug-in module {name!r} cannot be imported in this worker ({exc}); "
                    "install it where the workers run, or define the plug-in in the study file"
                ) from None
        with _LOCK:
            for source in self.sources:
                if source.digest not in _RUN:
                    try:
                        run_source(source)
                    except UserInputError as exc:
                        raise UserInputError(f"{source.path}: {exc}") from None
