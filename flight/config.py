"""TOML configuration: loading and validation in one place.

Every configuration file (vehicle, filter, scenario) is checked against a
schema written as nested dicts of :class:`Field`. Validation fails with a
:class:`ConfigError` that names the file and the dotted key, for unknown keys
(typos), missing required keys, wrong types, wrong lengths and out-of-range
values. Defaults are filled in, so code downstream reads plain dicts and never
guesses.

Example::

    SCHEMA = {"imu": {"rate_hz": Field(float, 100.0, check=positive, unit="Hz")}}
    cfg = load("vehicle.toml", SCHEMA)
    cfg["imu"]["rate_hz"]
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "Field", "REQUIRED", "load", "validate", "check_value", "positive",
           "non_negative", "one_of", "in_range", "merge"]


class ConfigError(ValueError):
    """A configuration file or mapping is invalid; the message names file and key."""

    def __init__(self, source: str, key: str, message: str):
        self.source = source
        self.key = key
        self.message = message
        super().__init__(f"{source}: key '{key}': {message}")


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()
"""Sentinel default: the key must be present."""


@dataclass(frozen=True)
class Field:
    """One configuration value.

    ``kind``: ``float``, ``int``, ``bool``, ``str``, or ``list`` (then
    ``item`` gives the element kind and ``length`` the required length, if any).
    ``check``: a callable returning an error string or None.
    ``unit``: documentation only (shown in error messages).
    :attr:`bounds` is the ``(lo, hi)`` of an :func:`in_range` check (None for other
    checks): the one range of a value, read by whoever else must bound it (a MAVLink
    parameter takes its limits from here).
    """

    kind: type
    default: Any = REQUIRED
    check: Callable[[Any], str | None] | None = None
    unit: str = ""
    item: type | None = None
    length: int | None = None
    doc: str = ""

    @property
    def bounds(self) -> tuple[float, float] | None:
        return getattr(self.check, "bounds", None)


# ---------------------------------------------------------------- checks


def positive(x) -> str | None:
    return None if x > 0 else "must be > 0"


def non_negative(x) -> str | None:
    if isinstance(x, list):
        return None if all(v >= 0 for v in x) else "all elements must be >= 0"
    return None if x >= 0 else "must be >= 0"


def in_range(lo: float, hi: float, *, open_lo: bool = False) -> Callable[[Any], str | None]:
    """``lo <= x <= hi`` (``lo < x`` with ``open_lo``), each element of a list; the check
    carries ``bounds = (lo, hi)`` (:attr:`Field.bounds`)."""
    def check(x):
        vals = x if isinstance(x, list) else [x]
        if open_lo:
            return None if all(lo < v <= hi for v in vals) else f"must be in ({lo}, {hi}]"
        return None if all(lo <= v <= hi for v in vals) else f"must be in [{lo}, {hi}]"

    check.bounds = (float(lo), float(hi))
    return check


def one_of(*choices: str) -> Callable[[Any], str | None]:
    def check(x):
        return None if x in choices else f"must be one of {list(choices)}"

    return check


# ---------------------------------------------------------------- core


def _coerce(value: Any, kind: type, source: str, key: str, unit: str) -> Any:
    u = f" ({unit})" if unit else ""
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"expected a number{u}, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # a TOML integer beyond the float range (~1.8e308)
            raise ConfigError(source, key, f"out of range: an integer of {value.bit_length()} "
                              f"bits does not fit a float{u}") from None
        if not math.isfinite(value):
            raise ConfigError(source, key, f"must be finite, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer{u}, got {value!r}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported field kind {kind!r}")  # schema bug, not user error


def _check_field(value: Any, f: Field, source: str, key: str) -> Any:
    if f.kind is list:
        if not isinstance(value, list):
            raise ConfigError(source, key, f"expected a list, got {value!r}")
        if f.length is not None and len(value) != f.length:
            raise ConfigError(source, key, f"expected {f.length} elements, got {len(value)}")
        item = f.item or float
        value = [_coerce(v, item, source, f"{key}[{i}]", f.unit) for i, v in enumerate(value)]
    else:
        value = _coerce(value, f.kind, source, key, f.unit)
    if f.check is not None:
        msg = f.check(value)
        if msg:
            u = f" {f.unit}" if f.unit else ""
            raise ConfigError(source, key, f"{msg}{u}, got {value!r}")
    return value


def check_value(value: Any, field: Field, source: str, key: str) -> Any:
    """One value checked and coerced as :func:`validate` checks it at ``key`` (a runtime
    change of a configured value, e.g. a MAVLink parameter, goes through this)."""
    return _check_field(value, field, source, key)


def validate(data: Mapping[str, Any], schema: Mapping[str, Any], source: str = "<config>",
             prefix: str = "") -> dict[str, Any]:
    """Validate ``data`` against ``schema``; return a new dict with defaults filled.

    A schema entry is a :class:`Field` or a nested mapping (a TOML table).
    Unknown keys are errors (they are almost always typos).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(source, prefix.rstrip(".") or "<root>", "expected a table")
    out: dict[str, Any] = {}
    for k in data:
        if k not in schema:
            known = ", ".join(sorted(schema))
            raise ConfigError(source, prefix + k, f"unknown key (known keys here: {known})")
    for k, spec in schema.items():
        key = prefix + k
        if isinstance(spec, Field):
            if k in data:
                out[k] = _check_field(data[k], spec, source, key)
            elif spec.default is REQUIRED:
                raise ConfigError(source, key, "missing required key")
            else:
                d = spec.default
                out[k] = list(d) if isinstance(d, list | tuple) else d
        else:
            sub = data.get(k, {})
            out[k] = validate(sub, spec, source, key + ".")
    return out


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two raw (unvalidated) tables: ``override`` wins."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def load(path: str | Path, schema: Mapping[str, Any], base: Mapping[str, Any] | None = None
         ) -> dict[str, Any]:
    """Read a TOML file and validate it; ``base`` (raw table) is merged underneath."""
    p = Path(path)
    source = str(p)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(source, "<file>", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:  # a directory, no permission, I/O, not UTF-8
        raise ConfigError(source, "<file>", f"cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<syntax>", f"not valid TOML: {exc}") from None
    except ValueError as exc:  # tomllib's int() refuses integers over 4300 digits
        raise ConfigError(source, "<syntax>", f"not readable TOML: {exc}") from None
    if base is not None:
        raw = merge(base, raw)
    return validate(raw, schema, source)
