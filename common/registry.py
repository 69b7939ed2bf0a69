"""Building swappable parts (operators, environments) from a scenario table by ``kind``."""

from __future__ import annotations

from dataclasses import fields
from typing import Any


def config_from_dict(cls: type, table: dict[str, Any], where: str) -> Any:
    """Build a config dataclass from a TOML table, rejecting unknown keys clearly."""
    names = {f.name for f in fields(cls)}
    unknown = set(table) - names
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(names)}")
    try:
        return cls(**table)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def build_from_table(registry: dict[str, type], table: dict[str, Any], section: str,
                     default_kind: str) -> Any:
    """Instantiate ``registry[table['kind']]`` with its config built from the table."""
    table = dict(table)
    kind = table.pop("kind", default_kind)
    if kind not in registry:
        raise ValueError(f"[{section}] kind {kind!r} unknown; choose one of {sorted(registry)}")
    cls = registry[kind]
    return cls(config_from_dict(cls.config_cls, table, f"[{section}] kind={kind}"))
