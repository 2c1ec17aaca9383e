"""The module paths of bipedsym 0.1 (``bipedsym.simulate``, ``bipedsym.dataset``, ...) as aliases of
their new homes in the stage subpackages, so code written against 0.1 keeps working.

Importing an old path gives the new module itself (the same object, so a monkeypatch through either
name patches both) and a DeprecationWarning naming the new path. The aliases go in bipedsym 0.3.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: old module path -> new module path
MOVED = {
    "bipedsym.params": "bipedsym.model.params",
    "bipedsym.backends": "bipedsym.model.backends",
    "bipedsym.ops": "bipedsym.model.ops",
    "bipedsym.ground": "bipedsym.sim.ground",
    "bipedsym.integrate": "bipedsym.sim.integrators",
    "bipedsym.dynamics": "bipedsym.sim.vector_field",
    "bipedsym.compiled": "bipedsym.sim.compiled",
    "bipedsym.simulate": "bipedsym.sim.run",
    "bipedsym.controller": "bipedsym.control.walking",
    "bipedsym.tracking": "bipedsym.control.tracking",
    "bipedsym.lm": "bipedsym.learn.lm",
    "bipedsym.mlp_kernel": "bipedsym.learn.mlp_kernel",
    "bipedsym.networks": "bipedsym.learn.networks",
    "bipedsym.metrics": "bipedsym.learn.metrics",
    "bipedsym.dataset": "bipedsym.pipeline.dataset",
    "bipedsym.train": "bipedsym.pipeline.train",
    "bipedsym.bench": "bipedsym.pipeline.bench",
    "bipedsym.plots": "bipedsym.pipeline.figures",
}


class _Aliases(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} is now {new}; the old path goes in bipedsym 0.3", DeprecationWarning,
                      stacklevel=2)
        module = importlib.import_module(new)
        self._spec = module.__spec__  # the import system sets the alias's spec on it next
        return module

    def exec_module(self, module):
        module.__spec__ = self._spec  # already executed: only its own spec is put back


def install() -> None:
    """Put the aliases on `sys.meta_path` (once)."""
    if not any(isinstance(f, _Aliases) for f in sys.meta_path):
        sys.meta_path.insert(0, _Aliases())  # before path-based finders: these names are only aliases
