"""The package layout: one subpackage per stage, the public API at the top."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import bipedsym

ROOT = Path(__file__).resolve().parents[1]


def test_public_api_is_importable_from_the_top():
    for name in bipedsym.__all__:
        assert getattr(bipedsym, name) is not None, name


def test_the_top_level_names_are_what_they_were_and_no_old_module_path_imports():
    """`bipedsym.simulate` is the function (no alias module of a version never released replaces it),
    and the module paths of that version are gone."""
    code = ("import importlib, bipedsym\n"
            "from bipedsym.sim.run import simulate\n"
            "assert bipedsym.simulate is simulate\n"
            "for old in ('bipedsym.dataset', 'bipedsym.controller', 'bipedsym.params', 'bipedsym.lm'):\n"
            "    try:\n"
            "        importlib.import_module(old)\n"
            "    except ModuleNotFoundError:\n"
            "        pass\n"
            "    else:\n"
            "        raise AssertionError(old)\n"
            "assert bipedsym.simulate is simulate\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)  # a fresh interpreter
    assert r.returncode == 0, r.stderr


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


def test_no_private_name_is_imported_across_modules():
    """Each module's private names (a leading underscore) are its own: another module that needs one
    needs a public interface. The package-private modules (bipedsym._io, ._settings, ._validate,
    ._generated) are imported whole or by their public names."""
    import ast

    borrowed = []
    for path in sorted((ROOT / "bipedsym").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("bipedsym"):
                borrowed += [f"{path.relative_to(ROOT)}: from {node.module} import {a.name}" for a in node.names
                             if a.name.startswith("_") and not a.name.startswith("__")
                             and a.name not in ("_io", "_settings", "_validate", "_generated")]
    assert not borrowed, borrowed
