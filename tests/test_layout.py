"""The package layout: one subpackage per stage, the public API at the top, and the 0.1 module
paths kept as deprecated aliases of the modules that replaced them."""

from __future__ import annotations

import importlib
import subprocess
import sys

import bipedsym
from bipedsym import _compat


def test_public_api_is_importable_from_the_top():
    for name in bipedsym.__all__:
        assert getattr(bipedsym, name) is not None, name


def test_old_module_paths_are_the_new_modules_with_a_deprecation_warning():
    code = ("import importlib, warnings\n"
            "import bipedsym\n"
            "from bipedsym._compat import MOVED\n"
            "for old, new in MOVED.items():\n"
            "    with warnings.catch_warnings(record=True) as w:\n"
            "        warnings.simplefilter('always')\n"
            "        module = importlib.import_module(old)\n"
            "    assert module is importlib.import_module(new), (old, module)\n"
            "    assert module.__spec__.name == new, module.__spec__.name\n"
            "    assert any(issubclass(x.category, DeprecationWarning) and new in str(x.message) for x in w), old\n"
            "from bipedsym.simulate import FallLimits\n"
            "from bipedsym.sim.run import FallLimits as same\n"
            "assert FallLimits is same\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)  # a fresh interpreter
    assert r.returncode == 0, r.stderr
    assert len(_compat.MOVED) == 18


def test_library_modules_do_not_import_sympy():
    """derive/ (SymPy, build time) -> generated/ -> bipedsym/ (run time): the flow goes one way."""
    mods = ["bipedsym.model", "bipedsym.sim", "bipedsym.control", "bipedsym.ocp", "bipedsym.learn.surrogate",
            "bipedsym.pipeline.dataset", "bipedsym.cli"]
    code = "import sys\n" + "".join(f"import {m}\n" for m in mods) + "assert 'sympy' not in sys.modules\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_every_subpackage_is_listed_for_the_wheel():
    import tomllib
    from pathlib import Path

    root = Path(bipedsym.__file__).parent
    listed = set(tomllib.loads((root.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"bipedsym." + p.parent.relative_to(root).as_posix().replace("/", ".") for p in root.glob("*/__init__.py")}
    assert found <= listed, found - listed
    for name in found:
        importlib.import_module(name)
