"""Reading TOML tables with named errors: every complaint names the file and the dotted key.

A scene file is plain data: `Table` hands out its values one key at a time, each converted by
a *kind* (a function value -> value that raises `Invalid` with a message), and `finish()`
refuses any key nobody asked for, suggesting the closest valid one. The message format is

    scene.toml: bodies[0].material.E: must be > 0, got -1.0
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from softmj.errors import SceneError

Kind = Callable[[Any], Any]
_MISSING: Any = object()


class Invalid(Exception):
    """A value does not fit its kind; the message says how (the caller adds file and key)."""


def scene_error(source: str, key: str, message: str) -> SceneError:
    return SceneError(f"{source}: {key}: {message}" if key else f"{source}: {message}")


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# -- kinds ------------------------------------------------------------------------------------


def number(value: object) -> float:
    """A finite int or float (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise Invalid(f"must be a number, got {_show(value)}")
    if not math.isfinite(value):
        raise Invalid(f"must be finite, got {value!r}")
    return float(value)


def time_bound(value: object) -> float:
    """A number that may be +-inf (constraint windows)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        raise Invalid(f"must be a number (inf allowed), got {_show(value)}")
    return float(value)


def integer(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise Invalid(f"must be an integer, got {_show(value)}")
    return int(value)


def string(value: object) -> str:
    if not isinstance(value, str) or not value:
        raise Invalid(f"must be a non-empty string, got {_show(value)}")
    return value


def boolean(value: object) -> bool:
    if not isinstance(value, bool):
        raise Invalid(f"must be true or false, got {_show(value)}")
    return value


def one_of(*options: str) -> Kind:
    def check(value: object) -> str:
        if value not in options:
            raise Invalid(f"must be one of {list(options)}, got {_show(value)}")
        return str(value)

    return check


def bounded(
    kind: Kind, low: float | None = None, high: float | None = None, *, strict: bool = False
) -> Kind:
    """`kind` with low <= value <= high (low < value with strict)."""

    def check(value: object) -> Any:
        v = kind(value)
        if low is not None and (v <= low if strict else v < low):
            raise Invalid(f"must be {'>' if strict else '>='} {low:g}, got {v!r}")
        if high is not None and v > high:
            raise Invalid(f"must be <= {high:g}, got {v!r}")
        return v

    return check


positive = bounded(number, 0.0, strict=True)


def array(item: Kind, length: int | Sequence[int] | None = None, min_length: int = 0) -> Kind:
    """A list whose items fit `item`; `length` one allowed length or several."""
    lengths = (length,) if isinstance(length, int) else length

    def check(value: object) -> list:
        if not isinstance(value, list):
            raise Invalid(f"must be an array, got {_show(value)}")
        if lengths is not None and len(value) not in lengths:
            want = " or ".join(str(n) for n in lengths)
            raise Invalid(f"must have {want} entries, got {len(value)}")
        if len(value) < min_length:
            raise Invalid(f"must have at least {min_length} entries, got {len(value)}")
        out = []
        for index, entry in enumerate(value):
            try:
                out.append(item(entry))
            except Invalid as bad:
                raise Invalid(f"entry {index} {bad}") from None
        return out

    return check


def number_table(value: object) -> np.ndarray:
    """A number or a rectangular nest of number arrays, as a float array."""
    if isinstance(value, list):
        rows = [number_table(v) for v in value]
        if not rows:
            raise Invalid("must not be empty")
        if len({r.shape for r in rows}) != 1:
            raise Invalid("must be rectangular (every row the same length)")
        return np.stack(rows)
    return np.asarray(number(value))


# -- tables -----------------------------------------------------------------------------------


class Table:
    """One TOML table of a scene file, read key by key.

    Args:
        data: the parsed table.
        key: its dotted path in the file ("" for the top level), e.g. "bodies[0].mesh".
        source: the file name used in messages.
    """

    def __init__(self, data: object, key: str, source: str) -> None:
        if not isinstance(data, Mapping):
            raise scene_error(source, key, f"must be a table, got {_show(data)}")
        self.data, self.key, self.source = data, key, source
        self._read: set[str] = set()

    def path(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def error(self, name: str, message: str) -> SceneError:
        """An error about key `name` of this table ("" for the table itself)."""
        return scene_error(self.source, self.path(name) if name else self.key, message)

    def __contains__(self, name: str) -> bool:
        return name in self.data

    def get(self, name: str, kind: Kind, default: Any = _MISSING) -> Any:
        """The value of `name` converted by `kind`; `default` if absent (required without)."""
        self._read.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise self.error(name, "is required")
            return default
        try:
            return kind(self.data[name])
        except Invalid as bad:
            raise self.error(name, str(bad)) from None

    def table(self, name: str, required: bool = False) -> Table | None:
        """The sub-table `name`, or None when absent and not required."""
        self._read.add(name)
        if name not in self.data:
            if required:
                raise self.error(name, "is required")
            return None
        return Table(self.data[name], self.path(name), self.source)

    def tables(self, name: str, min_length: int = 0) -> list[Table]:
        """The array of tables `name` ([[name]] in TOML), each with key "name[i]"."""
        self._read.add(name)
        raw = self.data.get(name, [])
        if not isinstance(raw, list):
            raise self.error(name, f"must be an array of tables ([[{name}]]), got {_show(raw)}")
        if len(raw) < min_length:
            raise self.error(name, f"needs at least {min_length} entries, got {len(raw)}")
        return [Table(entry, f"{self.path(name)}[{i}]", self.source) for i, entry in enumerate(raw)]

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        """The value of `name` unconverted (for data handed on whole, e.g. scenario phases)."""
        return self.get(name, lambda value: value, default)

    def finish(self) -> None:
        """Refuse keys nobody read, naming the closest valid key."""
        for name in self.data:
            if name in self._read:
                continue
            close = difflib.get_close_matches(name, sorted(self._read), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            valid = ", ".join(sorted(self._read)) or "none"
            raise self.error(name, f"unknown key{hint}; valid keys here: {valid}")
