"""Input checks for the public entry points; inner compiled steps trust their inputs."""

from __future__ import annotations

import numpy as np


def finite_array(value, name: str, trailing: int | None = None) -> np.ndarray:
    """`value` as a float64 array, its last axis of length `trailing`, every entry finite.

    Raises ValueError naming the argument, the expected and the actual shape or the bad entries.
    """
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
