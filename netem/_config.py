"""Validation helpers shared by the netem config dataclasses.

Every config dataclass validates itself in ``__post_init__`` and reports problems as a
:class:`ConfigError` naming the offending key. :func:`config_from_dict` turns one TOML
table into such a dataclass: it rejects unknown keys (listing the allowed ones),
checks each value's type from the dataclass annotations and prefixes error messages
with the table's name, so a user reads e.g. ``jitter.sigma_ms: must be >= 0, got -1.0``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A bad netem configuration value; ``key`` is its dotted name (``loss.p``)."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}" if key else problem)
        self.key = key
        self.problem = problem

    def under(self, prefix: str) -> ConfigError:
        """The same error with ``prefix.`` in front of its key (keeps the subclass)."""
        key = f"{prefix}.{self.key}" if self.key else prefix
        return type(self)(key, self.problem)


class TraceFileError(ConfigError, FileNotFoundError):
    """The delay trace file named by ``trace.path`` does not exist or cannot be read.

    It is both a :class:`ValueError` (a bad config value) and a
    :class:`FileNotFoundError`, so either ``except`` clause catches it.
    """


def fail(key: str, problem: str) -> typing.NoReturn:
    raise ConfigError(key, problem)


def check_number(key: str, value: Any) -> float:
    """A finite int/float (bools are rejected) as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(key, f"must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        fail(key, f"must be finite, got {value!r}")
    return out


def check_min(key: str, value: float, low: float = 0.0) -> float:
    if value < low:
        fail(key, f"must be >= {low:g}, got {value!r}")
    return value


def check_positive(key: str, value: float) -> float:
    if value <= 0.0:
        fail(key, f"must be > 0, got {value!r}")
    return value


def check_probability(key: str, value: float) -> float:
    if not 0.0 <= value <= 1.0:
        fail(key, f"must be a probability in [0, 1] (a fraction, not percent), got {value!r}")
    return value


def check_choice(key: str, value: Any, allowed: Iterable[str]) -> str:
    names = sorted(allowed)
    if not isinstance(value, str) or value not in names:
        fail(key, f"unknown value {value!r}; allowed values: {', '.join(names)}")
    return value


def check_table(key: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        fail(key, f"must be a table (dict), got {value!r}")
    return value


def join_key(where: str, key: str) -> str:
    """Dotted key name: ``join_key("loss", "p") == "loss.p"``, ``join_key("", "p") == "p"``."""
    return f"{where}.{key}" if where else str(key)


def check_keys(where: str, d: Mapping[str, Any], allowed: Iterable[str]) -> None:
    names = sorted(allowed)
    for key in d:
        if key not in names:
            fail(join_key(where, key), f"unknown key; allowed keys: {', '.join(names)}")


def _coerce(key: str, value: Any, hint: Any) -> Any:
    """Check ``value`` against a (simple) type annotation and normalise it."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(key, value, inner)
    if hint is float:
        return check_number(key, value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            fail(key, f"must be an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            fail(key, f"must be true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            fail(key, f"must be a string, got {value!r}")
        return value
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            fail(key, f"must be a list of numbers, got {value!r}")
        return tuple(check_number(f"{key}[{i}]", v) for i, v in enumerate(value))
    raise TypeError(f"unsupported annotation {hint!r} for {key}")  # programming error


def config_from_dict(cls: type[T], d: Any, where: str, ignore: Iterable[str] = ()) -> T:
    """Build dataclass ``cls`` from table ``d`` (named ``where`` in error messages).

    Keys in ``ignore`` (such as the ``kind``/``model`` selector) are skipped.
    """
    table = check_table(where, d)
    skip = set(ignore)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]  # type: ignore[arg-type]
    check_keys(where, {k: v for k, v in table.items() if k not in skip}, names)
    kwargs = {
        k: _coerce(join_key(where, k), v, hints[k]) for k, v in table.items() if k not in skip
    }
    try:
        return cls(**kwargs)
    except ConfigError as err:
        if not where:
            raise
        raise err.under(where) from None
