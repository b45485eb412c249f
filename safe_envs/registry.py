"""Name registries: one table per kind of thing a user picks by name (filters, estimators, agents, studies).

Each entry is a lazy ``"module:attribute"`` target plus a one-line description, so listing names
imports nothing heavy, and ``safe-envs list`` prints exactly the names that resolve: the same
table answers both. Outside packages add their own entries with :meth:`Registry.register`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping

from safe_envs.errors import ConfigError, UnknownNameError


@dataclass(frozen=True)
class Entry:
    """One registered name: where its object lives, what it is, and kind-specific facts."""

    name: str
    target: str  # "module:attribute"
    description: str
    extra: Mapping[str, Any] = field(default_factory=dict)

    def load(self) -> Any:
        module, _, attr = self.target.partition(":")
        return getattr(importlib.import_module(module), attr)


class Registry:
    """An ordered name → :class:`Entry` table of one kind (``"filter"``, ``"estimator"``, …)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def register(self, name: str, target: str, description: str, *, replace: bool = False, **extra: Any) -> Entry:
        """Add ``name``; re-registering an existing name needs ``replace=True`` (no silent shadowing)."""
        if not isinstance(name, str) or not name or name != name.strip() or "+" in name:
            raise ConfigError(f"a {self.kind} name must be a non-empty string without spaces at its ends or '+', got {name!r}")
        if ":" not in target:
            raise ConfigError(f"{self.kind} {name!r}: target must be 'module:attribute', got {target!r}")
        if name in self._entries and not replace:
            raise ConfigError(f"{self.kind} {name!r} is already registered (pass replace=True to override it)")
        entry = Entry(name, target, description, dict(extra))
        self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> None:
        self.get(name)
        del self._entries[name]

    def get(self, name: Any) -> Entry:
        if not isinstance(name, str):
            raise UnknownNameError(f"a {self.kind} name must be a string, got {name!r}; available: {', '.join(self._entries)}")
        if name not in self._entries:
            raise UnknownNameError(f"unknown {self.kind} {name!r}; available: {', '.join(self._entries)}")
        return self._entries[name]

    def load(self, name: Any) -> Any:
        return self.get(name).load()

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def describe(self) -> dict[str, str]:
        return {name: entry.description for name, entry in self._entries.items()}

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._entries))

    def entries(self) -> tuple[Entry, ...]:
        return tuple(self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)
