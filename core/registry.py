"""Named entries of one kind (controllers, segmenters, pose estimators, device sets).

Each entry is a factory, so every caller gets a fresh object. Commands take the registered
names and an unknown name is refused with the list of valid ones, as a ``LookupError`` (a
user error: one line, exit 2, ``estac.pipeline.cli``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

Entry = TypeVar("Entry")


class Registry(Generic[Entry]):
    """An ordered name -> entry map that refuses duplicates and lists names on a miss."""

    def __init__(self, kind: str) -> None:
        self.kind = kind  # what an entry is, for messages: "controller", "segmenter", ...
        self._entries: dict[str, Entry] = {}

    def register(self, name: str) -> Callable[[Entry], Entry]:
        """Decorator: ``@REGISTRY.register("name")`` above the factory."""

        def add(entry: Entry) -> Entry:
            if name in self._entries:
                raise ValueError(f"{self.kind} '{name}' is registered twice")
            self._entries[name] = entry
            return entry

        return add

    def __getitem__(self, name: str) -> Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise LookupError(
                f"unknown {self.kind} '{name}'; choose one of: {', '.join(self._entries)}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)
