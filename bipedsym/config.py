"""Settings from a TOML file (`--config`), validated: unknown sections and keys are refused by name.

A file holds one table per part of the pipeline, for example::

    [params]          # body parameters, see bipedsym.Params
    m0 = 25.0
    [contact]         # ground constants, see bipedsym.ContactParams
    k_y = 2e5
    [dataset]         # walk generation, see bipedsym.pipeline.dataset.DatasetSettings
    amplitude = 0.03
    [controller]      # walking-controller gains, see bipedsym.control.walking.WalkGains
    speed = 0.8

Each table is handed to the `from_mapping` of the type that owns it, so defaults, and the rule each
value must obey (declared once per field, listed by `Params.rules()`, `WalkGains.rules()`, ...),
live only there. A bad value is refused naming the file, the section, the key, the value and what
is allowed: ``robot.toml: [controller]: WalkGains.kp_torso == -5.0, must be > 0 and <= 100000
(N m/rad, stance hip stiffness on the torso pitch)``. TOML booleans, strings and arrays are not
numbers; integers are.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from bipedsym.model.params import Params
from bipedsym.sim.ground import ContactParams


def _dataset(table):
    from bipedsym.pipeline.dataset import DatasetSettings

    return DatasetSettings.from_mapping(table)


def _controller(table):
    from bipedsym.control.walking import WalkGains

    return WalkGains.from_mapping(table)


def _ocp(table):
    from bipedsym.ocp.gait import GaitSettings

    return GaitSettings.from_mapping(table)


#: section name -> constructor taking the table's mapping.
SECTIONS: dict[str, Callable[[Mapping[str, Any]], Any]] = {
    "params": Params.from_mapping,
    "contact": ContactParams.from_mapping,
    "dataset": _dataset,
    "controller": _controller,
    "ocp": _ocp,
}


def load(path: str | Path) -> dict[str, Any]:
    """Read and validate a config file; returns {section: validated object} for the sections present."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"config file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config file {str(path)!r} is not valid TOML: {exc}") from None
    unknown = sorted(set(raw) - set(SECTIONS))
    if unknown:
        raise ValueError(f"{path}: unknown section(s) {unknown}; allowed: {sorted(SECTIONS)}")
    out = {}
    for name, table in raw.items():
        if not isinstance(table, Mapping):
            raise ValueError(f"{path}: [{name}] must be a table, got {table!r}")
        try:
            out[name] = SECTIONS[name](table)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: [{name}]: {exc}") from None
    return out
