"""Message payloads to per-topic arrays, one decoder per message encoding.

The contract's fixed-layout CDR messages are decoded in bulk by :mod:`ingest.cdr`; this module
holds what comes after and beside it: the preallocated per-topic buffers
(:class:`TopicAccumulator`), and message-by-message decoding for what the bulk decoder cannot
prove well-formed (:func:`decode_cdr_messages`, with ``mcap_ros2``'s general decoder) and for
JSON channels (:func:`decode_json_messages`). Both fill the contract fields of a topic
(``schemas.topics.TopicSpec.fields``, each a path such as ``pose.position.x`` or
``position[0]``) and return which messages were usable.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson

from ingest.types import TopicArrays
from schemas.topics import GESTURE, GRASP, TopicSpec

FieldPath = list[tuple[str, int | None]]
Decoded = tuple[dict[str, np.ndarray], np.ndarray, BaseException | None]


def field_dtype(spec: TopicSpec) -> Any:
    """The numpy dtype of a topic's values: bool, object (strings) or float64."""
    if spec is GRASP:
        return bool
    if spec is GESTURE:
        return object
    return np.float64


def json_loads(payload: memoryview) -> Any:
    """One JSON message: orjson (5x faster than json here), or the standard library for what
    orjson refuses but Python writers emit (``NaN``/``Infinity`` for missing numbers)."""
    try:
        return orjson.loads(payload)
    except orjson.JSONDecodeError:
        return json.loads(bytes(payload))


def path_parts(path: str) -> FieldPath:
    """``position[0]`` -> ``[("position", 0)]``; ``pose.position.x`` -> three plain names."""
    out: FieldPath = []
    for part in path.split("."):
        if part.endswith("]"):
            name, idx = part[:-1].split("[")
            out.append((name, int(idx)))
        else:
            out.append((part, None))
    return out


def extract(obj: Any, parts: FieldPath, from_dict: bool) -> Any:
    """The value at ``parts`` in a decoded message (a dict from JSON, an object from CDR)."""
    for name, idx in parts:
        obj = obj[name] if from_dict else getattr(obj, name)
        if idx is not None:
            obj = obj[idx]
    return obj


def empty_values(spec: TopicSpec, n: int) -> dict[str, np.ndarray]:
    """``n`` rows of a topic's fields, before decoding: zeros, False or ``""``."""
    dt = field_dtype(spec)
    return {f.suffix: np.zeros(n, dtype=dt) if dt is not object else np.full(n, "", object)
            for f in spec.fields}


def decode_cdr_messages(
    decode: Callable[[bytes], Any], spec: TopicSpec, data: bytes, starts: np.ndarray,
    lens: np.ndarray, skip: tuple[type[BaseException], ...],
) -> Decoded:
    """CDR payloads ``data[starts[i]:starts[i] + lens[i]]`` decoded one by one with
    ``decode`` (``mcap_ros2``'s decoder of the channel's schema). Returns the field values,
    the mask of usable messages and the first error of ``skip`` a message raised (that
    message is dropped)."""
    return _decode_each(spec, data, starts, lens, lambda p: decode(bytes(p)), False, skip)


def decode_json_messages(
    spec: TopicSpec, data: bytes, starts: np.ndarray, lens: np.ndarray,
    skip: tuple[type[BaseException], ...],
) -> Decoded:
    """JSON payloads decoded one by one; returns as :func:`decode_cdr_messages`."""
    return _decode_each(spec, data, starts, lens, json_loads, True, skip)


def _decode_each(
    spec: TopicSpec, data: bytes, starts: np.ndarray, lens: np.ndarray,
    parse: Callable[[memoryview], Any], from_dict: bool, skip: tuple[type[BaseException], ...],
) -> Decoded:
    ok = np.zeros(len(starts), dtype=bool)
    dt = field_dtype(spec)
    out = empty_values(spec, len(starts))
    getters = [(f.suffix, path_parts(f.path)) for f in spec.fields]
    first_error: BaseException | None = None
    mv = memoryview(data)
    for i, (s, ln) in enumerate(zip(starts.tolist(), lens.tolist(), strict=True)):
        try:
            msg = parse(mv[s:s + ln])
        except skip as e:
            first_error = first_error or e  # the first one, for the note
            continue
        ok[i] = _store_fields(out, i, msg, getters, from_dict, dt)
    return out, ok, first_error


def _store_fields(
    out: dict[str, np.ndarray], i: int, msg: Any, getters: list[tuple[str, FieldPath]],
    from_dict: bool, dt: Any,
) -> bool:
    """Row ``i`` of ``out`` from one decoded message; False when the message is not usable."""
    for suffix, parts in getters:
        try:
            v = extract(msg, parts, from_dict)
        except IndexError:  # an empty sequence (JointState without position)
            v = None
        except (KeyError, TypeError, AttributeError):  # the field does not exist
            return False
        if not _store_value(out[suffix], i, v, dt):
            return False
    return True


def _store_value(column: np.ndarray, i: int, v: Any, dt: Any) -> bool:
    if dt is np.float64:
        # a missing or null number is a non-finite sample: kept, the aligner drops it
        try:
            column[i] = np.nan if v is None else float(v)
        except (TypeError, ValueError, OverflowError):  # OverflowError: a JSON 400-digit int
            column[i] = np.nan
        return True
    if dt is bool:
        if not isinstance(v, bool | int):
            return False
        column[i] = bool(v)
        return True
    if not isinstance(v, str) or not _utf8(v):
        return False
    column[i] = v
    return True


class TopicAccumulator:
    """Per-topic arrays filled chunk by chunk into preallocated buffers.

    The capacity comes from the summary's statistics when the file has them (exact, no
    regrowth), else it doubles as needed. Few large buffers rather than one small array per
    chunk: freed small arrays stay in the heap and would double the process's peak RSS.
    """

    def __init__(self, topic: str, spec: TopicSpec, capacity: int = 0):
        self.topic = topic
        self.spec = spec
        self.n = 0
        cap = max(int(capacity), 0)
        self.t = np.empty(cap, np.int64)
        self.v = {f.suffix: np.empty(cap, field_dtype(spec)) for f in spec.fields}

    def _grow(self, need: int) -> None:
        cap = max(need, 2 * len(self.t), 1024)
        for name in ("t", *self.v):
            old = self.t if name == "t" else self.v[name]
            new = np.empty(cap, old.dtype)
            new[:self.n] = old[:self.n]
            if name == "t":
                self.t = new
            else:
                self.v[name] = new

    def add(self, t: np.ndarray, vals: dict[str, np.ndarray]) -> None:
        k = len(t)
        if k == 0:
            return
        if self.n + k > len(self.t):
            self._grow(self.n + k)
        self.t[self.n:self.n + k] = t
        for name, arr in self.v.items():
            arr[self.n:self.n + k] = vals[name]
        self.n += k

    def result(self) -> TopicArrays:
        """Trim to the samples read, field by field (one spare field at a time)."""
        n = self.n

        def trim(a: np.ndarray) -> np.ndarray:
            return a if len(a) == n else a[:n].copy()

        t = trim(self.t)
        self.t = t
        vals = {}
        for name in list(self.v):
            vals[name] = trim(self.v.pop(name))
        return TopicArrays(self.topic, t, vals)


def _utf8(text: str) -> bool:
    """Whether ``text`` can be stored (a JSON ``"\\ud800"`` decodes to a lone surrogate,
    which no UTF-8 string, so no Parquet column, can hold)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True
