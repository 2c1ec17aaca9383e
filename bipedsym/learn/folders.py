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
