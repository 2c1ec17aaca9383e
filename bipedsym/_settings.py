"""What every typed settings record shares: field names, construction from a mapping (a TOML table)
with unknown keys refused by name, plain-dict export, and a declared, validated rule per field.

A field declares its rule once, where it is defined: `quantity(0.5, "m", "thigh length", gt=0, le=10)`
for a real number, `integer(3, "random initialisations per network", ge=1)`, `one_of("rk4",
("rk4", "euler"), "integration scheme")`, `flag(True, "the input-set study")`, `seed_list((1, 2, 3),
"unseen terrain seeds", ...)`, `number_list((1.0, 2.0), "cm", "final roughness", ge=0, lt=20)`,
`workers("processes")`; any of
them with ``auto="what it means"`` also takes None, written ``"auto"`` in a TOML file or on the
command line (TOML has no null). Construction then checks every field (`Settings.__post_init__`),
stores it in its one form (floats as float, integers as int, lists as tuples) and checks the
record's declared orderings (`order`); a bad value raises a ValueError that names the record, the
field, the value and what is allowed::

    Params.m0 == -1.0, must be > 0 and <= 10000 (kg, torso mass)
    TrainSettings.max_epochs == 0, must be an integer >= 1 (LM epochs at most per restart)

The same rule checks a plain argument or a command-line option too (`Interval(gt=0).check("duration",
value, "s")`, `rule.check("--duration", value)`), so every value reads alike wherever it enters. A
rule also writes its values back as TOML (`Rule.toml`), shows them as the command line takes them
(`Rule.show`), and parses the command line's text (`Rule.cli_type`, `Rule.choices`): the settings
file printed by ``bipedsym config --defaults`` and the defaults in ``--help`` come from here.

Real numbers are Python ints and floats and NumPy's real scalars; integers are Python and NumPy
integers. Refused, with a `WrongType` (a TypeError that is also a ValueError, so one
`except ValueError` at a boundary reports every bad value; `NotARealNumber` for real numbers):
bools (True is not a mass), complex numbers (never cut to their real part), floats where an
integer belongs (3.0 epochs is a slip, not a count), strings, None, arrays.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from bipedsym._validate import finite_array


class WrongType(TypeError, ValueError):
    """A value of the wrong type for its rule."""


class NotARealNumber(WrongType):
    """A value of the wrong type where a real number belongs."""


def real(owner: str, name: str, value) -> float:
    """`value` as a finite float, or a NotARealNumber / ValueError naming `owner.name` and the value."""
    return Interval().check(f"{owner}.{name}", value)


def _g(x: float) -> str:
    return f"{x:g}"


def _note(unit: str, meaning: str) -> str:
    note = ", ".join(s for s in (unit, meaning) if s)
    return f" ({note})" if note else ""


class Rule:
    """What a declared field allows. Subclasses give `describe` and `check`; `toml`, `show`,
    `cli_type` and `choices` say how values are written and read back."""

    #: argparse `type` for the command line's text (the rule itself validates the result)
    cli_type: ClassVar[Callable[[str], Any]] = str
    #: argparse `choices`, or None
    choices: ClassVar[tuple | None] = None

    def describe(self) -> str:
        """The rule in words, e.g. '> 0 and <= 10'; '' when any value of the type will do."""
        raise NotImplementedError

    def explain(self, unit: str = "", meaning: str = "") -> str:
        """The rule with its unit and meaning, e.g. '> 0 and <= 10000 (kg, torso mass)'."""
        return f"{self.describe()}{_note(unit, meaning)}".strip()

    def check(self, label: str, value, unit: str = "", meaning: str = ""):
        """`value` in its stored form if it obeys the rule, else raise naming `label`, the value and the rule."""
        raise NotImplementedError

    def toml(self, value) -> str:
        """`value` as a TOML value that `check` takes back."""
        return json.dumps(value)

    def show(self, value) -> str:
        """`value` as the command line takes it (the default in ``--help``)."""
        return str(value)

    def _rule(self, unit: str, meaning: str) -> str:
        return f" {self.explain(unit, meaning)}" if self.explain(unit, meaning) else ""


@dataclass(frozen=True)
class Interval(Rule):
    """The allowed values of a real number: bounds `gt` (>), `ge` (>=), `lt` (<), `le` (<=), each
    optional; NaN never, +-inf only with `infinite=True` (then an open end of the interval admits its
    infinity: `Interval(gt=0, infinite=True)` takes inf, meaning "no limit")."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    infinite: bool = False

    cli_type: ClassVar = float

    def __post_init__(self):
        if self.gt is not None and self.ge is not None or self.lt is not None and self.le is not None:
            raise ValueError(f"{self}: give at most one lower bound (gt or ge) and one upper bound (lt or le)")

    def describe(self) -> str:
        bounds = ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le))
        words = " and ".join(f"{op} {_g(b)}" for op, b in bounds if b is not None)
        if self.infinite:  # the infinities the bounds leave in
            ends = [e for e, free in (("-inf", self.gt is None and self.ge is None),
                                      ("inf", self.lt is None and self.le is None)) if free]
            words = f"{words}, or {' or '.join(ends)}" if words else "a number or +-inf"
        return words

    def contains(self, x: float) -> bool:
        """Whether the float `x` (not NaN) lies within the bounds."""
        return ((self.gt is None or x > self.gt) and (self.ge is None or x >= self.ge)
                and (self.lt is None or x < self.lt) and (self.le is None or x <= self.le))

    def check(self, label: str, value, unit: str = "", meaning: str = "") -> float:
        rule = self._rule(unit, meaning)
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
        if not self.contains(x):
            raise ValueError(f"{label} == {x}, must be{rule}")
        return x

    def toml(self, value) -> str:
        return repr(float(value))  # 60.0, 1e-06, inf, -inf: all TOML floats

    def show(self, value) -> str:
        return _g(value)


@dataclass(frozen=True)
class Integer(Rule):
    """An integer within optional bounds `ge` (>=) and `le` (<=)."""

    ge: int | None = None
    le: int | None = None

    cli_type: ClassVar = int

    def describe(self) -> str:
        bounds = " and ".join(f"{op} {b}" for op, b in ((">=", self.ge), ("<=", self.le)) if b is not None)
        return f"an integer {bounds}" if bounds else "an integer"

    def check(self, label: str, value, unit: str = "", meaning: str = "") -> int:
        rule = f"{self.describe()}{_note(unit, meaning)}"
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise WrongType(f"{label} == {value!r}, must be {rule}, not {type(value).__name__}")
        v = int(value)
        if (self.ge is not None and v < self.ge) or (self.le is not None and v > self.le):
            raise ValueError(f"{label} == {v}, must be {rule}")
        return v

    def toml(self, value) -> str:
        return str(int(value))


@dataclass(frozen=True)
class OneOf(Rule):
    """One of a few names (strings)."""

    options: tuple[str, ...]

    def __post_init__(self):
        object.__setattr__(self, "options", tuple(self.options))

    @property
    def choices(self) -> tuple[str, ...]:  # type: ignore[override]
        return self.options

    def describe(self) -> str:
        return f"one of {sorted(self.options)}"

    def check(self, label: str, value, unit: str = "", meaning: str = "") -> str:
        if not isinstance(value, str) or value not in self.options:
            raise (ValueError if isinstance(value, str) else WrongType)(
                f"{label} == {value!r}, must be {self.describe()}{_note(unit, meaning)}")
        return value


@dataclass(frozen=True)
class Flag(Rule):
    """True or false (a TOML boolean; ``--name`` / ``--no-name`` on the command line)."""

    def describe(self) -> str:
        return "true or false"

    def check(self, label: str, value, unit: str = "", meaning: str = "") -> bool:
        if not isinstance(value, bool | np.bool_):
            raise WrongType(f"{label} == {value!r}, must be true or false{_note(unit, meaning)}, "
                            f"not {type(value).__name__}")
        return bool(value)

    def toml(self, value) -> str:
        return "true" if value else "false"

    def show(self, value) -> str:
        return "true" if value else "false"


def compress_seeds(seeds: Sequence[int]) -> str:
    """(0, 1, 2, 3, 7) -> '0-3,7': seeds as the command line writes them ('' for none)."""
    parts, i = [], 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        parts.append(f"{seeds[i]}" if j == i else f"{seeds[i]},{seeds[j]}" if j == i + 1 else f"{seeds[i]}-{seeds[j]}")
        i = j + 1
    return ",".join(parts)


@dataclass(frozen=True)
class Seeds(Rule):
    """Terrain or initialisation seeds, integers >= 0, each once, in the order given: a string as the
    command line takes it ('0-49', '1,5,7', '' for none when `empty`) or a list of integers.
    `parse` turns the string into a list (raising ValueError naming '--seeds'); at most `most`."""

    parse: Callable[[str], list[int]]
    most: int
    empty: bool = True

    def describe(self) -> str:
        return ("seeds such as '0-49' or '1,5,7'" + (" ('' for none)" if self.empty else "")
                + ", or a list of integers >= 0")

    def check(self, label: str, value, unit: str = "", meaning: str = "") -> tuple[int, ...]:
        rule = f"{self.describe()}{_note(unit, meaning)}"
        if isinstance(value, str):
            if not value.strip():
                seeds = []
            else:
                try:
                    seeds = self.parse(value)
                except ValueError as exc:
                    raise ValueError(str(exc).replace("--seeds", label, 1)) from None
        elif isinstance(value, list | tuple):
            bad = [s for s in value if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0]
            if bad:
                raise ValueError(f"{label} == {list(value)!r}: {bad[0]!r} is not a seed; must be {rule}")
            if len(value) > self.most:
                raise ValueError(f"{label} holds {len(value)} seeds, more than {self.most}")
            seeds = list(dict.fromkeys(int(s) for s in value))
        else:
            raise WrongType(f"{label} == {value!r}, must be {rule}, not {type(value).__name__}")
        if not seeds and not self.empty:
            raise ValueError(f"{label} == {value!r} holds no seed; must be {rule}")
        return tuple(seeds)

    def toml(self, value) -> str:
        return json.dumps(compress_seeds(value))

    def show(self, value) -> str:
        return compress_seeds(value) or "''"


@dataclass(frozen=True)
class Numbers(Rule):
    """A non-empty list of real numbers, each within `each`: a TOML array, or a string '1,2,3' as
    the command line takes it."""

    each: Interval

    def describe(self) -> str:
        return f"a list of numbers, each {self.each.describe()}"

    def check(self, label: str, value, unit: str = "", meaning: str = "") -> tuple[float, ...]:
        if isinstance(value, str):
            out = []
            for part in value.split(","):
                try:
                    x = float(part)
                except ValueError:
                    raise ValueError(f"{label} {value!r}: {part.strip()!r} is not a number ({unit}); expected e.g. "
                                     "'1,2,3'") from None
                if math.isnan(x) or math.isinf(x) or not self.each.contains(x):
                    raise ValueError(f"{label} {value!r}: {x:g} {unit} is refused: must be "
                                     f"{self.each.explain(unit, meaning)}")
                out.append(x)
            return tuple(out)
        if not isinstance(value, list | tuple):
            raise WrongType(f"{label} == {value!r}, must be {self.explain(unit, meaning)}, not {type(value).__name__}")
        if not value:
            raise ValueError(f"{label} == [], must be {self.explain(unit, meaning)}: give at least one")
        return tuple(self.each.check(f"{label}[{i}]", v, unit, meaning) for i, v in enumerate(value))

    def toml(self, value) -> str:
        return "[" + ", ".join(repr(float(v)) for v in value) + "]"

    def show(self, value) -> str:
        return ",".join(_g(v) for v in value)


@dataclass(frozen=True)
class Auto(Rule):
    """`inner`'s values, or None: "auto", what `means` says (TOML has no null)."""

    inner: Rule
    means: str

    WORD: ClassVar[str] = "auto"

    @property
    def cli_type(self):  # type: ignore[override]
        inner = self.inner.cli_type

        def parse(text: str):
            return self.WORD if text == self.WORD else inner(text)

        parse.__name__ = getattr(inner, "__name__", "value")  # argparse's "invalid int value: 'x'"
        return parse

    def describe(self) -> str:
        return f'{self.inner.describe()}, or "{self.WORD}" ({self.means})'

    def check(self, label: str, value, unit: str = "", meaning: str = ""):
        if value is None or value == self.WORD:
            return None
        try:
            return self.inner.check(label, value, unit, meaning)
        except ValueError as exc:
            raise type(exc)(f'{exc}; or "{self.WORD}" ({self.means})') from None

    def toml(self, value) -> str:
        return json.dumps(self.WORD) if value is None else self.inner.toml(value)

    def show(self, value) -> str:
        return self.WORD if value is None else self.inner.show(value)


class Settings:
    """Mixin for frozen dataclasses; `what` names the record's entries in error messages.

    Every field is made with `quantity`, `integer`, `one_of`, `flag`, `seed_list`, `number_list`,
    `workers` or `setting`, and validated (and stored in its one form) when the record is built; `order` lists
    pairs (a, b, why) that must satisfy a <= b.
    """

    what: ClassVar[str] = "setting"
    order: ClassVar[tuple[tuple[str, str, str], ...]] = ()
    #: set by @dataclass on every subclass; declared so the type checker sees a dataclass
    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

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
    def declared(cls, name: str) -> tuple[Rule, str, str]:
        """(rule, unit, meaning) of the field `name`."""
        f = next((f for f in dataclasses.fields(cls) if f.name == name), None)
        if f is None or "rule" not in f.metadata:
            raise KeyError(f"{cls.__name__} has no declared field {name!r}")
        return f.metadata["rule"], f.metadata["unit"], f.metadata["meaning"]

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


def setting(default, rule: Rule, unit: str = "", meaning: str = ""):
    """A dataclass field carrying its unit, meaning and validation `rule` as metadata."""
    return dataclasses.field(default=default, metadata={"unit": unit, "meaning": meaning, "rule": rule})


def _auto(rule: Rule, auto: str | None) -> Rule:
    return rule if auto is None else Auto(rule, auto)


def quantity(default: float | None, unit: str, meaning: str = "", *, gt: float | None = None,
             ge: float | None = None, lt: float | None = None, le: float | None = None, infinite: bool = False,
             auto: str | None = None):
    """A real-number field: its unit, meaning and rule (an `Interval`; with `auto`, None too)."""
    rule = Interval(gt=gt, ge=ge, lt=lt, le=le, infinite=infinite)
    return setting(default, _auto(rule, auto), unit, meaning)


def integer(default: int | None, meaning: str, *, ge: int | None = None, le: int | None = None, unit: str = "",
            auto: str | None = None):
    """An integer field within [ge, le] (with `auto`, None too)."""
    return setting(default, _auto(Integer(ge=ge, le=le), auto), unit, meaning)


def one_of(default: str, options, meaning: str):
    """A field holding one of a few names."""
    return setting(default, OneOf(tuple(options)), "", meaning)


def flag(default: bool, meaning: str):
    """A true/false field."""
    return setting(default, Flag(), "", meaning)


def seed_list(default: tuple[int, ...], meaning: str, *, parse: Callable[[str], list[int]], most: int,
          empty: bool = True):
    """A field of seeds (a tuple of integers >= 0; see `Seeds`)."""
    return setting(tuple(default), Seeds(parse, most, empty), "", meaning)


def number_list(default: tuple[float, ...], unit: str, meaning: str, *, gt: float | None = None,
            ge: float | None = None, lt: float | None = None, le: float | None = None):
    """A field of real numbers (a non-empty tuple), each within the bounds."""
    return setting(tuple(float(v) for v in default), Numbers(Interval(gt=gt, ge=ge, lt=lt, le=le)), unit, meaning)


#: Most workers (processes or threads) a setting or option may ask for (a typo such as 1000 for 10 is refused,
#: not spawned).
MAX_WORKERS = 256


def workers(meaning: str = "worker processes"):
    """A number of workers, 1 to MAX_WORKERS, or None: "auto", one per CPU; `meaning` says what they are
    (processes for training, threads for a local sweep)."""
    return integer(None, meaning, ge=1, le=MAX_WORKERS, auto="one per CPU")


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
