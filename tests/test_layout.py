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


#: Attributes with a leading underscore that are public by their library's convention, not private.
PUBLIC_UNDERSCORED = {
    "_replace", "_asdict", "_fields", "_make",  # a namedtuple's API (the underscore keeps clear of its fields)
    "_fields_", "_as_parameter_",  # ctypes' protocol: a Structure's layout, an object's C argument
    "_getframe",  # sys._getframe: the caller's frame (documented, CPython)
    "_exit",  # os._exit: leave a forked child without running the parent's cleanup
}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _bound_names(tree) -> tuple[set[str], set[str]]:
    """(own, modules) of a module's syntax tree: the names it defines, assigns (attributes too, as
    ``other._fused = ...`` of its own class does) or binds as arguments, and the names its imports bind."""
    import ast

    own, modules = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            own.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store | ast.Del):
            own.add(node.attr)
        elif isinstance(node, ast.arg):
            own.add(node.arg)
        elif (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute)
              and node.value.attr == "__dict__" and isinstance(node.slice, ast.Constant)):
            own.add(node.slice.value)  # self.__dict__["_x"] = ..., a frozen class's own field
        elif isinstance(node, ast.Import):
            modules.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            modules.update(a.asname or a.name for a in node.names)  # `from package import module` binds one
    return own, modules


def _borrowed(value, name: str, own: set[str], modules: set[str]) -> bool:
    """Whether ``value.name`` reads a private attribute another module defines."""
    import ast

    if not _private(name) or name in PUBLIC_UNDERSCORED:
        return False
    if isinstance(value, ast.Name) and value.id in modules:
        return True  # another module's private name, even where this module has one of that name
    return not (isinstance(value, ast.Name) and value.id in ("self", "cls")) and name not in own


def test_no_private_attribute_is_used_across_modules():
    """A private attribute (a leading underscore) belongs to the module that defines it: outside its
    own methods (``self._x``, ``cls._x``) a module reads only the private attributes it defines itself
    (`_bound_names`), and no module's private names (``module._x``); ``getattr``/``hasattr``/``setattr``
    with a private name count too. Names public by convention (`PUBLIC_UNDERSCORED`) pass. The check goes by
    name, not by class: a module that binds `_x` itself may read another object's `_x` unflagged."""
    import ast

    used = []
    for path in sorted((ROOT / "bipedsym").rglob("*.py")):
        tree = ast.parse(path.read_text())
        own, modules = _bound_names(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and _borrowed(node.value, node.attr, own, modules):
                used.append(f"{path.relative_to(ROOT)}: {ast.unparse(node)}")
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                  and node.func.id in ("getattr", "hasattr", "setattr") and len(node.args) >= 2
                  and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str)
                  and _borrowed(node.args[0], node.args[1].value, own, modules)):
                used.append(f"{path.relative_to(ROOT)}: {ast.unparse(node)}")
    assert sorted(set(used)) == []
