"""Does a channel's ROS 2 message definition describe the wire layout the bulk decoder assumes?

The bulk CDR decoder (:mod:`ingest.cdr`) reads the contract's messages at fixed offsets, so a
schema named ``geometry_msgs/msg/PoseStamped`` whose text declares ``Point`` as (z, y, x)
would be read with x and z swapped and marked ``ok``. :func:`layout_differs` flattens both
definitions to their fields in wire order (name and type of every primitive field, nested
messages expanded; constants and comments do not reach the wire) and compares them. A
definition that does not parse says nothing about the layout: the type name is trusted as
before, and ``mcap_ros2``'s decoder, which would need the text, reports it where it is used.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from mcap_ros2._dynamic import _for_each_msgdef

from ingest.mcap_damage import SCHEMA_ERRORS

# rosidl's builtin types that are messages of their own on the wire
_BUILTIN_TIME = frozenset({"time", "duration"})
# A definition longer than this is checked but not cached (a Schema record may be megabytes).
_CACHED_TEXT_CHARS = 64 * 1024


class _Undefined(ValueError):
    """A definition that names a message type it never defines (or nests without end)."""


def _definitions(schema_name: str, text: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    # a type defined twice: the last definition is the one mcap_ros2 decodes with
    _for_each_msgdef(schema_name, text, lambda _name, short, msgdef: out.update({short: msgdef}))
    return out


def _short_name(schema_name: str) -> str:
    """``pkg/msg/Type`` as the parser keys it: ``pkg/Type``."""
    pkg, _, name = schema_name.partition("/")
    return f"{pkg}/{name.rpartition('/')[2]}"


def _flatten(short: str, defs: dict[str, Any], prefix: str, depth: int = 0
             ) -> list[tuple[str, str]]:
    if depth > 16 or short not in defs:
        raise _Undefined(f"message {short!r} undefined or nested too deep")
    fields: list[tuple[str, str]] = []
    for f in defs[short].fields:
        t = f.type
        name = prefix + f.name
        bound = "<=" if t.is_upper_bound else ""
        shape = f"[{bound}{t.array_size or ''}]" if t.is_array else ""
        if t.is_primitive_type() or t.type in _BUILTIN_TIME:
            fields.append((name, f"{t.type}{shape}"))
        elif t.is_array:  # a sequence of messages: its element layout, once
            fields += [(n, f"{typ}{shape}") for n, typ in
                       _flatten(f"{t.pkg_name}/{t.type}", defs, name + ".", depth + 1)]
        else:
            fields += _flatten(f"{t.pkg_name}/{t.type}", defs, name + ".", depth + 1)
    return fields


def wire_fields(schema_name: str, text: str) -> list[tuple[str, str]]:
    """Every primitive field of the message ``schema_name`` defined by ``text``, in wire
    order, as (dotted name, type). Raises one of ``SCHEMA_ERRORS`` when mcap_ros2's parser
    refuses the text, :class:`_Undefined` when it names a type it does not define."""
    return _flatten(_short_name(schema_name), _definitions(schema_name, text), "")


def layout_differs(schema_name: str, text: str, standard_text: str) -> str | None:
    """Why ``text`` does not lay out ``schema_name`` as ``standard_text`` does (the first
    field that differs), or None when it does, or when ``text`` does not parse."""
    if len(text) > _CACHED_TEXT_CHARS:
        return _layout_differs(schema_name, text, standard_text)
    return _cached_layout_differs(schema_name, text, standard_text)


def _layout_differs(schema_name: str, text: str, standard_text: str) -> str | None:
    try:
        defs = _definitions(schema_name, text)
    except SCHEMA_ERRORS:  # what mcap_ros2's parser raises for text it refuses
        return None
    try:
        got = _flatten(_short_name(schema_name), defs, "")
    except _Undefined:
        return None
    want = wire_fields(schema_name, standard_text)
    for i, (g, w) in enumerate(zip(got, want, strict=False)):
        if g != w:
            return f"field {i + 1} is {g[1]} {g[0]}, the standard layout has {w[1]} {w[0]}"
    if len(got) != len(want):
        return f"{len(got)} fields, the standard layout has {len(want)}"
    return None


# a fleet's recorders write a handful of distinct definitions
_cached_layout_differs = lru_cache(maxsize=256)(_layout_differs)
