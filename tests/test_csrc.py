"""The native layer's sources (bipedsym/csrc): C in C files, clean under the package's warnings, one layout.

Each translation unit is compiled here on its own with the package's warnings as errors, in every
variant a build compiles it in (the portable build's per-instruction-set copies, the one-copy
builds), against the headers the builds generate from the Python layouts; and each library is
built for real, through bipedsym.cbuild, with its CompilerWarning an error."""

from __future__ import annotations

import ast
import ctypes
import re
import shutil
import subprocess
import warnings
from pathlib import Path

import pytest

from bipedsym import cbuild
from bipedsym.control import compiled_walking
from bipedsym.learn import mlp_kernel, neural_sim, rollout_kernel
from bipedsym.sim import compiled

ROOT = Path(cbuild.__file__).resolve().parent

# The builds' warnings, -Werror, and -Wmissing-prototypes: every function a unit exports has its
# prototype in a header the unit includes (sample_loop.h, neural_step.h, walking.h, mlp_api.h, rollout_api.h).
UNIT_WARNINGS = (*cbuild.WARNINGS, "-Wmissing-prototypes", "-Werror")
# (translation unit, flags): the flags each build compiles it with (the callers of bipedsym.cbuild; the
# architecture flags and UNIT_WARNINGS are added below). sample_inline.c wraps CasADi's generated
# sample.c (written by a build only): test_each_library_builds_without_a_word checks it.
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
    cbuild.write_c_sources(folder, {**compiled.headers(), **compiled_walking.headers(), **rollout_kernel.headers(),
                                    "neural_state.h": neural_sim.state_header()})
    return folder


@pytest.mark.skipif(shutil.which(cbuild.compiler()) is None, reason="no C compiler")
@pytest.mark.parametrize(("unit", "flags"), UNITS, ids=[f"{u}{'-scalar' if 'SCALAR' in str(f) else ''}"
                                                        for u, f in UNITS])
def test_each_c_source_compiles_clean_with_warnings_as_errors(sources, unit, flags):
    cmd = [cbuild.compiler(), "-c", *cbuild.arch_flags(), *flags, *UNIT_WARNINGS, "-fPIC", unit, "-o", "unit.o"]
    r = subprocess.run(cmd, cwd=sources, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_every_source_is_compiled_by_some_build():
    """No orphan C file: each .c is a unit above (or the wrapper of CasADi's sample.c, built below), each .h
    included."""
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


# Every library of the package, built as its module builds it (no module-level cache in between).
BUILDS = {
    "sample": lambda: compiled.build(10, "rk4", 0.0005),
    "walking": lambda: compiled_walking._library.__wrapped__(cbuild.build_mode()),
    "mlp": lambda: mlp_kernel.build(),
    "mlp-scalar-exp": lambda: mlp_kernel.build(vector_exp=False),
    "rollout": lambda: rollout_kernel.build(),
    "neural_step": lambda: neural_sim._library.__wrapped__(0.005)[0],
}


@pytest.mark.skipif(shutil.which(cbuild.compiler()) is None, reason="no C compiler")
@pytest.mark.parametrize("mode", cbuild.BUILDS)
@pytest.mark.parametrize("name", BUILDS)
def test_each_library_builds_without_a_word(name, mode, tmp_path, monkeypatch):
    """A fresh build of each library prints nothing: the package's sources are clean under its warnings,
    CasADi's generated code is compiled without them (-w, or sample_inline.c's pragmas), and anything
    the compiler says would be a CompilerWarning, an error here."""
    if name == "mlp-scalar-exp" and mode == "portable":
        pytest.skip("the portable build has its own exp only")
    monkeypatch.setenv("BIPEDSYM_CACHE", str(tmp_path))
    monkeypatch.setenv("BIPEDSYM_BUILD", mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error", cbuild.CompilerWarning)
        BUILDS[name]()
    assert list(tmp_path.glob("*.so")), "built in the fresh cache"


def test_a_compiler_that_speaks_is_heard(tmp_path, monkeypatch):
    """What the compiler prints on a successful build comes back as a CompilerWarning, and as an error
    (nothing cached) under the tests' filter; CasADi's generated code alone is compiled with -w."""
    monkeypatch.setenv("BIPEDSYM_CACHE", str(tmp_path / "cache"))

    def write(folder: Path) -> list[Path]:
        (folder / "ours.c").write_text("int ours(int unused);\nint ours(int unused) { return 0; }\n")
        (folder / "theirs.c").write_text(cbuild.GENERATED_MARK.decode() + " */\n"
                                         "int theirs(int unused);\nint theirs(int unused) { return 0; }\n")
        return [folder / "ours.c", folder / "theirs.c"]

    flags = ("-O1", *cbuild.WARNINGS)
    with pytest.warns(cbuild.CompilerWarning, match="ours.c.*unused") as caught:
        cbuild.shared_library("speaks", ["1"], write, flags)
    assert "theirs.c" not in str(caught[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error", cbuild.CompilerWarning)
        with pytest.raises(cbuild.CompilerWarning):
            cbuild.shared_library("speaks", ["2"], write, flags)
    assert len(list((tmp_path / "cache").glob("speaks_*.so"))) == 1


def _prototypes() -> dict[str, int]:
    """Every function declared in the package's headers, name -> its parameter count (a KNAME(f)
    declaration under its plain name f)."""
    found = {}
    for path in cbuild.SOURCE_DIR.glob("*.h"):
        text = re.sub(r"/\*.*?\*/", "", path.read_text(), flags=re.S)
        text = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
        for name, params in re.findall(r"\b(?:KNAME\()?(\w+)\)?\s*\(([^()]*)\)\s*;", text):
            params = params.strip()
            found[name] = 0 if params in ("", "void") else params.count(",") + 1
    return found


def test_each_ctypes_binding_takes_its_prototypes_arguments():
    """The ctypes argtypes the Python bindings set have as many entries as the C prototypes have
    parameters (mlp_api.h, rollout_api.h, walking.h)."""
    prototypes = _prototypes()
    checked = []
    for lib in (mlp_kernel.library(), rollout_kernel.library(), compiled_walking.library()):
        for name, n in prototypes.items():
            fn = getattr(lib, name, None)
            if fn is not None and fn.argtypes is not None:
                assert len(fn.argtypes) == n, name
                checked.append(name)
    assert {"mlp_residual", "mlp_jacobian_rows", "gram", "chol_solve", "rollout", "tanh_array", "rollout_isa",
            "rollout_set_isa", "walk_control", "walk_swing_path", "walk_knee_goal", "walk_kinematics",
            "walk_leg_ik", "walk_terrain_height"} <= set(checked)


def test_the_loops_return_codes_are_the_python_tables():
    """loop_state.h defines each return code of `RETURN_CODES` as <PREFIX>_<NAME>; the C reads them by name."""
    header = compiled.loop_state_header()
    for prefix, table in compiled.RETURN_CODES:
        for code in table:
            assert f"#define {prefix}_{code.name} {int(code)}\n" in header
    loop = (cbuild.SOURCE_DIR / "sample_loop.c").read_text()
    assert "return LOOP_NO_COMMAND;" in loop and "return NEXT_NO_ROWS;" in loop


def test_generated_headers_may_not_shadow_a_source(tmp_path):
    with pytest.raises(ValueError, match="would replace the source"):
        cbuild.write_c_sources(tmp_path, {"terrain.h": "/* not the terrain */"})


def test_an_edited_source_changes_every_librarys_key(monkeypatch):
    before = cbuild.source_key()
    edited = tuple((n, d + b"\n") if n == "terrain.h" else (n, d) for n, d in cbuild._source_files())
    monkeypatch.setattr(cbuild, "_source_files", lambda: edited)
    assert cbuild.source_key() != before
