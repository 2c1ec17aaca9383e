"""What every typed settings record shares: field names, construction from a mapping (a TOML table)
with unknown keys refused by name, plain-dict export, and validated real-number fields."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import ClassVar

import numpy as np


class Settings:
    """Mixin for frozen dataclasses; `what` names the record's entries in error messages."""

    what: ClassVar[str] = "setting"

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Field names, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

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


def quantity(default: float, unit: str, meaning: str, **rules):
    """A dataclass field carrying its unit, meaning and validation rules as metadata."""
    return dataclasses.field(default=default, metadata={"unit": unit, "meaning": meaning, **rules})


def real(owner: str, name: str, value) -> float:
    """`value` as a finite float, or a TypeError/ValueError naming `owner.name` and the value."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise TypeError(f"{owner}.{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{owner}.{name} == {value}, must be finite")
    return value
