"""One registry type, one instance per kind of plug-in (backbones, methods, suites).

A plug-in is a class plus a decorator; its hyperparameters live in a config dataclass beside it
(the class attribute ``Config``). Out-of-tree plug-ins are installed distributions declaring an
entry point in the group ``harness.plugins``; :func:`load_plugins` imports them at start-up.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, TypeVar

from harness.api.errors import HarnessError, UsageError

T = TypeVar("T")
PLUGIN_GROUP = "harness.plugins"


@dataclass(frozen=True)
class Entry:
    """A registered plug-in: its name, class, config dataclass and one-line description."""

    name: str
    cls: type
    config_cls: type | None
    description: str
    origin: str  # module that registered it


def _first_line(doc: str | None) -> str:
    for line in (doc or "").strip().splitlines():
        if line.strip():
            return line.strip()
    return ""


class Registry:
    """Name -> plug-in class for one kind of plug-in. Thread-safe; duplicate names are refused."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry] = {}
        self._lock = threading.Lock()

    def register(self, name: str, *, description: str | None = None) -> Callable[[type[T]], type[T]]:
        """Decorator: ``@BACKBONES.register("openvla")`` above a class with an optional ``Config``."""
        if not name or name.strip() != name or " " in name:
            raise ValueError(f"invalid {self.kind} name {name!r}")

        def decorator(cls: type[T]) -> type[T]:
            config_cls = getattr(cls, "Config", None)
            if config_cls is not None and not dataclasses.is_dataclass(config_cls):
                raise TypeError(f"{cls.__name__}.Config must be a dataclass")
            entry = Entry(name, cls, config_cls, description or _first_line(cls.__doc__), cls.__module__)
            with self._lock:
                old = self._entries.get(name)
                if old is not None and old.cls is not cls:
                    raise HarnessError(
                        f"{self.kind} {name!r} is registered twice: by {old.origin} and by {cls.__module__}"
                    )
                self._entries[name] = entry
            cls.registry_name = name  # type: ignore[attr-defined]
            return cls

        return decorator

    def get(self, name: str) -> Entry:
        """The entry for ``name``; an unknown name raises a one-line :class:`UsageError`."""
        with self._lock:
            entry = self._entries.get(name)
        if entry is None:
            raise UsageError(self.unknown_message(name))
        return entry

    def unknown_message(self, name: str) -> str:
        valid = self.names()
        close = difflib.get_close_matches(name, valid, n=1, cutoff=0.0) if valid else []
        hint = f"; did you mean {close[0]!r}?" if close else ""
        plural = self.kind[:-1] + "ies" if self.kind.endswith("y") else self.kind + "s"
        return f"unknown {self.kind} {name!r}; valid {plural}: {', '.join(valid) or '(none)'}{hint}"

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[Entry]:
        return iter([self._entries[n] for n in self.names()])

    def __len__(self) -> int:
        return len(self._entries)


BACKBONES = Registry("backbone")
METHODS = Registry("method")
SUITES = Registry("suite")
PEFT = Registry("peft strategy")
PRESETS = Registry(
    "preset"
)  # plug-in packages' tables (harness.api.preset.Preset); the built-in ones live in the engine
KINDS: dict[str, Registry] = {
    "backbones": BACKBONES,
    "methods": METHODS,
    "suites": SUITES,
    "peft": PEFT,
    "presets": PRESETS,
}

# Built-in plug-in modules. Importing them must stay cheap: suites import their simulator only
# when an environment is made, so `harness list` never loads MuJoCo or SAPIEN.
BUILTIN = ("adapters", "methods", "suites")  # entry points the harness's own distribution declares
_loaded = False


def load_plugins(extra: tuple[str, ...] = ()) -> None:
    """Import every entry point in the ``harness.plugins`` group: the harness's own (adapters,
    methods, suites, declared in its pyproject.toml) and any installed plug-in package's, then the
    ``extra`` modules."""
    global _loaded
    if not _loaded:
        eps = list(entry_points(group=PLUGIN_GROUP))
        missing = [name for name in BUILTIN if name not in {ep.name for ep in eps}]
        if missing:
            raise HarnessError(
                f"the harness's own plug-ins ({', '.join(missing)}) are not registered: install the harness "
                "(bash scripts/setup.sh, or pip install -e . in its checkout) so its entry points exist"
            )
        for ep in sorted(eps, key=lambda e: (e.name not in BUILTIN, e.name)):  # built-ins first
            try:
                ep.load()
            except Exception as exc:  # a broken plug-in must say which one, not crash later
                raise HarnessError(f"plug-in entry point {ep.name!r} ({ep.value}) failed to load: {exc}") from exc
        _loaded = True
    for module in extra:
        importlib.import_module(module)


def config_fields(entry: Entry) -> dict[str, Any]:
    """Default values of a plug-in's config dataclass (empty when it declares none)."""
    if entry.config_cls is None:
        return {}
    return dataclasses.asdict(entry.config_cls())
