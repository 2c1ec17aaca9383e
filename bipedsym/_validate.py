"""Input checks for the public entry points; inner compiled steps trust their inputs."""

from __future__ import annotations

import numpy as np


def finite_array(value, name: str, trailing: int | None = None) -> np.ndarray:
    """`value` as a float64 array, its last axis of length `trailing`, every entry finite and real
    (complex, bool, string and object arrays are refused, not converted).

    Raises ValueError naming the argument, the expected and the actual shape or the bad entries.
    """
    try:
        kind = np.asarray(value).dtype.kind
    except (TypeError, ValueError):  # ragged and the like: the conversion below says what is wrong
        kind = "f"
    if kind not in "iuf":  # NumPy would drop an imaginary part, or take True for 1.0, silently
        what = {"c": "complex", "b": "bool", "U": "str", "S": "bytes", "O": "object"}.get(kind, kind)
        raise ValueError(f"{name} must be an array of real numbers, got {what} entries")
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of real numbers, got {value!r}") from exc
    if trailing is not None and (a.ndim == 0 or a.shape[-1] != trailing):
        raise ValueError(f"trailing dimension of {name} must be {trailing}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[:3].tolist()
        raise ValueError(f"{name} must be finite; non-finite entries at {bad} (e.g. {a[tuple(bad[0])]!r})")
    return a


def choice(value: str, name: str, allowed) -> str:
    if value not in allowed:
        raise ValueError(f"{name} == {value!r}, must be one of {sorted(allowed)}")
    return value
