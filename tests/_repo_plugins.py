"""The repository's plug-in files (the top-level `acquisitions/` folder, beside `src/`: not part
of the installed package), loaded by path as a study loads them
(`infotaxis_bench.plugins.load_plugin_file`).

They are registered only while a test module that asks for them runs: the registries are
process-global, and other tests list the registered names in their expected messages.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from infotaxis_bench.acquisitions import ACQUISITIONS
from infotaxis_bench.controllers import CONTROLLERS
from infotaxis_bench.models.base import SURROGATES
from infotaxis_bench.plugins import load_plugin_file
from infotaxis_bench.posteriors import POSTERIORS
from infotaxis_bench.registry import Registry
from infotaxis_bench.scenarios.base import SCENARIOS

REPO = Path(__file__).resolve().parents[1]
#: folders of plug-in files, each `*.py` in them one plug-in file
FOLDERS = (REPO / "acquisitions",)
REGISTRIES = (ACQUISITIONS, CONTROLLERS, POSTERIORS, SCENARIOS, SURROGATES)


def plugin_files() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in folder.glob("*.py"))


class RepoPlugins:
    """What the repository's plug-in files register, taken out of the registries again."""

    def __init__(self) -> None:
        saved = {r: (dict(r._items), dict(r._origins)) for r in REGISTRIES}
        try:
            for path in plugin_files():
                load_plugin_file(path)
            self.added: dict[Registry, dict] = {
                r: {n: (r._items[n], r._origins[n]) for n in r._items if n not in saved[r][0]}
                for r in REGISTRIES
            }
        finally:
            for r, (items, origins) in saved.items():
                r._items, r._origins = items, origins

    def names(self, registry: Registry) -> list[str]:
        """The registry's names while the plug-ins are registered."""
        return sorted(set(registry.names()) | set(self.added[registry]))

    @contextlib.contextmanager
    def registered(self) -> Iterator[None]:
        for r, entries in self.added.items():
            for name, (obj, origin) in entries.items():
                r._items[name], r._origins[name] = obj, origin
        try:
            yield
        finally:
            for r, entries in self.added.items():
                for name in entries:
                    r._items.pop(name, None)
                    r._origins.pop(name, None)
