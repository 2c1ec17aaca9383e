"""The model folders of the state models and the rollout model: weights (npz) and a manifest (JSON)
recording their SHA-256, written as a pair and checked when read."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from bipedsym import _io

#: A model folder's files: the manifest (JSON, with the weights' SHA-256) and the weights (npz).
MANIFEST = "state_model.json"
WEIGHTS = "networks.npz"
#: A saved network's normaliser fields, per side (x_, y_): what `NARXNetwork` fits besides theta.
SCALER_FIELDS = ("xmin_", "xmax_", "gain_", "offset_")


def write_folder(folder, arrays: Mapping[str, np.ndarray], manifest: Mapping) -> Path:
    """networks.npz and state_model.json into `folder`, the json recording the npz's SHA-256
    (`bipedsym._io.write_folder`: both to temporaries, then renamed, json last)."""
    _io.write_folder(folder, {WEIGHTS: _io.npz_bytes(**arrays)}, MANIFEST, manifest)
    return Path(folder)


def read_folder(folder, fmt: str, what: str) -> tuple[dict, bytes]:
    """The manifest and the weights' bytes of a model folder written by `write_folder`, checked:
    the manifest exists, is JSON of format `fmt`, and the weights are the ones it lists."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.exists():
        raise FileNotFoundError(f"no {what} at {str(folder)!r} (missing {MANIFEST}); run `make train`")
    try:
        meta = json.loads(path.read_bytes())
    except ValueError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); run `make train` again") from None
    found = meta.get("format") if isinstance(meta, dict) else None
    if isinstance(found, str) and found.split("/")[0] == fmt.split("/")[0] and found != fmt:
        raise ValueError(f"{path} is a {what} of format {found!r}, written by another version of bipedsym (this "
                         f"one reads {fmt!r}; /2 added the leg tips' inputs); retrain it with `make train`")
    if found != fmt:
        raise ValueError(f"{path} is not a saved {what} (format {found!r}, expected {fmt!r})")
    _, meta = _io.read_manifest(folder, MANIFEST, what=what)
    return meta, _io.read_listed(folder, MANIFEST, meta, WEIGHTS, what=what)


def checked_contents(folder, meta: Mapping, arrays: Mapping[str, np.ndarray], what: str) -> tuple[float, np.ndarray]:
    """(dt, robot) of a model folder's manifest, refused (ValueError naming the file) unless dt is a
    finite number > 0 s and robot finite numbers; and every weight array finite. A damaged or edited
    folder whose hashes were updated would otherwise load and predict NaN."""
    path, wpath = Path(folder) / MANIFEST, Path(folder) / WEIGHTS
    dt = meta.get("dt")
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"{path}: dt == {dt!r}, must be the sample period, a finite number > 0 s; retrain the {what} "
                         f"with `make train`")
    try:
        robot = np.asarray(meta.get("robot"), dtype=float)
    except (TypeError, ValueError):
        robot = np.array([np.nan])
    if robot.ndim != 1 or robot.size == 0 or not np.isfinite(robot).all():
        raise ValueError(f"{path}: robot == {meta.get('robot')!r}, must be a list of finite numbers; retrain the "
                         f"{what} with `make train`")
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.dtype.kind not in "iuf" or (a.dtype.kind == "f" and not np.isfinite(a).all()):
            raise ValueError(f"{wpath}: {name} holds non-finite or non-numeric entries; retrain the {what} with "
                             f"`make train`")
    return float(dt), robot


def manifest_params(folder, meta: Mapping, what: str) -> dict:
    """The hyper-parameters a model folder's manifest records (its ``params`` table), or ValueError."""
    params = meta.get("params")
    if not isinstance(params, dict):
        raise ValueError(f"{Path(folder) / MANIFEST} is damaged: params == {params!r}, expected a table; retrain the "
                         f"{what} with `make train`")
    return params
