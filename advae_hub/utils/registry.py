"""One versioned registry for datasets, episode datasets and zoo models.

Entries are keyed by ``(name, version)``; "latest" is the highest version by ``packaging.version`` ordering
(so ``v1.10`` > ``v1.9``), whatever the registration order. Unknown names get the closest registered ones.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterator
from typing import Generic, TypeVar

from packaging.version import InvalidVersion, Version

from ..errors import ConfigError, UnknownNameError

T = TypeVar("T")


def parse_version(version: str) -> Version:
    """``v1.10`` / ``1.10`` -> Version('1.10'); a clear error for anything else."""
    try:
        return Version(version[1:] if version[:1] in "vV" else version)
    except InvalidVersion:
        raise ConfigError(f"version {version!r} is not a version such as v1.0 or 1.2.3") from None


def split_name(name: str, version: str | None = None) -> tuple[str, str | None]:
    """``name@version`` -> (name, version); an explicit ``version`` argument wins."""
    if "@" in name:
        name, v = name.split("@", 1)
        return name, version or v
    return name, version


class VersionedRegistry(Generic[T]):
    """``kind`` names the entries in errors ("dataset", "zoo model", ...)."""

    def __init__(self, kind: str, hint: str = ""):
        self.kind, self.hint = kind, hint
        self._entries: dict[str, dict[str, T]] = {}

    def register(self, name: str, version: str, entry: T, overwrite: bool = False) -> T:
        parse_version(version)
        versions = self._entries.setdefault(name, {})
        if version in versions and not overwrite:
            raise ConfigError(
                f"{self.kind} {name}@{version} is already registered; pass overwrite=True or pick a new version"
            )
        versions[version] = entry
        return entry

    def names(self) -> list[str]:
        return sorted(self._entries)

    def versions(self, name: str) -> list[str]:
        """Oldest first."""
        return sorted(self._entries.get(name, {}), key=parse_version)

    def keys(self) -> list[str]:
        """``name@version`` for every entry, names sorted, versions oldest first."""
        return [f"{n}@{v}" for n in self.names() for v in self.versions(n)]

    def __contains__(self, name: str) -> bool:
        return split_name(name)[0] in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def get(self, name: str, version: str | None = None) -> T:
        name, version = split_name(name, version)
        if name not in self._entries:
            close = difflib.get_close_matches(name, self.names(), n=3, cutoff=0.6)
            maybe = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
            raise UnknownNameError(f"unknown {self.kind} {name!r}{maybe}; registered: {self.names()}{self.hint}")
        versions = self.versions(name)
        if version is None:
            version = versions[-1]
        if version not in self._entries[name]:
            raise UnknownNameError(f"{self.kind} {name} has no version {version!r}; available versions: {versions}")
        return self._entries[name][version]
