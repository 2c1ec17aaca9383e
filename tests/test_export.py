"""`bipedsym export`: C that compiles alone and computes what the model computes, the benchmark's MJCF
loaded by MuJoCo, the networks as ONNX equal to `Surrogate.step` under onnxruntime, and a manifest that
names every input and output with its unit."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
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
EXPECTED = {f"c/{n}{ext}" for n in export.C_FUNCTIONS for ext in (".c", ".h")} | {
    "biped.xml", "surrogate.onnx", "manifest.json"}
#: What --models results/models adds beside surrogate.onnx (`export.model_files`).
SURROGATE_FILES = {"models/surrogate/surrogate.f64.onnx", "models/surrogate/surrogate.f32.onnx",
                   "models/surrogate/c/bipedsym_surrogate_step.c", "models/surrogate/c/bipedsym_surrogate_step.h"}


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
    assert _files(out) == EXPECTED | SURROGATE_FILES
    assert manifest["format"] == export.FORMAT
    assert set(manifest["files"]) == (EXPECTED | SURROGATE_FILES) - {"manifest.json"}
    for rel, digest in manifest["files"].items():
        assert _io.file_sha256(out / rel) == digest, rel


def test_the_manifest_names_every_input_and_output_with_units(manifest):
    functions = manifest["c"]["functions"]
    assert list(functions) == [*backends.FUNCTIONS, "forward_dynamics", "sample"]
    for name, entry in functions.items():
        f = export.exported_function(name)
        assert entry["symbol"] == f.name() == f"bipedsym_{name}"
        assert [i["name"] for i in entry["inputs"]] == f.name_in(), name
        for i, inp in enumerate(entry["inputs"]):
            assert inp["shape"] == [f.size_in(i)[0]] and len(inp["units"]) == len(inp["elements"]) == f.size_in(i)[0]
        assert [o["name"] for o in entry["outputs"]] == f.name_out(), name
        for i, output in enumerate(entry["outputs"]):
            assert output["unit"] and int(np.prod(output["shape"])) == f.numel_out(i), (name, i)
    assert [o["name"] for o in functions["sample"]["outputs"]] == ["x_next", "contact_next", "F_mean", "M_mean",
                                                                   "info"]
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
@pytest.mark.parametrize("name", export.C_FUNCTIONS)
def test_each_source_compiles_on_its_own(out, name, tmp_path):
    for file in (f"{name}.c", f"{name}.h"):
        cmd = [GCC, "-std=c99", "-Wall", "-pedantic", "-Werror", "-c", "-x", "c", str(out / "c" / file),
               "-o", str(tmp_path / "x.o")]
        r = subprocess.run(cmd, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr


def test_each_header_documents_the_calling_convention_and_the_parameter_order(out):
    for name in export.C_FUNCTIONS:
        header = (out / "c" / f"{name}.h").read_text()
        assert f"int bipedsym_{name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, " \
            f"int mem);" in header
        assert "column-major" in header and f"BIPEDSYM_{name.upper()}_H" in header
        if "p" not in export.exported_function(name).name_in():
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
    double w_A[bipedsym_mass_matrix_SZ_W + 1], w_J[bipedsym_foot_jacobian_SZ_W + 1];
    const casadi_real *arg[2] = {q, p};
    casadi_real *res_A[1] = {A}, *res_J[1] = {J};
    int k;
    for (;;) {
        for (k = 0; k < 7; ++k) if (scanf("%lf", &q[k]) != 1) return 0;
        for (k = 0; k < 13; ++k) if (scanf("%lf", &p[k]) != 1) return 1;
        if (bipedsym_mass_matrix(arg, res_A, NULL, w_A, 0) || bipedsym_foot_jacobian(arg, res_J, NULL, w_J, 0))
            return 2;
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


STEP_DRIVER = r"""
#include <stdio.h>
#include "forward_dynamics.h"
#include "sample.h"

/* Per line of stdin: q (7), qd (7), M (4), F (4), p (13), then the sample's x (14), contact (6),
   command (20), windows (32), p (13), cp (6); prints qdd (7), then x_next (14), contact_next (6),
   F_mean (4), M_mean (4), info (6). */
int main(void) {
    double in[35 + 91], qdd[7], out[34];
    casadi_int iw_f[bipedsym_forward_dynamics_SZ_IW + 1], iw_s[bipedsym_sample_SZ_IW + 1];
    double w_f[bipedsym_forward_dynamics_SZ_W + 1], w_s[bipedsym_sample_SZ_W + 1];
    /* arg and res as long as SZ_ARG and SZ_RES: the sample uses the entries past its inputs and outputs */
    const casadi_real *arg_f[bipedsym_forward_dynamics_SZ_ARG] = {in, in + 7, in + 14, in + 18, in + 22};
    const casadi_real *arg_s[bipedsym_sample_SZ_ARG] = {in + 35, in + 49, in + 55, in + 75, in + 107, in + 120};
    casadi_real *res_f[bipedsym_forward_dynamics_SZ_RES] = {qdd};
    casadi_real *res_s[bipedsym_sample_SZ_RES] = {out, out + 14, out + 20, out + 24, out + 28};
    int k;
    for (;;) {
        for (k = 0; k < 35 + 91; ++k) if (scanf("%lf", &in[k]) != 1) return k == 0 ? 0 : 1;
        if (bipedsym_forward_dynamics(arg_f, res_f, iw_f, w_f, 0) || bipedsym_sample(arg_s, res_s, iw_s, w_s, 0))
            return 2;
        for (k = 0; k < 7; ++k) printf("%.17g\n", qdd[k]);
        for (k = 0; k < 34; ++k) printf("%.17g\n", out[k]);
    }
}
"""


@needs_gcc
def test_the_c_forward_dynamics_and_sample_are_the_models_and_the_simulators(out, tmp_path):
    """bipedsym_forward_dynamics gives `model.accelerations`; bipedsym_sample, fed a walk's recorded
    state, contact, command and terrain windows, gives the walk's next recorded state, contact and
    mean forces and moments: it is the simulator's own sample, callable from C."""
    from bipedsym.control import WalkingController, start_state
    from bipedsym.sim.ground import ContactParams

    (tmp_path / "driver.c").write_text(STEP_DRIVER)
    exe = tmp_path / "driver"
    c = out / "c"
    r = subprocess.run([GCC, "-std=c99", "-Wall", "-Werror", "-O1", "-I", str(c), str(tmp_path / "driver.c"),
                        str(c / "forward_dynamics.c"), str(c / "sample.c"), "-lm", "-o", str(exe)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    p, cp = Params(), ContactParams()
    terrain = Terrain.rough(seed=4, length=20.0, flat_until=0.0, amplitude=0.02, amplitude_at=1.0)
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, WalkingController(p, terrain), q0, qd0, 0.6)
    assert traj.outcome == "ok" and traj.contact.any()
    rng = np.random.default_rng(5)
    rows = []
    for k in range(1, len(traj), 7):  # sample k starts from row k - 1
        q, qd = traj.q[k - 1], traj.qd[k - 1]
        contact = np.concatenate([[traj.contact[k - 1, s], *traj.anchor[k - 1, s]] for s in (0, 1)])
        tips = model.foot_positions(q, p)
        windows = np.concatenate([terrain.window(tips[0]).ravel(), terrain.window(tips[2]).ravel()])
        M, F = rng.normal(0, 50, 4), rng.normal(0, 300, 4)
        rows.append((k, np.concatenate([q, qd, M, F, p.as_array(), q, qd, contact, traj.command[k], windows,
                                        p.as_array(), cp.as_array()])))
    stdin = "".join(" ".join(repr(float(v)) for v in row) + "\n" for _, row in rows)
    run = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    values = np.array(run.stdout.split(), dtype=float).reshape(len(rows), 41)
    touched = 0
    for (k, row), got in zip(rows, values, strict=True):
        q, qd, M, F = row[:7], row[7:14], row[14:18], row[18:22]
        qdd = model.accelerations(q, qd, M, F, p)
        np.testing.assert_allclose(got[:7], qdd, rtol=1e-10, atol=1e-10 * np.abs(qdd).max())
        x_next, contact_next, F_mean, M_mean = got[7:21], got[21:27], got[27:31], got[31:35]
        np.testing.assert_allclose(x_next, np.concatenate([traj.q[k], traj.qd[k]]), rtol=1e-10, atol=1e-10)
        np.testing.assert_array_equal(contact_next[[0, 3]], traj.contact[k])
        np.testing.assert_allclose(contact_next[[1, 2, 4, 5]], traj.anchor[k].ravel(), atol=1e-12)
        np.testing.assert_allclose(F_mean, traj.F[k], rtol=1e-9, atol=1e-8 * np.abs(traj.F).max())
        np.testing.assert_allclose(M_mean, traj.M[k], rtol=1e-9, atol=1e-8 * np.abs(traj.M).max())
        touched += int(traj.contact[k].any())
    assert touched >= len(rows) // 2  # the samples checked include the ground's forces


# -- MJCF ---------------------------------------------------------------------------------------------


def test_the_benchmark_uses_the_moved_mjcf():
    assert bench.mjcf is mjcf_module.mjcf
    assert (bench.KP, bench.KD) == (mjcf_module.KP, mjcf_module.KD)  # the bench's PD gains, its MJCF's servos


def test_mjcf_is_the_benchmarks_with_motors_and_loads_in_mujoco(out):
    mujoco = pytest.importorskip("mujoco")
    from bipedsym.sim.ground import ContactParams

    text = (out / "biped.xml").read_text()
    assert text.endswith(mjcf_module.mjcf(Params(), "RK4", 0.0005, motors=True, contact=ContactParams()))
    m = mujoco.MjModel.from_xml_path(str(out / "biped.xml"))
    assert (m.nq, m.nv, m.nu) == (7, 7, 8)
    assert [m.joint(i).name for i in range(m.njnt)] == list(mjcf_module.JOINTS)
    assert [m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)] == list(mjcf_module.ACTUATORS) * 2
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
    1e-9 (4e-15 measured; with point masses MuJoCo's 1e-6 kg m^2 leaves 2e-4, tests/test_mujoco.py). The
    compiled spec: its XML keeps 6 digits (I1 = 0.145833), which moves the flight by about 1e-6."""
    mujoco = pytest.importorskip("mujoco")
    p = Params().with_link_inertias()
    q0 = np.array([0.0, 3.0, 0.2, 0.5, -0.3, 0.6, 0.4])
    qd0 = np.array([0.3, 1.0, 0.5, -1.0, 1.0, 1.5, -0.5])
    ours = simulate(p, Terrain.flat(height=-50.0), lambda t, q, qd: np.zeros(4), q0, qd0, 0.3,
                    limits=FallLimits(min_height=-np.inf, max_tilt=np.inf))
    m = mjcf_module.spec(p, "RK4", 0.0005).compile()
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


# -- every trained model: ONNX (float32, float64) and C of its step, checked against the model's own step ------

RESULTS = ROOT / "results"
#: The committed model folders and files, by the name their export takes (`export.model_name`).
TRAINED = {"surrogate": MODELS, "state_model": RESULTS / "state_model",
           "state_model_causal": RESULTS / "state_model_causal", "rollout_model": RESULTS / "rollout_model",
           "neural_sim": RESULTS / "neural_sim", "identified_physics": RESULTS / "identified.json"}
WITH_ONNX = ("surrogate", "state_model", "state_model_causal", "rollout_model", "neural_sim")


def tiny_grey_box(variant: str = "causal"):
    """A grey box with 3-unit residual networks of random weights, made without torch or training."""
    from bipedsym.learn.fused import FusedNetwork, joint_weights
    from bipedsym.learn.physics_model import GreyBoxModel
    from bipedsym.learn.state_model import OUTPUTS

    model = GreyBoxModel(None, variant=variant, n_sub=4, hidden=3)
    rng = np.random.default_rng(1)
    lo = np.r_[np.full(5, -1.0), np.full(7, -5.0), np.full(4, -100.0), np.full(4, -300.0)]
    hi = -lo + np.r_[np.zeros(16), np.full(4, 500.0)]
    nets = []
    for name in OUTPUTS:
        y_range = 1e-4 if name.startswith("q.") else 1e-2
        nets.append({"name": name, "hidden": 3, "theta": rng.normal(size=(20 + 2) * 3 + 1), "val_loss": 0.1,
                     "epochs": 1, "stop_reason": "made by hand", "x_xmin_": lo, "x_xmax_": hi,
                     "x_gain_": 2 / (hi - lo), "x_offset_": lo, "y_xmin_": np.array([-y_range]),
                     "y_xmax_": np.array([y_range]), "y_gain_": np.array([1 / y_range]),
                     "y_offset_": np.array([-y_range])})
    model.nets_, model.dt_, model.n_sub_, model.robot_ = nets, 0.005, 4, Params().as_array()
    model._fused = FusedNetwork(joint_weights(nets))
    return model


@pytest.fixture(scope="module")
def grey_box_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("grey") / "grey_box_causal"
    tiny_grey_box().save(folder)
    return folder


@pytest.fixture(scope="module")
def every(tmp_path_factory, grey_box_folder):
    """One export of every committed model and a saved grey box, through the command line."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    folder = tmp_path_factory.mktemp("every") / "out"
    sources = [*TRAINED.values(), grey_box_folder]
    assert main(["export", "--out", str(folder), "--models", *map(str, sources)]) == 0
    return folder, json.loads((folder / "manifest.json").read_text())


def test_grey_box_and_physics_save_and_load_to_the_same_predictions(tmp_path, grey_box_folder):
    from bipedsym.learn.physics_model import GreyBoxModel, PhysicsModel, load

    rows = export.check_rows(Params(), n=40)
    model = tiny_grey_box()
    again = load(grey_box_folder)
    assert isinstance(again, GreyBoxModel) and again.variant == "causal" and again.n_sub_ == 4
    np.testing.assert_array_equal(again.predict_state(rows), model.predict_state(rows))
    physics = PhysicsModel(Params(m0=25.0), variant="causal", n_sub=5)
    back = load(physics.save(tmp_path / "physics").parent)
    assert (back.variant, back.n_sub) == ("causal", 5)
    np.testing.assert_array_equal(back.predict_state(rows), physics.predict_state(rows))
    identified = PhysicsModel.from_identified(RESULTS / "identified.json")
    recorded = json.loads((RESULTS / "identified.json").read_text())["noise_free"]["params"]
    np.testing.assert_array_equal(identified.robot(), Params(**recorded).as_array())
    with pytest.raises(ValueError, match="fit == 'clean', must be one of"):
        PhysicsModel.from_identified(RESULTS / "identified.json", fit="clean")
    (tmp_path / "bad.json").write_text('{"noise_free": {"error": "too few samples"}}')
    with pytest.raises(ValueError, match=r"bad\.json holds no identified parameters .*too few samples"):
        PhysicsModel.from_identified(tmp_path / "bad.json")


def test_every_model_is_exported_beside_the_papers_networks(every, grey_box_folder):
    folder, manifest = every
    names = {*TRAINED, "grey_box_causal"}
    assert set(manifest["models"]) == names
    assert (folder / "surrogate.onnx").is_file()  # today's file stays
    for name in names:
        entry = manifest["models"][name]
        symbol = f"bipedsym_{name}_step"
        want = {f"models/{name}/c/{symbol}.c", f"models/{name}/c/{symbol}.h"}
        if name in WITH_ONNX:
            want |= {f"models/{name}/{name}.f64.onnx", f"models/{name}/{name}.f32.onnx"}
            for dtype in ("float64", "float32"):
                checked = entry["onnx"][dtype]["checked"]
                assert checked["max_error_of_range"] <= export.MODEL_TOLERANCE[dtype] == checked["tolerance"]
        else:
            assert "ONNX has no linear-solve operator" in entry["onnx"]["none"]
        assert {f for f in manifest["files"] if f.startswith(f"models/{name}/")} == want, name
        for rel in want:
            assert _io.file_sha256(folder / rel) == manifest["files"][rel], rel
        assert entry["c"]["function"] == symbol and entry["files_sha256"], name
    assert manifest["models"]["grey_box_causal"]["from"] == str(grey_box_folder)


def _model(name, grey_box_folder):
    return export.load_model(grey_box_folder if name == "grey_box_causal" else TRAINED[name])


@pytest.mark.parametrize("name", WITH_ONNX)
def test_each_onnx_model_computes_the_models_step_in_both_dtypes(every, name):
    """Fresh inputs (seed 7, not the export's own): float64 within 1e-12 of each output's range,
    float32 within `MODEL_TOLERANCE`; the outputs' names and dtypes are the manifest's."""
    from bipedsym.pipeline.onnx_graph import run

    folder, manifest = every
    model = export.load_model(TRAINED[name])
    step = export.model_step(model, n=200, seed=7)
    outputs = [o["name"] for o in manifest["models"][name]["outputs"]]
    assert outputs == list(step["reference"])
    span = export.output_span(step["reference"])
    for dtype, tag in (("float64", "f64"), ("float32", "f32")):
        got = run((folder / "models" / name / f"{name}.{tag}.onnx").read_bytes(), step["inputs"], outputs, dtype)
        for out_name, value in zip(outputs, got, strict=True):
            assert value.dtype == np.dtype(dtype)
            error = np.max(np.abs(value - step["reference"][out_name]) / span[out_name])
            assert error <= export.MODEL_TOLERANCE[dtype], (name, dtype, out_name, error)


def test_the_onnx_graphs_are_plain_operators_of_one_dtype(every):
    onnx = pytest.importorskip("onnx")
    folder, _ = every
    for name in WITH_ONNX:
        for tag, elem in (("f64", onnx.TensorProto.DOUBLE), ("f32", onnx.TensorProto.FLOAT)):
            m = onnx.load(str(folder / "models" / name / f"{name}.{tag}.onnx"))
            assert {i.type.tensor_type.elem_type for i in (*m.graph.input, *m.graph.output)} == {elem}
            assert {t.data_type for t in m.graph.initializer} <= {elem, onnx.TensorProto.INT64}
            assert m.opset_import[0].version == export.ONNX_OPSET


def _call_c(lib, symbol: str, work: dict, inputs: list[np.ndarray], widths: list[int]) -> list[np.ndarray]:
    """Rows of the exported C function `symbol` of a shared library, called through ctypes."""
    import ctypes

    fn = getattr(lib, symbol)
    fn.restype = ctypes.c_int
    n = len(inputs[0])
    outs = [np.zeros((n, w)) for w in widths]
    iw = (ctypes.c_longlong * max(work["sz_iw"], 1))()
    w = (ctypes.c_double * max(work["sz_w"], 1))()
    arg = (ctypes.c_void_p * max(work["sz_arg"], len(inputs)))()
    res = (ctypes.c_void_p * max(work["sz_res"], len(widths)))()
    rows_in = [np.ascontiguousarray(a, dtype=float) for a in inputs]
    for k in range(n):
        for i, a in enumerate(rows_in):
            arg[i] = a[k].ctypes.data
        row_out = [np.zeros(wd) for wd in widths]
        for i, o in enumerate(row_out):
            res[i] = o.ctypes.data
        assert fn(arg, res, iw, w, 0) == 0
        for o, r in zip(outs, row_out, strict=True):
            o[k] = r
    return outs


@needs_gcc
def test_each_models_c_compiles_alone_links_together_and_computes_its_step(every, grey_box_folder, tmp_path):
    """Every model's C compiles on its own (-std=c99 -Wall -pedantic -Werror), all link into one library
    (prefixed symbols), and called through ctypes on fresh inputs each gives the model's own step:
    within 1e-10 of each output's range (the physics' C solves by CasADi's QR, NumPy's by LU)."""
    import ctypes

    folder, manifest = every
    sources = sorted((folder / "models").glob("*/c/*.c"))
    assert len(sources) == len(manifest["models"])
    for source in sources:
        r = subprocess.run([GCC, "-std=c99", "-Wall", "-pedantic", "-Werror", "-fsyntax-only", str(source)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    lib_path = tmp_path / "libmodels.so"
    r = subprocess.run([GCC, "-shared", "-fPIC", "-O0", *map(str, sources), "-lm", "-o", str(lib_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lib = ctypes.CDLL(str(lib_path))
    for name, entry in manifest["models"].items():
        step = export.model_step(_model(name, grey_box_folder), n=48, seed=11)
        f = step["function"]
        got = _call_c(lib, entry["c"]["function"], entry["c"]["work"], [step["inputs"][k] for k in f.name_in()],
                      [f.size1_out(i) for i in range(f.n_out())])
        span = export.output_span(step["reference"])
        for out_name, value in zip(f.name_out(), got, strict=True):
            error = np.max(np.abs(value - step["reference"][out_name]) / span[out_name])
            assert error <= 1e-10, (name, out_name, error)


def test_exporting_every_kind_needs_no_torch(tmp_path, grey_box_folder):
    """Every model folder loads and exports with torch made unimportable."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    sources = [str(p) for p in (*TRAINED.values(), grey_box_folder)]
    script = (f"import sys\nsys.modules['torch'] = None\nfrom bipedsym.cli import main\n"
              f"assert main(['export', '--out', {str(tmp_path / 'out')!r}, '--models', *{sources!r}]) == 0\n")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert len(json.loads((tmp_path / "out" / "manifest.json").read_text())["models"]) == len(sources)


def test_a_folder_that_is_no_model_is_named_with_what_is_allowed(tmp_path, capsys):
    (tmp_path / "notes").mkdir()
    (tmp_path / "weights.npz").write_bytes(b"x")
    for bad, fragment in ((tmp_path / "notes", "not a model folder; allowed: results/models (surrogate.json)"),
                          (tmp_path / "weights.npz", "is a file; expected the models folder")):
        assert main(["export", "--out", str(tmp_path / "out"), "--models", str(MODELS), str(bad)]) == 2
        err = capsys.readouterr().err
        assert str(bad) in err and fragment in err and "results/neural_sim" in err
    with pytest.raises(ValueError, match="not a model folder; allowed"):
        export.load_model(tmp_path / "notes")
    assert main(["export", "--out", str(tmp_path / "out"), "--models", str(RESULTS / "state_model"),
                 str(RESULTS / "state_model")]) == 2
    assert "are both 'state_model'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# -- review 2: the translator's sparse outputs, the float32 check's scale, the command line's exits -------------


def test_a_sparse_outputs_entries_land_in_their_rows():
    """An output with a structural zero first: each nonzero goes to its own row (the sparsity's), the zero
    where it is, as CasADi computes it."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    import casadi as ca

    from bipedsym.pipeline.onnx_graph import Graph, run

    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.vertcat(ca.SX(1, 1), 2 * x[0], x[1] + 1)], ["x"], ["y"])
    assert f.sparsity_out(0).nnz() == 2  # the first entry is a structural zero
    g = Graph("float64")
    (y,) = g.function(f, [g.input("x", 2)], "f")
    g.output("y", y, 3)
    rows = np.array([[3.0, 5.0], [-1.0, 2.0]])
    got = run(g.model("sparse", "", {}, "test").SerializeToString(), {"x": rows}, ["y"], "float64")[0]
    np.testing.assert_array_equal(got, [np.asarray(f(r)).ravel() for r in rows])
    np.testing.assert_array_equal(got[0], [0.0, 6.0, 6.0])


def test_a_float32_export_without_a_networks_x0_increment_fails_its_check():
    """The check scales each output's error by the range of its increment (q_k - q_km1 - dt qd_km1, qd_k -
    qd_km1), not of q_k (dominated by q_km1): a float32 export whose network gives x0 no increment is off by
    about half of that range and is refused, where the correct one passes, also 50 m along x."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    import copy

    model = export.load_model(TRAINED["state_model"])
    step = export.model_step(model, n=64)
    assert step["inputs"]["q_km1"][32:, 0].min() > export.CHECK_SHIFT  # half of the rows far along x
    good = export.check_model_onnx(export.model_onnx(model, step, "float32").SerializeToString(), step, "float32")
    assert good["max_error_of_range"] <= export.MODEL_TOLERANCE["float32"]
    assert 0 < good["spacing_of_range"] < 1  # float32 at 50 m: coarse beside the increments, said in the manifest
    assert good["allowance_of_range"] == export.ROUNDING_SPACINGS * good["spacing_of_range"]
    assert good["allowance_of_range"] > export.MODEL_TOLERANCE["float32"]  # x0 at 50 m: below it, no error is seen
    # what the allowance means: an x0 error at the farthest row within 4 float32 spacings there counts 0, one
    # twice that counts its excess over the allowance, as a fraction of x0's increment range
    ref = step["reference"]["q_k"]
    far = int(np.argmax(np.abs(ref[:, 0])))
    allowed = export.ROUNDING_SPACINGS * float(np.spacing(np.float32(abs(ref[far, 0]))))
    span = export.output_span(step["reference"], step["baseline"])["q_k"][0]
    for times, seen in ((0.9, 0.0), (2.0, allowed / span)):
        got = {k: v.copy() for k, v in step["reference"].items()}
        got["q_k"][far, 0] += times * allowed
        assert export.step_error(got, step, "float32") == pytest.approx(seen, rel=1e-6, abs=1e-12)
    broken = copy.copy(model)
    fused = broken._fused = copy.copy(model._fused)
    fused.W2, fused.b2 = fused.W2.copy(), fused.b2.copy()
    fused.W2[0], fused.b2[0] = 0.0, 0.0  # the network's increment of x0
    data = export.model_onnx(broken, step, "float32").SerializeToString()
    with pytest.raises(RuntimeError, match="float32 ONNX model of state_model differs from its step"):
        export.check_model_onnx(data, step, "float32")


def test_the_samples_layouts_are_the_simulators():
    """The manifest's elements of the sample's vectors sit where `bipedsym.sim.vector_field` puts them."""
    from bipedsym.sim import vector_field as vf

    args = export.arguments()
    for name, size in (("x", vf.N_STATE), ("contact", vf.N_CONTACT), ("command", vf.N_COMMAND),
                       ("windows", vf.N_WINDOWS), ("info", vf.N_INFO)):
        assert args[name]["size"] == size == len(args[name]["elements"]), name
    names = {k: [e["name"] for e in args[k]["elements"]] for k in ("contact", "command", "windows", "info")}
    for side, tag in enumerate(export.SIDES):
        assert names["contact"][vf.TOUCHING[side]] == f"touching_{tag}"
        assert names["contact"][vf.ANCHOR[side]] == [f"anchor_x{tag}", f"anchor_y{tag}"]
        assert names["info"][vf.PENETRATION[side]] == f"penetration_{tag}"
        assert names["info"][vf.SLIDING[side]] == f"sliding_{tag}"
        assert names["info"][vf.TIP_X[side]] == f"tip_x{tag}"
        assert names["windows"][vf.WINDOWS[side]][:2] == [f"{tag}_x0", f"{tag}_y0"]
    for field in vf.COMMAND_FIELDS:
        assert all(n.startswith(f"{field}_") for n in names["command"][vf.COMMAND[field]])
    assert f"{vf.LIMIT_BOUND:g}" in args["command"]["elements"][vf.COMMAND["limit"].start]["meaning"]


def test_check_rows_refuses_more_rows_than_the_walk_has():
    with pytest.raises(ValueError, match=r"n == 100000, must be an integer from 1 to \d+"):
        export.check_rows(Params(), n=100000)
    with pytest.raises(ValueError, match=r"n == 1, must be an integer >= 2"):
        export.model_step(export.load_model(TRAINED["state_model"]), n=1)


def test_two_models_of_one_kind_are_refused_by_a_dry_run(tmp_path, capsys):
    folder = str(RESULTS / "state_model")
    assert main(["export", "--dry-run", "--out", str(tmp_path / "out"), "--models", folder, folder]) == 2
    assert "are both 'state_model'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_value_error_while_building_is_a_failed_run(tmp_path, capsys, monkeypatch):
    """Once the up-front checks have passed, a ValueError in the build (a damaged input found late, a bug) is
    exit status 1, not a usage error."""
    def broken(*args, **kwargs):
        raise ValueError("a value found wrong while building")

    monkeypatch.setattr(export, "mjcf_file", broken)
    assert main(["export", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "a value found wrong while building" in err and "raised while running" in err
    assert not (tmp_path / "out").exists()


def test_a_physics_model_without_a_sample_period_is_refused_up_front(tmp_path, capsys):
    from bipedsym.learn.physics_model import PhysicsModel

    folder = PhysicsModel(Params()).save(tmp_path / "physics").parent
    assert main(["export", "--dry-run", "--out", str(tmp_path / "out"), "--models", str(folder)]) == 2
    assert "no sample period" in capsys.readouterr().err


def test_a_json_file_that_is_no_identified_json_is_a_usage_error(tmp_path, capsys):
    """--models results/metrics.json (valid JSON, no fits) is named with what is allowed (exit 2); a damaged
    identified.json is a failed run (exit 1)."""
    assert main(["export", "--out", str(tmp_path / "out"), "--models", str(RESULTS / "metrics.json")]) == 2
    err = capsys.readouterr().err
    assert "metrics.json" in err and "not results/identified.json" in err and "results/neural_sim" in err
    (tmp_path / "identified.json").write_text("{not json")
    assert main(["export", "--out", str(tmp_path / "out"), "--models", str(tmp_path / "identified.json")]) == 1
    assert "not valid JSON" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_docs_show_the_numbers_of_the_committed_result_file():
    """docs/export.md's MuJoCo comparison and the physics' ONNX size are results/export_numbers.md, which is
    scripts/export_numbers.py's rendering of results/export_numbers.json; no number of an earlier run stays."""
    from scripts import export_numbers

    numbers = _io.loads((RESULTS / "export_numbers.json").read_bytes())
    assert numbers["format"] == export_numbers.FORMAT
    assert (RESULTS / "export_numbers.md").read_text() == export_numbers.markdown(numbers)
    doc = (ROOT / "docs" / "export.md").read_text()
    assert '--8<-- "results/export_numbers.md"' in doc
    for stale in ("51,800", "2.8 MB", "95 kB", "12 s", "0.926", "3.2.7 give the same", "5e-14", "3.3e-5",
                  "holds them with margins"):
        assert stale not in doc and stale not in export.NO_ONNX_PHYSICS, stale
    # the prose repeats no measured number by hand: the MuJoCo section's measured millimetres (its settings, a
    # 5 mm sphere, are whole numbers) and the run's time are the file's (the table, and its last line with the
    # machine's CPU count)
    mujoco = doc[doc.index("## The robot in MuJoCo"):doc.index('--8<-- "results/export_numbers.md"')]
    assert not re.search(r"\d\.\d+\s*mm\b", mujoco) and "minute" not in mujoco
    assert f"This run took {numbers['run_s']:.0f} s on the machine that wrote it ({numbers['machine']['cpu_count']} " \
           "CPUs" in (RESULTS / "export_numbers.md").read_text()
    physics = numbers["physics_onnx"]
    assert physics["float64"]["nodes"] > 10_000 and physics["float64"]["bytes"] > 10 * physics["c_bytes"]["source"]
    checks = numbers["onnx_checks"]
    assert checks["tolerance"] == export.MODEL_TOLERANCE and checks["shift_m"] == export.CHECK_SHIFT
