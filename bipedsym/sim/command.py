"""`JointCommand`, the PD law a controller commands for a sample, and its packing into the (20,)
command vector the compiled code reads (`bipedsym.sim.vector_field.COMMAND`): validated when built,
packed once (its bytes, `JointCommand._packed`), and a controller's plain four moments packed the
same way (`write_command`, `command_vector`)."""

from __future__ import annotations

import math
import numbers
import struct
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from bipedsym.sim.vector_field import COMMAND, COMMAND_FIELDS, LIMIT_BOUND, N_COMMAND, N_JOINTS

_FIELDS = COMMAND_FIELDS
_PACK = struct.Struct(f"{N_COMMAND}d")  # the command layout, native float64
_PACK_MOMENTS = struct.Struct(f"{N_JOINTS}d")
_NO_PD = bytes(8 * COMMAND["feedforward"].start)  # moments alone: target, kp, kd all zero (0.0 is all zero bits)...
_NO_LIMIT = _PACK_MOMENTS.pack(*(LIMIT_BOUND,) * N_JOINTS)  # ...and no limit
_GAINS = slice(COMMAND["kp"].start, COMMAND["kd"].stop)  # kp and kd, adjacent in the command layout
# The byte of each packed kp, kd that holds its sign bit: all < 0x80 iff no gain has its sign bit set,
# one C-level test where min() over 8 floats costs more than the rest of the validation.
_SIGN_BYTE = 7 if sys.byteorder == "little" else 0
_GAIN_SIGNS = slice(8 * _GAINS.start + _SIGN_BYTE, 8 * _GAINS.stop, 8)


#: Entry types a command takes as they are; anything else goes through `_real_entries`.
_PLAIN = frozenset({float, int, np.float64, np.float32, np.int64, np.int32})


def _real_entries(values, what: str) -> None:
    """Refuse entries NumPy or struct would convert silently, as model inputs are refused
    (`bipedsym._settings.real_array`): bools (taken as 1.0/0.0), complex numbers (imaginary part
    dropped), strings and other non-numbers."""
    for v in values:
        if type(v) in _PLAIN:
            continue
        if isinstance(v, bool | np.bool_):
            raise ValueError(f"{what} must be numbers, real ones: got a bool entry ({v!r})")
        if isinstance(v, complex | np.complexfloating):
            raise ValueError(f"{what} must be numbers, real ones: got a complex entry ({v!r})")
        if not isinstance(v, numbers.Real):
            raise ValueError(f"{what} must be numbers, real ones: got {type(v).__name__} {v!r}")


def _four(value, name: str):
    """A field as 4 values (a list or tuple of 4 as it is); numbers are checked by the caller."""
    if isinstance(value, bool | np.bool_ | complex | np.complexfloating):
        _real_entries([value], f"JointCommand.{name}")
    if isinstance(value, list | tuple):
        if len(value) == 4:
            return value
    elif isinstance(value, float | int):
        return (value,) * 4
    elif isinstance(value, np.ndarray) and value.shape == (4,):
        return value.tolist()
    if isinstance(value, np.ndarray) and value.dtype.kind not in "iuf":
        _real_entries(value.ravel().tolist()[:1] or [value], f"JointCommand.{name}")
    try:
        a = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape not in ((), (4,)):
        raise ValueError(f"JointCommand.{name} must be a number or 4 numbers, got {value!r}")
    return np.broadcast_to(a, (4,)).tolist()


@dataclass(frozen=True, init=False)
class JointCommand:
    """PD law M = clip(feedforward + kp (target - q_joint) - kd q'_joint, -limit, limit), per joint.

    Each field is a scalar or a length-4 sequence in joint order beta_L, beta_R, gamma_L, gamma_R.
    Units: target rad, kp N m/rad, kd N m s/rad, feedforward and limit N m. Validated when built:
    target, kp, kd, feedforward finite, kp and kd >= 0, limit > 0 (inf allowed).
    """

    target: ArrayLike
    kp: ArrayLike
    kd: ArrayLike
    feedforward: ArrayLike = 0.0
    limit: ArrayLike = math.inf
    if TYPE_CHECKING:  # set in __init__ (the (20,) vector's bytes); no dataclass field at run time
        _packed: bytes = field(init=False, repr=False, compare=False)

    def __init__(self, target: ArrayLike, kp: ArrayLike, kd: ArrayLike, feedforward: ArrayLike = 0.0,
                 limit: ArrayLike = math.inf) -> None:
        # Built by a controller at every sample, where the dataclass __init__ (object.__setattr__ per
        # field), an array and NumPy reductions cost more than the whole of simulate's bookkeeping; so
        # lists of 4 and floats take a few C-level calls here, and `_explain` only runs on bad input.
        d = self.__dict__
        d["target"], d["kp"], d["kd"], d["feedforward"], d["limit"] = target, kp, kd, feedforward, limit
        parts = []
        for value in (target, kp, kd, feedforward):
            if type(value) is list and len(value) == 4:
                parts += value
            elif type(value) is float:
                parts += (value,) * 4
            else:
                parts += _four(value, _FIELDS[len(parts) // 4])
        if type(limit) is float and limit > 0:  # NaN fails the test
            limits: Sequence[float] = (limit if limit < LIMIT_BOUND else LIMIT_BOUND,) * 4
        else:
            limits = self._limits()
        if not _PLAIN.issuperset(map(type, parts)):  # ~1 us: bools would pack as 1.0 and 0.0
            _real_entries(parts, "JointCommand fields")
        try:
            packed = _PACK.pack(*parts, *limits)
            # A non-finite entry makes the sum non-finite; a sum that merely overflows, or a gain of
            # -0.0 (sign bit set, yet >= 0), goes on to _explain and passes there.
            ok = math.isfinite(sum(parts)) and packed[_GAIN_SIGNS].isascii()
        except (TypeError, struct.error):
            raise ValueError(f"JointCommand fields must be numbers, got {self!r}") from None
        if not ok:
            self._explain(parts)
        d["_packed"] = packed  # the (20,) vector's bytes: what the compiled path copies

    def _limits(self) -> list:
        """The 4 limits, checked > 0 and clipped to the finite bound compiled code needs."""
        limits = _four(self.limit, "limit")
        _real_entries(limits, "JointCommand.limit")
        try:
            ok = all(v > 0 for v in limits)  # written so that NaN fails too
        except TypeError:
            raise ValueError(f"JointCommand fields must be numbers, got {self!r}") from None
        if not ok:
            raise ValueError(f"JointCommand.limit == {self.limit!r}, must be > 0 (N m)")
        return [v if v < LIMIT_BOUND else LIMIT_BOUND for v in limits]

    def _explain(self, parts) -> None:
        """Raise naming the bad field of `parts` (the first 16 entries); return if there is none."""
        for name in _FIELDS[:4]:
            if not all(map(math.isfinite, parts[COMMAND[name]])):
                raise ValueError(f"JointCommand.{name} == {getattr(self, name)!r}, must be finite")
        if min(parts[_GAINS]) < 0:
            raise ValueError(f"JointCommand gains must be >= 0, got kp == {self.kp!r}, kd == {self.kd!r}")

    def as_vector(self) -> np.ndarray:
        """(20,) [target, kp, kd, feedforward, limit], read-only; an infinite limit reads 1e300."""
        v = self.__dict__.get("_vector")
        if v is None:
            v = np.frombuffer(self._packed, dtype=float)
            self.__dict__["_vector"] = v
        return v


def write_command(out, t: float, buf: memoryview, offset: int = 0) -> None:
    """Write a controller's return value into buf[offset : offset + 160] (bytes of the (20,) command
    layout), or raise saying what is wrong with it."""
    if isinstance(out, JointCommand):
        buf[offset : offset + _PACK.size] = out._packed
        return
    m = out.tolist() if type(out) is np.ndarray else out
    if (type(m) is list or type(m) is tuple) and len(m) == 4:
        # Shortcut for 4 plain numbers; anything it does not take goes through NumPy below, as before.
        try:
            # a non-finite entry makes the sum non-finite; bools, complex numbers: `command_vector` refuses them
            if math.isfinite(sum(m)) and _PLAIN.issuperset(map(type, m)):
                buf[offset : offset + _PACK.size] = _NO_PD + _PACK_MOMENTS.pack(*m) + _NO_LIMIT
                return
        except (TypeError, struct.error):
            pass
    buf[offset : offset + _PACK.size] = command_vector(out, t).tobytes()


def command_vector(out, t: float) -> np.ndarray:
    """Normalise a controller's return value to the (20,) command layout, or say what is wrong."""
    if isinstance(out, JointCommand):
        return out.as_vector()
    if out is None:
        raise ValueError(f"controller returned None at t = {t:.4f} s; expected 4 moments or a bipedsym.JointCommand "
                         f"(a missing return statement?)")
    entries = (out.ravel().tolist() if out.dtype.kind not in "iuf" else []) if isinstance(out, np.ndarray) else out
    if isinstance(entries, list | tuple):  # bools and complex numbers, also mixed with floats
        for v in entries:  # (NumPy would take them as 1.0/0.0, or drop the imaginary part)
            if isinstance(v, list | tuple | np.ndarray):  # nested: the shape check below says what is wrong
                continue
            if isinstance(v, bool | np.bool_ | complex | np.complexfloating):
                what = "bool" if isinstance(v, bool | np.bool_) else "complex"
                raise ValueError(f"controller returned {out!r} at t = {t:.4f} s: moments must be real numbers, got "
                                 f"{what} entries")
            if not isinstance(v, numbers.Real):
                raise ValueError(f"controller returned {out!r} at t = {t:.4f} s; expected 4 moments or a "
                                 f"bipedsym.JointCommand")
    elif isinstance(out, str | bytes):
        raise ValueError(f"controller returned {out!r} at t = {t:.4f} s; expected 4 moments or a "
                         f"bipedsym.JointCommand")
    try:
        M = np.asarray(out, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"controller returned {out!r} at t = {t:.4f} s; expected 4 moments or a bipedsym.JointCommand"
        ) from None
    if M.shape != (4,):
        raise ValueError(f"controller returned moments of shape {M.shape} at t = {t:.4f} s; expected (4,)")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"controller returned non-finite moments {M.tolist()} at t = {t:.4f} s")
    cmd = np.zeros(N_COMMAND)
    cmd[COMMAND["feedforward"]] = M
    cmd[COMMAND["limit"]] = LIMIT_BOUND
    return cmd
