"""Declarative parameter checks of the estimators, in the spirit of scikit-learn's
``_parameter_constraints``: a class lists, per parameter, the values it accepts
(:class:`Interval`, :class:`Options`, ``None``), and :func:`check_params` checks them all with
one style of message, which names the parameter, what it must be and what it got.

Local rather than scikit-learn's own (private) validation: a number is read the way the fit
reads it (``float()``; ``int()`` for a count, so ``20.0`` is 20 components), and the messages
read ``rho must be in (0, 1], got 0``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from numbers import Integral
from typing import Any

#: How an :class:`Interval` reads a value: ``real`` with ``float()``, ``count`` with ``int()``,
#: ``integer`` only an integer as it is (nothing is converted).
KINDS = ("real", "count", "integer")
_BRACKETS = {"both": "[]", "left": "[)", "right": "(]", "neither": "()"}


@dataclass(frozen=True)
class Interval:
    """The numbers from ``low`` to ``high`` (``None``: no bound), with the ``closed`` sides
    (``"left"``, ``"right"``, ``"both"``, ``"neither"``) as in scikit-learn's ``Interval``; NaN
    is never inside. ``kind`` is one of :data:`KINDS`; ``note`` is said after the range."""

    kind: str
    low: float | None
    high: float | None
    closed: str = "left"
    note: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS or self.closed not in _BRACKETS:
            raise ValueError(f"bad Interval({self.kind!r}, closed={self.closed!r})")

    def _read(self, value: Any) -> float | int | None:
        """The value as a number, or None when it is not one of this kind."""
        if self.kind == "integer":
            return value if isinstance(value, Integral) else None
        try:
            return int(value) if self.kind == "count" else float(value)
        except (TypeError, ValueError, OverflowError):
            return None

    def readable(self, value: Any) -> bool:
        return self._read(value) is not None

    def accepts(self, value: Any) -> bool:
        v = self._read(value)
        if v is None:
            return False
        closed_low = self.closed in ("left", "both")
        closed_high = self.closed in ("right", "both")
        above = self.low is None or (v >= self.low if closed_low else v > self.low)
        below = self.high is None or (v <= self.high if closed_high else v < self.high)
        return bool(above and below)

    def describe(self, readable: bool = True) -> str:
        """``>= 1``, ``in (0, 1]``; ``an integer``/``a number`` first for an integer kind or
        a value that is not a number."""
        left, right = _BRACKETS[self.closed]
        if self.low is not None and self.high is not None:
            text = f"in {left}{self.low:g}, {self.high:g}{right}"
        elif self.low is not None:
            text = f"{'>=' if left == '[' else '>'} {self.low:g}"
        elif self.high is not None:
            text = f"{'<=' if right == ']' else '<'} {self.high:g}"
        else:
            text = "any number"
        if self.kind == "integer":
            text = f"an integer {text}"
        elif not readable:
            text = f"a number {text}"
        return f"{text} ({self.note})" if self.note else text


@dataclass(frozen=True)
class Options:
    """One of ``values`` (compared with ``==``)."""

    values: tuple[Any, ...]

    def readable(self, value: Any) -> bool:
        return True

    def accepts(self, value: Any) -> bool:
        return any(value == v for v in self.values)

    def describe(self, readable: bool = True) -> str:
        names = [repr(v) for v in self.values]
        return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


Constraint = Interval | Options | None


def check_params(params: Mapping[str, Any],
                 table: Mapping[str, Sequence[Constraint]]) -> None:
    """Raise ``ValueError`` for the first parameter of ``table`` (in its order) whose value in
    ``params`` none of its constraints accepts (``None`` in the list: the value ``None``)."""
    for name, constraints in table.items():
        value = params[name]
        if value is None and None in constraints:
            continue
        rules = [c for c in constraints if c is not None]
        if any(c.accepts(value) for c in rules):
            continue
        readable = any(c.readable(value) for c in rules)
        wanted = " or ".join(c.describe(readable) for c in rules)
        if None in constraints:
            wanted += " or None"
        raise ValueError(f"{name} must be {wanted}, got {value!r}")
