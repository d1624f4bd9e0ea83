"""Frozen config dataclasses: checked where they are defined, loaded from nested dicts (TOML, JSON).

Every config class calls :func:`check_fields` in its ``__post_init__``, which checks each value
against the field's annotation (a float is a finite number, an int an integer, a tuple a
sequence, not a string) and then the class checks its own ranges. :func:`from_dict` builds a
config from a dict, nested tables becoming nested configs, and names the full key path in every
error (``env.start.braking_share: must be in [0, 1], not 1.5``). :func:`load_config` reads a
recipe from a TOML file and lays a command's options over it.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

from racing.errors import RacingError

T = TypeVar("T")


class ConfigError(RacingError, ValueError):
    """A config value that cannot be used: ``key`` is its path, ``problem`` says why."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key = key
        self.problem = problem

    def under(self, prefix: str) -> "ConfigError":
        """The same error with ``prefix`` before the key (a source file, or the parent table)."""
        return ConfigError(f"{prefix}{self.key}", self.problem)


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _union_members(tp) -> tuple | None:
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        return typing.get_args(tp)
    return None


def _describe(tp) -> str:
    members = _union_members(tp)
    if members is not None:
        return " or ".join(_describe(m) for m in members)
    if tp is type(None):
        return "absent"
    if typing.get_origin(tp) is tuple:
        element = typing.get_args(tp)[0]
        return "a list of " + {int: "integers", float: "finite numbers", str: "strings"}.get(element, str(element))
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}.get(tp, str(tp))


def _matches(value, tp) -> bool:
    members = _union_members(tp)
    if members is not None:
        return any(_matches(value, m) for m in members)
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if tp is str:
        return isinstance(value, str)
    if typing.get_origin(tp) is tuple:
        element = typing.get_args(tp)[0]
        return isinstance(value, tuple) and all(_matches(v, element) for v in value)
    if isinstance(tp, type):
        return isinstance(value, tp)
    return True


def check_fields(instance) -> None:
    """Raise :class:`ConfigError` naming the first field whose value does not fit its annotation."""
    for name, tp in _hints(type(instance)).items():
        value = getattr(instance, name)
        if not _matches(value, tp):
            raise ConfigError(name, f"must be {_describe(tp)}, not {value!r}")


def require(condition: bool, key: str, problem: str) -> None:
    if not condition:
        raise ConfigError(key, problem)


def positive(instance, *names: str) -> None:
    for name in names:
        value = getattr(instance, name)
        require(value > 0, name, f"must be positive, not {value}")


def non_negative(instance, *names: str) -> None:
    for name in names:
        value = getattr(instance, name)
        require(value >= 0, name, f"must be at least 0, not {value}")


def share(instance, *names: str) -> None:
    """Each field is a share: in [0, 1]."""
    for name in names:
        value = getattr(instance, name)
        require(0.0 <= value <= 1.0, name, f"must be in [0, 1], not {value}")


def _convert(value, tp, key: str):
    """TOML/JSON values into the annotation's Python form: tables into configs, lists into tuples."""
    members = _union_members(tp)
    if members is not None:
        for member in members:
            if (isinstance(value, list) and typing.get_origin(member) is tuple
                    or isinstance(value, Mapping) and dataclasses.is_dataclass(member)
                    or member is float and not any(_matches(value, m) for m in members)):
                return _convert(value, member, key)
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"must be a table of {tp.__name__} keys, not {value!r}")
        return from_dict(tp, value, prefix=f"{key}.")
    if typing.get_origin(tp) is tuple and isinstance(value, list):
        element = typing.get_args(tp)[0]
        return tuple(_convert(v, element, key) for v in value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def from_dict(cls: type[T], values: Mapping, prefix: str = "") -> T:
    """``cls`` from a dict of its fields (nested tables for nested configs); errors name the key path."""
    if not isinstance(values, Mapping):
        raise ConfigError(prefix.rstrip(".") or "config", f"must be a table, not {type(values).__name__}")
    hints = _hints(cls)
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}", f"unknown key; known keys are {', '.join(known)}")
    kwargs = {name: _convert(value, hints[name], f"{prefix}{name}") for name, value in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise err.under(prefix) from None


def to_dict(instance) -> dict:
    """The nested dict :func:`from_dict` reads back (tuples become lists in JSON and TOML)."""
    return dataclasses.asdict(instance)


def read_toml(path: str | Path) -> dict:
    """The tables of a TOML file; a :class:`ConfigError` names a file that is missing or not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(str(path), "no such config file") from None
    except IsADirectoryError:
        raise ConfigError(str(path), "is a directory, not a config file") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(str(path), f"not valid TOML: {err}") from None


def with_overrides(values: Mapping, overrides: Mapping[str, Any]) -> dict:
    """``values`` (a nested dict) with ``overrides`` laid over it: a dotted key (``learned.rounds``)
    reaches into a nested table, and None leaves the value as it is (an option not given)."""
    merged = {key: dict(value) if isinstance(value, Mapping) else value for key, value in values.items()}
    for key, value in overrides.items():
        if value is None:
            continue
        *tables, name = key.split(".")
        table = merged
        for depth, part in enumerate(tables):
            inner = table.get(part)
            if not isinstance(inner, Mapping):
                raise ConfigError(".".join(tables[:depth + 1]), f"is not a table, so {key} cannot be set")
            table[part] = dict(inner)
            table = table[part]
        table[name] = value
    return merged


def load_config(cls: type[T], path: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
                table: str | None = None) -> T:
    """``cls`` from a TOML recipe, its keys at the top level or under ``[table]`` (its defaults
    without a file), with ``overrides`` laid over it (:func:`with_overrides`): a command's options
    over its recipe. An error in the file names the file and the key path; one in an override
    names the key path alone, which the command maps back to its option."""
    config = cls()
    if path is not None:
        values = read_toml(path)
        prefix = f"{path}: "
        if table is not None and table in values:
            values, prefix = values[table], f"{path}: {table}."
        try:
            config = from_dict(cls, values)
        except ConfigError as err:
            raise err.under(prefix) from None
    return from_dict(cls, with_overrides(to_dict(config), overrides)) if overrides else config
