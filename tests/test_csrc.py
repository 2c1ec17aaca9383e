"""The native layer's sources (bipedsym/csrc): C in C files, clean under -Wall -Wextra, one layout.

Each translation unit is compiled here on its own with the package's warnings as errors, in every
variant a build compiles it in (the portable build's per-instruction-set copies, the one-copy
builds), against the headers the builds generate from the Python layouts."""

from __future__ import annotations

import ast
import ctypes
import shutil
import subprocess
from pathlib import Path

import pytest

from bipedsym import cbuild
from bipedsym.control import compiled_walking
from bipedsym.learn import neural_sim
from bipedsym.sim import compiled

ROOT = Path(cbuild.__file__).resolve().parent

# (translation unit, flags): the flags each build compiles it with (the callers of bipedsym.cbuild; the
# architecture flags and the warnings are added below), -Werror on top. sample_inline.c only wraps
# CasADi's generated sample.c, which is not ours to keep clean.
_MLP = ("-O3", "-ffp-contract=off", "-fno-math-errno", "-fopenmp-simd", "-Wno-psabi")
_ROLLOUT = ("-O3", "-fno-math-errno", "-Wno-psabi")
UNITS = [
    ("sample_loop.c", ("-O3", "-ffp-contract=off", "-fno-semantic-interposition", "-fno-math-errno", "-fno-plt",
                       "-fopenmp")),
    ("walking.c", ("-O2", "-ffp-contract=off", "-fno-builtin")),
    *((f"mlp_{isa}.c", (*_MLP, "-DBIPEDSYM_PORTABLE")) for isa in ("base", "avx2", "avx512", "dispatch")),
    ("mlp_single.c", _MLP),
    ("mlp_single.c", (*_MLP, "-DBIPEDSYM_SCALAR_EXP")),
    *((f"rollout_{isa}.c", _ROLLOUT) for isa in ("base", "avx2", "avx512", "dispatch", "single")),
    ("neural_step.c", ("-O3", "-ffp-contract=off", "-fno-math-errno")),
]


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    folder = tmp_path_factory.mktemp("csrc")
    cbuild.write_c_sources(folder, {**compiled.headers(), **compiled_walking.headers(),
                                    "neural_state.h": neural_sim.state_header()})
    return folder


@pytest.mark.skipif(shutil.which(cbuild.compiler()) is None, reason="no C compiler")
@pytest.mark.parametrize(("unit", "flags"), UNITS, ids=[f"{u}{'-scalar' if 'SCALAR' in str(f) else ''}"
                                                        for u, f in UNITS])
def test_each_c_source_compiles_clean_with_warnings_as_errors(sources, unit, flags):
    cmd = [cbuild.compiler(), "-c", *cbuild.arch_flags(), *flags, *cbuild.WARNINGS, "-Werror", "-fPIC", unit,
           "-o", "unit.o"]
    r = subprocess.run(cmd, cwd=sources, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_every_source_is_compiled_by_some_build():
    """No orphan C file: each .c is a unit above (or the wrapper of CasADi's sample.c), each .h included."""
    units = {u for u, _ in UNITS} | {"sample_inline.c"}
    files = {p.name for p in cbuild.SOURCE_DIR.iterdir()}
    assert {f for f in files if f.endswith(".c")} == units
    text = "".join((cbuild.SOURCE_DIR / f).read_text() for f in files)
    for header in (f for f in files if f.endswith(".h")):
        assert f'#include "{header}"' in text, header
    assert files <= {f for f in files if f.endswith((".c", ".h"))}, "only C sources in csrc/"


def test_no_c_lives_in_python_strings():
    """C lives in .c/.h files: no string constant of the package holds a C include or struct."""
    found = []
    for path in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and (
                    "#include" in node.value or "typedef struct {\n" in node.value and "/*" in node.value):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not found, found


def test_the_loops_structs_are_declared_from_the_python_field_lists():
    """sample_rows_t, sample_loop_t and physics_work_t: the generated header and the ctypes types come
    from the same lists, field for field, and C's sizeof of each equals the ctypes type's."""
    lib = compiled.compiled_sample(10, "rk4", 0.0005)._lib
    for fn, ctype in (("sample_rows_size", compiled._Rows), ("sample_loop_size", compiled._Loop),
                      ("physics_work_size", compiled._PhysicsWork)):
        getattr(lib, fn).restype = ctypes.c_longlong
        assert getattr(lib, fn)() == ctypes.sizeof(ctype), fn
    with pytest.raises(ValueError, match="has no ctypes type"):
        compiled.ctypes_struct("Bad", (("n", "int"),))
    header = compiled.loop_state_header()
    for c_name, fields, ctype in (("sample_rows_t", compiled.ROWS_FIELDS, compiled._Rows),
                                  ("sample_loop_t", compiled.LOOP_FIELDS, compiled._Loop),
                                  ("physics_work_t", compiled.PHYSICS_FIELDS, compiled._PhysicsWork)):
        block = header[:header.index(f"}} {c_name};")].rsplit("typedef struct {", 1)[1]
        assert [line.strip().rstrip(";").split()[-1] for line in block.strip().splitlines()] == \
            [name for name, _ in fields] == [name for name, _ in ctype._fields_]


def test_the_controllers_struct_is_the_same_in_c_and_python():
    """walk_t (generated header) and the binding's ctypes type, from the same field lists: one size."""
    lib = compiled_walking.library()
    lib.walk_state_size.restype = ctypes.c_longlong
    assert lib.walk_state_size() == ctypes.sizeof(compiled_walking.state_type())


def test_generated_headers_may_not_shadow_a_source(tmp_path):
    with pytest.raises(ValueError, match="would replace the source"):
        cbuild.write_c_sources(tmp_path, {"terrain.h": "/* not the terrain */"})


def test_an_edited_source_changes_every_librarys_key(monkeypatch):
    before = cbuild.source_key()
    edited = tuple((n, d + b"\n") if n == "terrain.h" else (n, d) for n, d in cbuild._source_files())
    monkeypatch.setattr(cbuild, "_source_files", lambda: edited)
    assert cbuild.source_key() != before
