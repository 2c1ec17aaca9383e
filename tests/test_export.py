"""`bipedsym export`: C that compiles alone and computes what the model computes, the benchmark's MJCF
loaded by MuJoCo, the networks as ONNX equal to `Surrogate.step` under onnxruntime, and a manifest that
names every input and output with its unit."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from bipedsym import FallLimits, Params, Terrain, _io, model, simulate
from bipedsym.cli import main
from bipedsym.model import backends
from bipedsym.model import mjcf as mjcf_module
from bipedsym.pipeline import bench, export

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "results" / "models"
GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="no gcc")
EXPECTED = {f"c/{n}{ext}" for n in backends.FUNCTIONS for ext in (".c", ".h")} | {
    "biped.xml", "surrogate.onnx", "manifest.json"}


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    """One export through the command line, with the committed networks."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    folder = tmp_path_factory.mktemp("export") / "out"
    assert main(["export", "--out", str(folder), "--models", str(MODELS)]) == 0
    return folder


@pytest.fixture(scope="module")
def manifest(out):
    return json.loads((out / "manifest.json").read_text())


@pytest.fixture(scope="module")
def surrogate():
    from bipedsym import load_surrogate

    return load_surrogate(MODELS)


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


# -- the folder and its manifest ---------------------------------------------------------------------


def test_the_folder_holds_every_file_and_the_manifest_vouches_for_them(out, manifest):
    assert _files(out) == EXPECTED
    assert manifest["format"] == export.FORMAT
    assert set(manifest["files"]) == EXPECTED - {"manifest.json"}
    for rel, digest in manifest["files"].items():
        assert _io.file_sha256(out / rel) == digest, rel


def test_the_manifest_names_every_input_and_output_with_units(manifest):
    functions = manifest["c"]["functions"]
    assert list(functions) == list(backends.FUNCTIONS)
    for name, entry in functions.items():
        f = backends.casadi_function(name)
        assert [i["name"] for i in entry["inputs"]] == f.name_in(), name
        for i, inp in enumerate(entry["inputs"]):
            assert inp["shape"] == [f.size_in(i)[0]] and len(inp["units"]) == len(inp["elements"]) == f.size_in(i)[0]
        (output,) = entry["outputs"]
        assert output["name"] == f.name_out(0) and output["unit"] and int(np.prod(output["shape"])) == f.numel_out(0)
    units = {n: [e["unit"] for e in manifest["arguments"][n]["elements"]] for n in manifest["arguments"]}
    assert units["q"] == ["m", "m", "rad", "rad", "rad", "rad", "rad"]
    assert units["qd"] == ["m/s", "m/s", "rad/s", "rad/s", "rad/s", "rad/s", "rad/s"]
    assert units["M"] == ["N m"] * 4 and units["F"] == ["N"] * 4
    # p: the 13 parameters by name, in Params.as_array() order, with the units Params declares
    assert [p["name"] for p in manifest["parameters"]] == list(Params.names())
    assert [p["unit"] for p in manifest["parameters"]] == [Params.declared(n)[1] for n in Params.names()]
    assert manifest["arguments"]["p"]["elements"] == manifest["parameters"]
    assert [b["unit"] for b in manifest["base_parameters"]][:3] == ["kg", "m", "kg m"]
    onnx_io = manifest["onnx"]
    assert [(i["name"], i["shape"]) for i in onnx_io["inputs"]] == [("M", ["N", 4]), ("q_prev", ["N", 7])]
    assert [(o["name"], o["shape"], o["units"]) for o in onnx_io["outputs"]] == [("q", ["N", 7], units["q"])]
    assert manifest["mjcf"]["file"] == "biped.xml"


def test_generated_manifest_records_the_parameter_order_and_units():
    """generated/manifest.json (make derive) says what derive/symbols.py and Params say."""
    generated = export.generated_manifest()
    assert generated["parameters"] == list(Params.names())
    assert [e["unit"] for e in generated["arguments"]["p"]["elements"]] == [Params.declared(n)[1]
                                                                          for n in Params.names()]
    assert [e["name"] for e in generated["arguments"]["k"]["elements"]] == generated["known"]
    assert set(generated["functions"]) == set(backends.FUNCTIONS)
    assert all(f["unit"] and f["doc"] for f in generated["functions"].values())
    assert len(generated["base_parameter_units"]) == len(generated["base_parameters"])


def test_export_is_byte_identical_when_repeated(out, surrogate):
    again = export.build(Params(), surrogate, MODELS)
    assert again == {rel: (out / rel).read_bytes() for rel in again}


def test_without_models_no_onnx_and_an_old_one_is_removed(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "surrogate.onnx").write_bytes(b"from an earlier export")
    (folder / "notes.txt").write_text("mine")
    assert main(["export", "--out", str(folder)]) == 0
    assert _files(folder) == (EXPECTED - {"surrogate.onnx"}) | {"notes.txt"}  # the set is consistent; notes kept
    assert json.loads((folder / "manifest.json").read_text())["onnx"] is None


# -- C ------------------------------------------------------------------------------------------------


@needs_gcc
@pytest.mark.parametrize("name", backends.FUNCTIONS)
def test_each_source_compiles_on_its_own(out, name, tmp_path):
    for file in (f"{name}.c", f"{name}.h"):
        cmd = [GCC, "-std=c99", "-Wall", "-pedantic", "-Werror", "-c", "-x", "c", str(out / "c" / file),
               "-o", str(tmp_path / "x.o")]
        r = subprocess.run(cmd, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr


def test_each_header_documents_the_calling_convention_and_the_parameter_order(out):
    for name in backends.FUNCTIONS:
        header = (out / "c" / f"{name}.h").read_text()
        assert f"int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);" \
            in header
        assert "column-major" in header and f"BIPEDSYM_{name.upper()}_H" in header
        if "p" not in backends.casadi_function(name).name_in():
            continue
        lines = header.splitlines()
        start = next(i for i, line in enumerate(lines) if f"] p[{len(Params.names())}]: " in line)
        for k, (n, row) in enumerate(zip(Params.names(), lines[start + 1:], strict=False)):
            assert re.match(rf" \* +\[ *{k}\] {n} +{re.escape(Params.declared(n)[1])} ", row), (name, row)


DRIVER = r"""
#include <stdio.h>
#include "mass_matrix.h"
#include "foot_jacobian.h"

/* Reads q (7) and p (13) per line from stdin; prints A (49, column-major), then J (28, column-major). */
int main(void) {
    double q[7], p[13], A[49], J[28];
    double w_A[mass_matrix_SZ_W + 1], w_J[foot_jacobian_SZ_W + 1];
    const casadi_real *arg[2] = {q, p};
    casadi_real *res_A[1] = {A}, *res_J[1] = {J};
    int k;
    for (;;) {
        for (k = 0; k < 7; ++k) if (scanf("%lf", &q[k]) != 1) return 0;
        for (k = 0; k < 13; ++k) if (scanf("%lf", &p[k]) != 1) return 1;
        if (mass_matrix(arg, res_A, NULL, w_A, 0) || foot_jacobian(arg, res_J, NULL, w_J, 0)) return 2;
        for (k = 0; k < 49; ++k) printf("%.17g\n", A[k]);
        for (k = 0; k < 28; ++k) printf("%.17g\n", J[k]);
    }
}
"""


@needs_gcc
def test_a_c_program_computes_what_the_model_computes(out, tmp_path):
    """A tiny C driver linked with the exported mass_matrix and foot_jacobian (and every other source,
    to show they link together) gives bipedsym.model's numbers: column-major as documented."""
    (tmp_path / "driver.c").write_text(DRIVER)
    exe = tmp_path / "driver"
    sources = [str(p) for p in sorted((out / "c").glob("*.c"))]
    r = subprocess.run([GCC, "-std=c99", "-Wall", "-Werror", "-O1", "-I", str(out / "c"), str(tmp_path / "driver.c"),
                        *sources, "-lm", "-o", str(exe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rng = np.random.default_rng(3)
    cases = [(rng.normal(size=7), p) for p in (Params(), Params(m0=25.0, l1=0.45).with_link_inertias())
             for _ in range(3)]
    stdin = "".join(" ".join(repr(float(v)) for v in (*q, *p.as_array())) + "\n" for q, p in cases)
    run = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stderr
    values = np.array(run.stdout.split(), dtype=float).reshape(len(cases), 49 + 28)
    for (q, p), row in zip(cases, values, strict=True):
        A, J = model.mass_matrix(q, p), model.foot_jacobian(q, p)
        np.testing.assert_allclose(row[:49].reshape(7, 7, order="F"), A, rtol=1e-13, atol=1e-12 * np.abs(A).max())
        np.testing.assert_allclose(row[49:].reshape(4, 7, order="F"), J, rtol=1e-13, atol=1e-13)


# -- MJCF ---------------------------------------------------------------------------------------------


def test_the_benchmark_uses_the_moved_mjcf():
    assert bench.mjcf is mjcf_module.mjcf
    assert (bench.KP, bench.KD) == (mjcf_module.KP, mjcf_module.KD)  # the bench's PD gains, its MJCF's servos


def test_mjcf_is_the_benchmarks_and_loads_in_mujoco(out):
    mujoco = pytest.importorskip("mujoco")
    text = (out / "biped.xml").read_text()
    assert text.endswith(bench.mjcf(Params(), "RK4", 0.0005) + "\n")
    m = mujoco.MjModel.from_xml_path(str(out / "biped.xml"))
    assert (m.nq, m.nv, m.nu) == (7, 7, 4)
    assert [m.joint(i).name for i in range(m.njnt)] == list(mjcf_module.JOINTS)
    assert [m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)] == list(mjcf_module.ACTUATORS)
    assert m.opt.timestep == 0.0005
    assert np.isclose(m.body_mass.sum(), Params().total_mass)


def test_qpos_mapping_is_the_one_test_mujoco_uses():
    to_mj = np.array([[1, 0, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0], [0, 0, 0, -1, 0, 0, 0],
                      [0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, -1, 0, 0], [0, 0, 0, 0, 0, 0, 1]], dtype=float)
    q = np.random.default_rng(0).normal(size=(3, 7))
    np.testing.assert_array_equal(mjcf_module.to_qpos(q), q @ to_mj.T)
    np.testing.assert_array_equal(mjcf_module.from_qpos(mjcf_module.to_qpos(q)), q)


def test_mjcf_with_link_inertias_flies_like_the_model():
    """A link inertia I > 0 goes to MuJoCo as the link's inertia about y: 0.3 s of free flight agree to
    1e-9 (4e-15 measured; with point masses MuJoCo's 1e-6 kg m^2 leaves 2e-4, tests/test_mujoco.py)."""
    mujoco = pytest.importorskip("mujoco")
    p = Params().with_link_inertias()
    q0 = np.array([0.0, 3.0, 0.2, 0.5, -0.3, 0.6, 0.4])
    qd0 = np.array([0.3, 1.0, 0.5, -1.0, 1.0, 1.5, -0.5])
    ours = simulate(p, Terrain.flat(height=-50.0), lambda t, q, qd: np.zeros(4), q0, qd0, 0.3,
                    limits=FallLimits(min_height=-np.inf, max_tilt=np.inf))
    m = mujoco.MjModel.from_xml_string(mjcf_module.mjcf(p, "RK4", 0.0005))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = mjcf_module.to_qpos(q0), mjcf_module.to_qpos(qd0)
    m.actuator_gainprm[:, 0] = 0  # motors off
    m.actuator_biasprm[:, :3] = 0
    for _ in range(600):
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(mjcf_module.from_qpos(d.qpos), ours.q[-1], atol=1e-9)
    np.testing.assert_allclose(mjcf_module.from_qpos(d.qvel), ours.qd[-1], atol=1e-8)


# -- ONNX ---------------------------------------------------------------------------------------------


def test_onnx_equals_the_surrogates_step_under_onnxruntime(out, surrogate):
    """Fresh inputs (not the export's own check): within 1e-12 of each coordinate's training range."""
    M, q_prev = export.onnx_check_inputs(surrogate, n=2000, seed=7)
    got = export.run_onnx((out / "surrogate.onnx").read_bytes(), M, q_prev)
    want = surrogate.step(M, q_prev)
    assert got.dtype == np.float64 and got.shape == (2000, 7)
    span = np.array([net.y_scaler_.xmax_[0] - net.y_scaler_.xmin_[0] for net in surrogate.networks.values()])
    assert np.max(np.abs(got - want) / span) <= 1e-12
    one = export.run_onnx((out / "surrogate.onnx").read_bytes(), M[:1], q_prev[:1])  # any batch size
    np.testing.assert_allclose(one, want[:1], rtol=0, atol=1e-12 * span.max())


def test_onnx_graph_is_plain_float64_operators(out):
    onnx = pytest.importorskip("onnx")
    m = onnx.load(str(out / "surrogate.onnx"))
    onnx.checker.check_model(m, full_check=True)
    assert {n.op_type for n in m.graph.node} <= {"Concat", "Gather", "Sub", "Mul", "Add", "MatMul", "Tanh", "Div"}
    assert [i.name for i in m.graph.input] == ["M", "q_prev"] and [o.name for o in m.graph.output] == ["q"]
    assert all(t.data_type in (onnx.TensorProto.DOUBLE, onnx.TensorProto.INT64) for t in m.graph.initializer)
    assert m.opset_import[0].version == export.ONNX_OPSET


# -- the command line's refusals ------------------------------------------------------------------------


def test_a_missing_extra_is_named_before_any_work(tmp_path, capsys, monkeypatch):
    from bipedsym import cli

    monkeypatch.setattr(cli, "_installed", lambda module: module not in ("onnx", "onnxruntime"))
    assert main(["export", "--out", str(tmp_path / "out"), "--models", str(MODELS)]) == 2
    err = capsys.readouterr().err
    assert "onnx, onnxruntime" in err and "pip install 'bipedsym[export]'" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("setup", "fragment"), [
    ("file_as_out", "is a file; expected a folder"),
    ("file_in_the_way", "cannot be written"),
    ("models_missing", "does not exist"),
    ("models_file", "is a file; expected the models folder"),
    ("models_empty", "holds no surrogate.json"),
])
def test_bad_paths_are_refused_with_exit_2_and_nothing_written(tmp_path, capsys, setup, fragment):
    (tmp_path / "file").write_text("x")
    (tmp_path / "empty").mkdir()
    out = {"file_as_out": tmp_path / "file", "file_in_the_way": tmp_path / "file" / "out"}.get(setup, tmp_path / "out")
    models = {"models_missing": tmp_path / "nope", "models_file": tmp_path / "file",
              "models_empty": tmp_path / "empty"}.get(setup, MODELS)
    before = _files(tmp_path)
    assert main(["export", "--out", str(out), "--models", str(models)]) == 2
    assert fragment in capsys.readouterr().err
    assert _files(tmp_path) == before


def test_a_damaged_models_folder_is_a_failed_run(tmp_path, capsys):
    broken = tmp_path / "models"
    shutil.copytree(MODELS, broken)
    (broken / "x0.npz").write_bytes(b"not a network")
    assert main(["export", "--out", str(tmp_path / "out"), "--models", str(broken)]) == 1
    assert "x0.npz" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
