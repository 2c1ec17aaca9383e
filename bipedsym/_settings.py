"""What every typed settings record shares: field names, construction from a mapping (a TOML table)
with unknown keys refused by name, plain-dict export, and declared, validated real-number fields.

A field declares its rule once, where it is defined: `quantity(0.5, "m", "thigh length", gt=0, le=10)`.
Construction then checks every such field (`Settings.__post_init__`) and the record's declared
orderings (`order`), and a bad value raises a ValueError that names the record, the field, the value
and what is allowed::

    Params.m0 == -1.0, must be > 0 and <= 10000 (kg, torso mass)

The same rule checks a plain argument too (`Interval(gt=0).check("duration", value, "s")`), so
function arguments and record fields read alike.

Real numbers are Python ints and floats and NumPy's real scalars. Refused, with a `NotARealNumber`
(a TypeError that is also a ValueError, so one `except ValueError` at a boundary reports every bad
value): bools (True is not a mass), complex numbers (never cut to their real part), strings, None,
arrays.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from bipedsym._validate import finite_array


class NotARealNumber(TypeError, ValueError):
    """A value of the wrong type where a real number belongs."""


def real(owner: str, name: str, value) -> float:
    """`value` as a finite float, or a NotARealNumber / ValueError naming `owner.name` and the value."""
    return Interval().check(f"{owner}.{name}", value)


def _g(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Interval:
    """The allowed values of a real number: bounds `gt` (>), `ge` (>=), `lt` (<), `le` (<=), each
    optional; NaN never, +-inf only with `infinite=True` (then an open end of the interval admits its
    infinity: `Interval(gt=0, infinite=True)` takes inf, meaning "no limit")."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    infinite: bool = False

    def __post_init__(self):
        if self.gt is not None and self.ge is not None or self.lt is not None and self.le is not None:
            raise ValueError(f"{self}: give at most one lower bound (gt or ge) and one upper bound (lt or le)")

    def describe(self) -> str:
        """The rule in words, e.g. '> 0 and <= 10'; '' when any real number will do."""
        bounds = ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le))
        words = " and ".join(f"{op} {_g(b)}" for op, b in bounds if b is not None)
        if self.infinite:  # the infinities the bounds leave in
            ends = [e for e, free in (("-inf", self.gt is None and self.ge is None),
                                      ("inf", self.lt is None and self.le is None)) if free]
            words = f"{words}, or {' or '.join(ends)}" if words else "a number or +-inf"
        return words

    def explain(self, unit: str = "", meaning: str = "") -> str:
        """The rule with its unit and meaning, e.g. '> 0 and <= 10000 (kg, torso mass)'."""
        note = ", ".join(s for s in (unit, meaning) if s)
        return " ".join(s for s in (self.describe(), f"({note})" if note else "") if s)

    def check(self, label: str, value, unit: str = "", meaning: str = "") -> float:
        """`value` as a float if it obeys the rule, else raise naming `label`, the value and the rule."""
        rule = self.explain(unit, meaning)
        rule = f" {rule}" if rule else ""
        if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
            raise NotARealNumber(f"{label} == {value!r}, must be a real number{rule}, not {type(value).__name__}")
        try:
            x = float(value)
        except OverflowError:  # an int too large for a float
            digits = len(str(abs(value)))
            raise ValueError(f"{label} == an integer of {digits} digits, too large for a float; must be a real "
                             f"number{rule}") from None
        if math.isnan(x) or (math.isinf(x) and not self.infinite):
            raise ValueError(f"{label} == {x}, must be a {'' if self.infinite else 'finite '}number{rule}")
        ok = ((self.gt is None or x > self.gt) and (self.ge is None or x >= self.ge)
              and (self.lt is None or x < self.lt) and (self.le is None or x <= self.le))
        if not ok:
            raise ValueError(f"{label} == {x}, must be{rule}")
        return x


class Settings:
    """Mixin for frozen dataclasses; `what` names the record's entries in error messages.

    Fields made with `quantity` are validated when the record is built (and stored as floats);
    `order` lists pairs (a, b, why) that must satisfy a <= b.
    """

    what: ClassVar[str] = "setting"
    order: ClassVar[tuple[tuple[str, str, str], ...]] = ()

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every declared field and ordering; raise naming the first bad one."""
        owner = type(self).__name__
        for f in dataclasses.fields(self):
            rule = f.metadata.get("rule")
            if rule is not None:
                value = getattr(self, f.name)
                object.__setattr__(self, f.name, rule.check(f"{owner}.{f.name}", value, f.metadata["unit"],
                                                            f.metadata["meaning"]))
        for a, b, why in self.order:
            va, vb = getattr(self, a), getattr(self, b)
            if va > vb:
                raise ValueError(f"{owner}.{a} == {va} exceeds {owner}.{b} == {vb}: {why}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Field names, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def rules(cls) -> dict[str, str]:
        """{field: its declared rule in words, with unit and meaning}, for help texts and docs."""
        return {f.name: f.metadata["rule"].explain(f.metadata["unit"], f.metadata["meaning"])
                for f in dataclasses.fields(cls) if "rule" in f.metadata}

    @classmethod
    def from_mapping(cls, values: Mapping):
        """Build from a mapping, rejecting unknown keys by name."""
        unknown = sorted(set(values) - set(cls.names()))
        if unknown:
            raise ValueError(f"unknown {cls.what}(s) {unknown}; allowed: {list(cls.names())}")
        return cls(**values)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


def quantity(default: float, unit: str, meaning: str = "", *, gt: float | None = None, ge: float | None = None,
             lt: float | None = None, le: float | None = None, infinite: bool = False):
    """A dataclass field carrying its unit, meaning and validation rule (an `Interval`) as metadata."""
    rule = Interval(gt=gt, ge=ge, lt=lt, le=le, infinite=infinite)
    return dataclasses.field(default=default, metadata={"unit": unit, "meaning": meaning, "rule": rule})


def real_array(value, name: str, trailing: int | None = None) -> np.ndarray:
    """`value` as a finite float64 array (see `_validate.finite_array`), refusing what NumPy would
    convert silently: complex entries (it would drop the imaginary part), bools, strings, objects."""
    try:
        dtype = np.asarray(value).dtype
    except (TypeError, ValueError):  # ragged and the like: finite_array says what is wrong
        dtype = np.dtype(float)
    if dtype.kind not in "iuf":
        what = {"c": "complex", "b": "bool", "U": "str", "S": "bytes", "O": "object"}.get(dtype.kind, str(dtype))
        raise ValueError(f"{name} must be an array of real numbers, got {what} entries (dtype {dtype})")
    return finite_array(value, name, trailing)
