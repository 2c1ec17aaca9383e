"""`bipedsym export`: the model, the robot and the networks in the formats other tools load.

One folder, written as a whole (`bipedsym._io.result_set`: none of its files changes unless all
were written; other files in the folder are left alone)::

    OUT/
      c/NAME.c, c/NAME.h   every generated function (`bipedsym.model.backends.FUNCTIONS`) in C
      biped.xml            the robot for MuJoCo (MJCF): the benchmark's, RK4 at 0.5 ms
      surrogate.onnx       the seven trained networks as one ONNX model (only with --models)
      manifest.json        every file with its SHA-256; every input and output with shape and unit

C
    CasADi's code generator (options in `CODEGEN`) run on the serialized functions bipedsym loads
    (`bipedsym.model.backends.casadi_function`), one source and one header per function, so that a
    user takes only the functions they need; each pair compiles on its own (plain C, <math.h>) and
    all of them link together (every symbol is prefixed by its function's name). The header begins
    with the calling convention and every input's elements in order, with units: the parameter
    vector p is `bipedsym.Params.as_array()`, l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2.
MJCF
    `bipedsym.model.mjcf.mjcf` of the benchmark's robot, `Params()` (its values are in the manifest;
    `build` takes others), with the integrator and step of the benchmark's first measurement and of
    the data set (RK4, `bipedsym.sim.run.STEP_DT`). The C functions and the networks need no
    parameter values: p is an input of every C function, the networks learnt one robot.
ONNX
    `onnx_model`: the `bipedsym.learn.surrogate.Surrogate.step` of the networks in a models folder,
    in float64 -- inputs M (N, 4) N m and q_prev (N, 7), output q (N, 7) -- from the operators
    Concat, Gather, Sub, Mul, Add, MatMul, Tanh and Div, with each network's normalisation as
    explicit operators (not folded into the weights, so the graph computes what `step` computes);
    the seven networks side by side in block-diagonal weight matrices. Before it is written, it
    is run with onnxruntime on inputs spread over the training ranges and compared with `step`
    (`check_onnx`: within `ONNX_TOLERANCE` of each coordinate's range).
"""

from __future__ import annotations

import json
import tempfile
from importlib import resources
from pathlib import Path
from typing import TypedDict

import casadi as ca
import numpy as np

from bipedsym import __version__, _io
from bipedsym._generated import numpy_model
from bipedsym.model import backends, mjcf
from bipedsym.model.params import Params
from bipedsym.sim.run import STEP_DT

#: The files of an export, in the order they are moved in (the manifest, which vouches for the others, last).
NAMES = ("c", "biped.xml", "surrogate.onnx", "manifest.json")
FORMAT = "bipedsym.export/1"
#: CasADi's code-generator options, all in one place.
CODEGEN: dict[str, bool | str] = {"with_header": True, "casadi_real": "double", "casadi_int": "long long int",
                                  "main": False, "mex": False}
#: The MJCF's integrator and step: the benchmark's first measurement, the data set's default.
MJCF_INTEGRATOR, MJCF_STEP_DT = "RK4", STEP_DT
#: The ONNX model's operator set and IR version: what ONNX 1.12 (2022) and later read.
ONNX_OPSET, ONNX_IR_VERSION = 17, 8
#: Largest difference allowed between the ONNX model and `Surrogate.step`, as a fraction of each coordinate's range.
ONNX_TOLERANCE = 1e-12
#: Inputs `check_onnx` runs the ONNX model on.
ONNX_CHECK_SAMPLES = 512
MOMENTS = numpy_model.MOMENTS


# -- what the generated functions take and give --------------------------------------------------


def generated_manifest() -> dict:
    """generated/manifest.json: the generated functions, their inputs (elements and units) and outputs."""
    return json.loads((resources.files("bipedsym._generated") / "manifest.json").read_text())


def parameters() -> list[dict]:
    """The body parameters in the order of p, each with its unit and meaning as `Params` declares them."""
    out = []
    for name in Params.names():
        _, unit, meaning = Params.declared(name)
        out.append({"name": name, "unit": unit, "meaning": meaning})
    return out


def arguments() -> dict[str, dict]:
    """{input name: its doc, size and elements (name, unit, meaning)}, p's from `Params`."""
    args = generated_manifest()["arguments"]
    return {**args, "p": {**args["p"], "elements": parameters()}}


def function_io(name: str) -> dict:
    """Inputs and outputs of the generated function `name`: names, shapes, units, work sizes."""
    f = backends.casadi_function(name)
    entry = generated_manifest()["functions"][name]
    args = arguments()
    inputs = [{"name": n, "shape": [args[n]["size"]], "elements": [e["name"] for e in args[n]["elements"]],
               "units": [e["unit"] for e in args[n]["elements"]]} for n in f.name_in()]
    rows, cols = f.size_out(0)
    outputs = [{"name": f.name_out(0), "shape": entry["shape"], "unit": entry["unit"],
                "layout": f"dense {rows}x{cols}, column-major" if cols > 1 else
                "one value" if rows == 1 else f"dense, {rows} entries"}]
    work = {"sz_arg": int(f.sz_arg()), "sz_res": int(f.sz_res()), "sz_iw": int(f.sz_iw()), "sz_w": int(f.sz_w())}
    return {"doc": entry["doc"], "inputs": inputs, "outputs": outputs, "work": work}


# -- C ------------------------------------------------------------------------------------------------


def _c_comment(name: str) -> str:
    io = function_io(name)
    args = arguments()
    lines = [
        f"bipedsym: {name} -- {io['doc']}.",
        "",
        f"GENERATED FILE - DO NOT EDIT. Written by `bipedsym export` (bipedsym {__version__}, CasADi "
        f"{ca.__version__})",  # type: ignore[attr-defined]  # casadi's stubs omit __version__, set at import
        f"with CasADi's code generator from the generated function {name}; regenerate with",
        "`bipedsym export --out DIR`. Plain C, needs only <math.h> (link with -lm).",
        "",
        f"  int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);",
        "",
        "arg[i] and res[i] point to dense arrays of casadi_real (double); a matrix is stored column-major,",
        "entry (i, j) of an R x C matrix at [i + j*R]. A null arg[i] counts as zeros, a null res[i] is not",
        f"written. iw and w are work arrays of {name}_SZ_IW and {name}_SZ_W entries (NULL where 0); mem is 0.",
        "Returns 0.",
        "",
        "Inputs:",
    ]
    for i, inp in enumerate(io["inputs"]):
        arg = args[inp["name"]]
        width = max(len(e["name"]) for e in arg["elements"])
        lines.append(f"  arg[{i}] {inp['name']}[{arg['size']}]: {arg['doc'].split(') ', 1)[-1]}")
        for k, e in enumerate(arg["elements"]):
            lines.append(f"      [{k:2d}] {e['name']:<{width}} {e['unit']:<8} {e['meaning']}")
    out = io["outputs"][0]
    lines += ["Output:", f"  res[0] {out['name']}: {out['layout']}; {out['unit']}"]
    body = "\n".join(f" * {line}".rstrip() for line in lines)
    if "*/" in body:  # pragma: no cover - a meaning that would end the comment
        raise ValueError(f"the documentation of {name} contains '*/'")
    return f"/*\n{body}\n */\n"


def c_sources(name: str) -> tuple[str, str]:
    """(NAME.c, NAME.h) of the generated function `name`: CasADi's code with bipedsym's comment on top
    (the calling convention, every input's elements with units), the header with an include guard."""
    function = backends.casadi_function(name)
    with tempfile.TemporaryDirectory(prefix="bipedsym-export-") as tmp:
        generator = ca.CodeGenerator(f"{name}.c", CODEGEN)
        generator.add(function)
        generator.generate(str(Path(tmp)) + "/")
        source = (Path(tmp) / f"{name}.c").read_text()
        header = (Path(tmp) / f"{name}.h").read_text()
    comment = _c_comment(name)
    guard = f"BIPEDSYM_{name.upper()}_H"
    return comment + source, f"{comment}#ifndef {guard}\n#define {guard}\n\n{header}\n#endif /* {guard} */\n"


# -- MJCF -----------------------------------------------------------------------------------------------


def mjcf_file(p: Params) -> str:
    """biped.xml: `bipedsym.model.mjcf.mjcf` of p (RK4, 0.5 ms) under a comment naming its joints."""
    text = mjcf.mjcf(p, MJCF_INTEGRATOR, MJCF_STEP_DT)
    qpos = ", ".join(_from_q(i, s) for i, s in zip(mjcf.QPOS_FROM_Q, mjcf.QPOS_SIGN, strict=True))
    ctrl = ", ".join(_from_q(i, s) for i, s in zip(mjcf.CTRL_FROM_Q, mjcf.CTRL_SIGN, strict=True))
    comment = (f"<!-- bipedsym five-link biped for MuJoCo, written by `bipedsym export` (bipedsym {__version__}); "
               f"the parameters are in manifest.json.\n     The robot moves in the x-z plane. qpos = qvel order: "
               f"{', '.join(mjcf.JOINTS)} = {qpos} of bipedsym's q;\n     ctrl ({', '.join(mjcf.ACTUATORS)}, "
               f"position targets, rad) = {ctrl}. -->")
    return comment + text + "\n"


def _from_q(index: int, sign: float) -> str:
    """'-beta_L' for (3, -1): a MuJoCo joint's or actuator's value in bipedsym's coordinates."""
    return ("-" if sign < 0 else "") + numpy_model.COORDINATES[index]


def _mjcf_entry(p: Params) -> dict:
    units = [e["unit"] for e in arguments()["q"]["elements"]]
    joints = [{"joint": j, "type": "slide" if units[i] == "m" else "hinge", "unit": units[i], "equals": _from_q(i, s)}
              for j, i, s in zip(mjcf.JOINTS, mjcf.QPOS_FROM_Q, mjcf.QPOS_SIGN, strict=True)]
    actuators = [{"actuator": a, "kind": "position", "unit": "rad", "target_of": _from_q(i, s),
                  "kp_N_m_per_rad": mjcf.KP, "kv_N_m_s_per_rad": mjcf.KD}
                 for a, i, s in zip(mjcf.ACTUATORS, mjcf.CTRL_FROM_Q, mjcf.CTRL_SIGN, strict=True)]
    return {"file": "biped.xml", "integrator": MJCF_INTEGRATOR, "timestep_s": MJCF_STEP_DT,
            "plane": "x-z (bipedsym's y is MuJoCo's z)", "coordinates": list(numpy_model.COORDINATES),
            "params": {f["name"]: {"value": getattr(p, f["name"]), "unit": f["unit"]} for f in parameters()},
            "qpos": joints, "qvel": "as qpos, the time derivatives (m/s, rad/s)", "ctrl": actuators,
            "note": "point-mass links with 1e-6 kg m^2 inertias where Params has I = 0; MuJoCo's own contact "
                    "(5 mm spheres at the tips against the floor plane), not bipedsym's spring-damper ground"}


# -- ONNX -------------------------------------------------------------------------------------------------


class _NetworkArrays(TypedDict):
    """One coordinate's network as arrays (`_network_arrays`)."""

    x_offset: np.ndarray
    x_gain: np.ndarray
    x_ymin: float
    W1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: float
    y_offset: float
    y_gain: float
    y_ymin: float
    x_min: np.ndarray
    x_max: np.ndarray
    y_range: float


def _network_arrays(surrogate) -> list[_NetworkArrays]:
    """Per coordinate: the input normaliser (offset, gain, ymin), W1, b1, w2, b2, the output normaliser."""
    from bipedsym.learn.mlp_layout import MLPLayout
    from bipedsym.model.equations import COORDINATES  # torch-free (networks.py imports torch)

    out: list[_NetworkArrays] = []
    for c in COORDINATES:
        net = surrogate.networks[c]
        # a loaded network's saved vector (`SavedNetwork.theta`: no torch); a trained one's parameters
        theta = np.asarray(net.theta, float) if hasattr(net, "theta") else \
            np.concatenate([t.detach().numpy().ravel() for t in net.model_.parameters()])
        W1, b1, w2, b2 = MLPLayout(net.n_features_in_, int(net.n_hidden)).split(theta)
        xs, ys = net.x_scaler_, net.y_scaler_
        out.append({"x_offset": np.asarray(xs.offset_, float), "x_gain": np.asarray(xs.gain_, float),
                    "x_ymin": float(xs.ymin), "W1": np.asarray(W1, float), "b1": np.asarray(b1, float),
                    "w2": np.asarray(w2, float), "b2": float(b2), "y_offset": float(ys.offset_[0]),
                    "y_gain": float(ys.gain_[0]), "y_ymin": float(ys.ymin),
                    "x_min": np.asarray(xs.xmin_, float), "x_max": np.asarray(xs.xmax_, float),
                    "y_range": float(ys.xmax_[0] - ys.xmin_[0])})
    return out


def onnx_model(surrogate):
    """The seven networks' one-step model as an `onnx.ModelProto`: M (N, 4), q_prev (N, 7) -> q (N, 7),
    float64, what `Surrogate.step` computes (see the module docstring)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from bipedsym.model.equations import COORDINATES  # torch-free (networks.py imports torch)

    nets = _network_arrays(surrogate)
    n, h = len(nets), nets[0]["W1"].shape[0]
    # Network j reads columns [M_L1, M_R1, M_L2, M_R2, q_prev_j] of [M, q_prev] (N, 4 + 7).
    index = np.array([k for j in range(n) for k in (0, 1, 2, 3, 4 + j)], dtype=np.int64)
    W1 = np.zeros((5 * n, h * n))
    W2 = np.zeros((h * n, n))
    for j, w in enumerate(nets):
        W1[5 * j:5 * j + 5, h * j:h * j + h] = w["W1"].T
        W2[h * j:h * j + h, j] = w["w2"]
    constants = {
        "gather_index": index,
        "x_offset": np.concatenate([w["x_offset"] for w in nets]),
        "x_gain": np.concatenate([w["x_gain"] for w in nets]),
        "x_ymin": np.repeat([w["x_ymin"] for w in nets], 5),
        "W1": W1, "b1": np.concatenate([w["b1"] for w in nets]),
        "W2": W2, "b2": np.array([w["b2"] for w in nets]),
        "y_ymin": np.array([w["y_ymin"] for w in nets]),
        "y_gain": np.array([w["y_gain"] for w in nets]),
        "y_offset": np.array([w["y_offset"] for w in nets]),
    }
    node = helper.make_node
    nodes = [
        node("Concat", ["M", "q_prev"], ["inputs"], axis=1, name="inputs"),  # (N, 11)
        node("Gather", ["inputs", "gather_index"], ["x"], axis=1, name="each_networks_inputs"),  # (N, 35)
        # MapMinMax.transform: (x - offset) * gain + ymin, per network and input
        node("Sub", ["x", "x_offset"], ["x_shifted"], name="normalise_sub"),
        node("Mul", ["x_shifted", "x_gain"], ["x_scaled"], name="normalise_mul"),
        node("Add", ["x_scaled", "x_ymin"], ["x_n"], name="normalise_add"),
        # the hidden layers side by side: tanh(W1 x + b1)
        node("MatMul", ["x_n", "W1"], ["hidden_in"], name="hidden_matmul"),
        node("Add", ["hidden_in", "b1"], ["hidden_pre"], name="hidden_bias"),
        node("Tanh", ["hidden_pre"], ["hidden"], name="hidden_tanh"),
        # the linear outputs: w2 . a + b2
        node("MatMul", ["hidden", "W2"], ["out_in"], name="output_matmul"),
        node("Add", ["out_in", "b2"], ["y_n"], name="output_bias"),
        # MapMinMax.inverse_transform: (y - ymin) / gain + offset
        node("Sub", ["y_n", "y_ymin"], ["y_shifted"], name="denormalise_sub"),
        node("Div", ["y_shifted", "y_gain"], ["y_scaled"], name="denormalise_div"),
        node("Add", ["y_scaled", "y_offset"], ["q"], name="denormalise_add"),
    ]
    f64 = TensorProto.DOUBLE
    graph = helper.make_graph(
        nodes, "surrogate_step",
        [helper.make_tensor_value_info("M", f64, ["N", 4]), helper.make_tensor_value_info("q_prev", f64, ["N", 7])],
        [helper.make_tensor_value_info("q", f64, ["N", 7])],
        initializer=[numpy_helper.from_array(v, name=k) for k, v in constants.items()],
        doc_string=("One step of the seven NARX networks: q[k] from the joint moments M[k] "
                    f"[{', '.join(MOMENTS)}] (N m) and the previous coordinates q[k-1] [{', '.join(COORDINATES)}] "
                    f"(m, m, rad, ...). Network j (5-{h}-1, tanh) sees M and q_prev[:, j] only."),
    )
    model = helper.make_model(graph, producer_name="bipedsym", producer_version=__version__,
                              opset_imports=[helper.make_opsetid("", ONNX_OPSET)], ir_version=ONNX_IR_VERSION,
                              doc_string="bipedsym's trained one-step model (bipedsym.learn.surrogate.Surrogate.step)")
    meta = {"coordinates": ",".join(COORDINATES), "moments": ",".join(MOMENTS), "hidden": str(h),
            "sample_dt_s": repr(surrogate.meta.get("sample_dt"))}
    if surrogate.meta.get("run_id") is not None:
        meta["run_id"] = str(surrogate.meta["run_id"])
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model, full_check=True)
    return model


def onnx_check_inputs(surrogate, n: int = 512, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(M (n, 4), q_prev (n, 7)) spread uniformly over 1.25 times the networks' training ranges."""
    nets = _network_arrays(surrogate)
    lo_m = np.min([w["x_min"][:4] for w in nets], axis=0)
    hi_m = np.max([w["x_max"][:4] for w in nets], axis=0)
    lo_q = np.array([w["x_min"][4] for w in nets])
    hi_q = np.array([w["x_max"][4] for w in nets])

    def spread(lo, hi, size):
        mid, half = (lo + hi) / 2, 0.625 * (hi - lo)
        return rng.uniform(mid - half, mid + half, size=(size, len(lo)))

    rng = np.random.default_rng(seed)
    return spread(lo_m, hi_m, n), spread(lo_q, hi_q, n)


def run_onnx(model_bytes: bytes, M, q_prev) -> np.ndarray:
    """q (N, 7) of the ONNX model on M (N, 4) and q_prev (N, 7), by onnxruntime on one CPU thread."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = ort.InferenceSession(model_bytes, options, providers=["CPUExecutionProvider"])
    return session.run(["q"], {"M": np.ascontiguousarray(M, dtype=np.float64),
                               "q_prev": np.ascontiguousarray(q_prev, dtype=np.float64)})[0]


def check_onnx(model_bytes: bytes, surrogate, n: int = ONNX_CHECK_SAMPLES) -> float:
    """Largest |ONNX - Surrogate.step| over `onnx_check_inputs`, as a fraction of each coordinate's
    training range; a RuntimeError when it exceeds `ONNX_TOLERANCE`."""
    M, q_prev = onnx_check_inputs(surrogate, n)
    span = np.array([w["y_range"] for w in _network_arrays(surrogate)])
    error = float(np.max(np.abs(run_onnx(model_bytes, M, q_prev) - surrogate.step(M, q_prev)) / span))
    if not error <= ONNX_TOLERANCE:
        raise RuntimeError(f"the ONNX model differs from Surrogate.step by {error:.3g} of a coordinate's range "
                           f"(allowed {ONNX_TOLERANCE:g}); this is a bug in bipedsym.pipeline.export")
    return error


def _onnx_entry(surrogate, error: float, models: Path | None) -> dict:
    from bipedsym.model.equations import COORDINATES  # torch-free (networks.py imports torch)

    coords = arguments()["q"]["elements"]
    return {"file": "surrogate.onnx", "opset": ONNX_OPSET, "ir_version": ONNX_IR_VERSION, "dtype": "float64",
            "inputs": [{"name": "M", "shape": ["N", 4], "elements": list(MOMENTS), "units": ["N m"] * 4,
                        "meaning": "joint moments at sample k"},
                       {"name": "q_prev", "shape": ["N", 7], "elements": list(COORDINATES),
                        "units": [e["unit"] for e in coords], "meaning": "coordinates at sample k-1"}],
            "outputs": [{"name": "q", "shape": ["N", 7], "elements": list(COORDINATES),
                         "units": [e["unit"] for e in coords], "meaning": "predicted coordinates at sample k"}],
            "networks": {"hidden": int(surrogate.networks[COORDINATES[0]].n_hidden),
                         "sample_dt_s": surrogate.meta.get("sample_dt"), "run_id": surrogate.meta.get("run_id"),
                         "files_sha256": None if models is None else {
                             f.name: _io.file_sha256(f) for f in sorted(Path(models).iterdir())
                             if f.name == "surrogate.json" or f.suffix == ".npz"}},
            "checked": {"against": "bipedsym.learn.surrogate.Surrogate.step", "by": "onnxruntime",
                        "samples": ONNX_CHECK_SAMPLES, "max_error_of_range": error, "tolerance": ONNX_TOLERANCE}}


# -- the whole folder -----------------------------------------------------------------------------------


def build(p: Params | None = None, surrogate=None, models: str | Path | None = None) -> dict[str, bytes]:
    """{relative path: bytes} of every file of an export, manifest.json last: the robot `p` (default
    `Params()`) in biped.xml; the `Surrogate` (None: no ONNX) loaded from the folder `models`, whose
    files' SHA-256 the manifest records."""
    p = Params() if p is None else p
    files: dict[str, bytes] = {}
    functions = {}
    for name in backends.FUNCTIONS:
        source, header = c_sources(name)
        files[f"c/{name}.c"], files[f"c/{name}.h"] = source.encode(), header.encode()
        functions[name] = {"source": f"c/{name}.c", "header": f"c/{name}.h", **function_io(name)}
    files["biped.xml"] = mjcf_file(p).encode()
    onnx_entry = None
    if surrogate is not None:
        data = onnx_model(surrogate).SerializeToString()
        onnx_entry = _onnx_entry(surrogate, check_onnx(data, surrogate), None if models is None else Path(models))
        files["surrogate.onnx"] = data
    generated = generated_manifest()
    manifest = {
        "format": FORMAT,
        "written_by": f"bipedsym export (bipedsym {__version__})",
        "versions": {"bipedsym": __version__, "casadi": ca.__version__,  # type: ignore[attr-defined]  # casadi's stubs omit __version__
                     "generated_from": generated["inputs_sha256"]},
        "parameters": parameters(),
        "arguments": arguments(),
        "c": {"codegen_options": CODEGEN, "layout": "one source and one header per function; dense arrays of "
              "double, matrices column-major", "functions": functions},
        "base_parameters": [{"name": n, "unit": u} for n, u in
                            zip(generated["base_parameters"], generated["base_parameter_units"], strict=True)],
        "mjcf": _mjcf_entry(p),
        "onnx": onnx_entry,
        "files": {rel: _io.sha256(data) for rel, data in sorted(files.items())},
    }
    files["manifest.json"] = _io.json_bytes(manifest)
    return files


def write(out: str | Path, p: Params | None = None, surrogate=None, models: str | Path | None = None) -> dict:
    """Write the export (`build`) into the folder `out` as a whole; returns a summary (folder, files,
    the manifest's ONNX entry)."""
    out = Path(out)
    files = build(p, surrogate, models)
    with _io.result_set(out, NAMES, tag="export") as stage:
        for rel, data in files.items():
            _io.write_bytes(stage / rel, data)
    manifest = json.loads(files["manifest.json"])
    return {"out": str(out), "files": list(files), "onnx": manifest["onnx"]}


def report(result: dict) -> str:
    """The summary of `write` in a few lines."""
    files = result["files"]
    n_c = sum(f.startswith("c/") and f.endswith(".c") for f in files)
    lines = [f"{result['out']}: {n_c} C functions (c/*.c, c/*.h), biped.xml (MuJoCo)"
             + (", surrogate.onnx" if "surrogate.onnx" in files else "") + ", manifest.json"]
    if result["onnx"] is not None:
        lines.append(f"ONNX checked against Surrogate.step with onnxruntime: largest difference "
                     f"{result['onnx']['checked']['max_error_of_range']:.2g} of a coordinate's range")
    return "\n".join(lines)

