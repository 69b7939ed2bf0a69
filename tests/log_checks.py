"""Checks of finished MCAP logs shared by several tests: log-time order in file order
(what a streaming reader sees) and schema validity of every message."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader


def file_order_messages(path: Path, truncated_ok: bool = False) -> list[tuple[Any, Any, Any]]:
    """(schema, channel, message) of every message in the order stored in the file;
    with ``truncated_ok``, up to where a killed writer's file ends."""
    out: list[tuple[Any, Any, Any]] = []
    with open(path, "rb") as f:
        try:
            for item in NonSeekingReader(f).iter_messages(log_time_order=False):
                out.append(item)
        except (McapError, EOFError, ValueError):
            if not truncated_ok:
                raise
    return out


def step_backs(path: Path, truncated_ok: bool = False) -> tuple[int, list[tuple[str, int]]]:
    """(messages, [(topic, ns)...] of each message whose log time is before its
    predecessor's in file order)."""
    msgs = file_order_messages(path, truncated_ok)
    back = []
    last = -1
    for _s, channel, m in msgs:
        if m.log_time < last:
            back.append((channel.topic, last - m.log_time))
        last = max(last, m.log_time)
    return len(msgs), back


def channel_validator(validators: dict[int, Any], schema: Any, channel: Any) -> Any:
    """The jsonschema validator of ``channel``'s schema (itself checked against its
    metaschema), made once per channel and kept in ``validators``."""
    v = validators.get(channel.id)
    if v is None:
        js = json.loads(schema.data)
        cls = jsonschema.validators.validator_for(js)
        cls.check_schema(js)
        v = validators[channel.id] = cls(js)
    return v


def assert_valid_against_schemas(path: Path) -> int:
    """Every message validates against its channel's jsonschema; the message count."""
    validators: dict[int, Any] = {}
    n = 0
    for schema, channel, m in file_order_messages(path):
        channel_validator(validators, schema, channel).validate(json.loads(m.data))
        n += 1
    return n
