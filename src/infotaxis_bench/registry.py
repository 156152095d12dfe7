"""A tiny name -> object registry filled by a decorator.

Each entry remembers where it was defined (`Origin`: module, qualified name, file, and the
source text when a study file is being run by `plugins.run_source`), so that the study runner
can ship plug-ins to worker processes. Registering the same definition again (the same
qualified name from a file with the same text: a study file imported a second time in one
process) keeps the first object and is otherwise a no-op; a different object under a taken
name is refused.

A name can also be promised by a module (`register_lazy`): it is listed at once, and the
module is imported, registering the object, only when the name is first looked up. The
learned surrogates and posteriors are promised so, and a run that never names them never
imports torch or pyro.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

from .errors import UserInputError, unknown_name

T = TypeVar("T")

_LOCAL = threading.local()  # `.sources`: the stack of (path, text) being run in this thread


@contextlib.contextmanager
def defining_from(path: str, text: str) -> Iterator[None]:
    """Attribute registrations made inside the block to the source `text` read from `path`."""
    stack = _LOCAL.__dict__.setdefault("sources", [])
    stack.append((path, text))
    try:
        yield
    finally:
        stack.pop()


def text_digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Origin:
    """Where a registered object was defined.

    `module`: its `__module__`; `qualname`: its qualified name; `file`: the defining file (a
    label only, when `text` is set: it need not exist); `text`: the source of the study file
    that registered it, when one did (see `plugins.run_source`).
    """

    module: str
    qualname: str
    file: str | None = None
    text: str | None = None

    @classmethod
    def of(cls, obj: object) -> Origin:
        module = str(getattr(obj, "__module__", None) or "?")
        qualname = str(getattr(obj, "__qualname__", None) or type(obj).__qualname__)
        stack = getattr(_LOCAL, "sources", None)
        if stack:
            path, text = stack[-1]
            return cls(module, qualname, path, text)
        mod = sys.modules.get(module)
        file = getattr(mod, "__file__", None)
        if file is None:
            code = getattr(obj, "__code__", None)
            file = getattr(code, "co_filename", None)
        return cls(module, qualname, file)

    def digest(self) -> str | None:
        """Digest of the defining source text (None when it cannot be read)."""
        if self.text is not None:
            return text_digest(self.text)
        if self.file is None:
            return None
        try:
            with open(self.file, encoding="utf-8") as fh:
                return text_digest(fh.read())
        except (OSError, UnicodeDecodeError):
            return None

    def same_definition(self, other: Origin) -> bool:
        """The same qualified name from the same source text (wherever the file lies)."""
        if self.qualname != other.qualname:
            return False
        digest = self.digest()
        return digest is not None and digest == other.digest()

    def describe(self) -> str:
        return f"{self.qualname} from {self.file or self.module}"


class Registry(Generic[T]):
    """Maps names to factories. `register(name)` is a decorator; `get(name)` fails listing names."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, T] = {}
        self._origins: dict[str, Origin] = {}
        self._lazy: dict[str, str] = {}  # name -> the module that registers it when imported

    def register_lazy(self, name: str, module: str) -> None:
        """List `name` now; import `module` (which registers it) on its first lookup."""
        if name in self._items or name in self._lazy:
            raise UserInputError(f"{self.kind} {name!r} is already registered")
        self._lazy[name] = module

    def _resolve(self, name: str, module: str) -> None:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise UserInputError(
                f"{self.kind} {name!r} needs module {module}, which failed to import "
                f"({exc}); install its dependencies (torch, pyro) or use another {self.kind}"
            ) from None
        if name not in self._items:
            raise UserInputError(
                f"{self.kind} {name!r}: importing {module} did not register it "
                "(a promise in the registry without its registration)"
            )

    def register(self, name: str) -> Callable[[T], T]:
        def deco(obj: T) -> T:
            origin = Origin.of(obj)
            if self._lazy.get(name) == origin.module:
                del self._lazy[name]  # the promised module registering it
            elif name in self._lazy:
                raise UserInputError(
                    f"{self.kind} {name!r} is already registered (promised by "
                    f"{self._lazy[name]}); {origin.describe()} is a different object under the "
                    "same name: give it another name"
                )
            if name in self._items:
                old, was = self._items[name], self._origins[name]
                if old is obj or was.same_definition(origin):
                    return obj  # the same plug-in imported again: keep the first
                raise UserInputError(
                    f"{self.kind} {name!r} is already registered ({was.describe()}); "
                    f"{origin.describe()} is a different object under the same name: give one "
                    "of them another name (an edited study file needs a fresh Python process)"
                )
            self._items[name] = obj
            self._origins[name] = origin
            return obj

        return deco

    def register_named(self, name: str) -> Callable[[T], T]:
        """Class decorator: register a class under `name` and set its `name` attribute."""

        def deco(cls: T) -> T:
            cls.name = name
            return self.register(name)(cls)

        return deco

    def unregister(self, name: str) -> None:
        """Remove `name` (fails listing the known names if it is not registered)."""
        if self._lazy.pop(name, None) is not None:
            return
        self.get(name)
        del self._items[name], self._origins[name]

    def get(self, name: str) -> T:
        if name not in self._items:
            module = self._lazy.get(name)
            if module is not None:
                self._resolve(name, module)
            elif name not in self._items:  # (another thread may have just resolved it)
                raise unknown_name(self.kind, name, self.names())
        return self._items[name]

    def origin(self, name: str) -> Origin:
        """Where the object registered under `name` was defined."""
        self.get(name)  # unknown: fails listing the known names
        return self._origins[name]

    def names(self) -> list[str]:
        """Every name, the promised ones included (listing imports nothing)."""
        return sorted({*self._items, *self._lazy})

    def __contains__(self, name: object) -> bool:
        return name in self._items or name in self._lazy
