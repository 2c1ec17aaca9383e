"""`bipedsym export`: the model, the robot and the networks in the formats other tools load.

One folder, written as a whole (`bipedsym._io.result_set`: none of its files changes unless all
were written; other files in the folder are left alone)::

    OUT/
      c/NAME.c, c/NAME.h   every generated function (`bipedsym.model.backends.FUNCTIONS`) in C
      biped.xml            the robot for MuJoCo (MJCF): servos and torque motors, RK4 at 0.5 ms
      surrogate.onnx       the seven trained networks as one ONNX model (only with --models results/models)
      models/<name>/       with --models, each model given (`model_name`: surrogate, state_model[_causal],
        <name>.f64.onnx    rollout_model, neural_sim, identified_physics, physics[_causal], grey_box[_causal]):
        <name>.f32.onnx    its step as ONNX in float64 and float32 (not for the physics and grey box),
        c/bipedsym_<name>_step.c, .h   and as C (CasADi's code generator, symbols prefixed)
      manifest.json        every file with its SHA-256; every input and output with shape and unit

C
    CasADi's code generator (options in `CODEGEN`) run on the serialized functions bipedsym loads
    (`bipedsym.model.backends.casadi_function`), one source and one header per function, so that a
    user takes only the functions they need; each pair compiles on its own (plain C, <math.h>) and
    all of them link together (every symbol is prefixed by its function's name). The header begins
    with the calling convention and every input's elements in order, with units: the parameter
    vector p is `bipedsym.Params.as_array()`, l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2.
MJCF
    `bipedsym.model.mjcf.mjcf` of the robot `p` (`bipedsym export`: the settings' [params]; the values
    are in the manifest), with the torque motors beside the benchmark's servos and the contact matched
    to bipedsym's default ground, with the integrator and step of the benchmark's first measurement
    and of the data set (RK4, `bipedsym.sim.run.STEP_DT`). The C functions and the networks need no
    parameter values: p is an input of every C function, the networks learnt one robot.
ONNX
    `onnx_model`: the `bipedsym.learn.surrogate.Surrogate.step` of the networks in a models folder,
    in float64 -- inputs M (N, 4) N m and q_prev (N, 7), output q (N, 7) -- from the operators
    Concat, Gather, Sub, Mul, Add, MatMul, Tanh and Div, with each network's normalisation as
    explicit operators (not folded into the weights, so the graph computes what `step` computes);
    the seven networks side by side in block-diagonal weight matrices. Before it is written, it
    is run with onnxruntime on inputs spread over the training ranges and compared with `step`
    (`check_onnx`: within `ONNX_TOLERANCE` of each coordinate's range).
Every trained model (`load_model`: the folders `make train` and `make neural` write, a saved physics
or grey box, results/identified.json)
    `model_step`: the model's step as a CasADi function named bipedsym_<name>_step -- its
    `to_casadi()` (named inputs q_km1, qd_km1, M_k, ..., outputs q_k, qd_k), for the neural simulator
    neural_outputs of its network on neural_inputs (x, contact, command, windows, p, cp -> x_next,
    contact_next, F_mean, M_mean, info) -- and the model's own step on check inputs: rows of a short
    walk of the model's robot (`check_rows`, `CHECK_WALK`), each signal moved by up to a tenth of its
    spread, half of them `CHECK_SHIFT` m along x. ONNX (`model_onnx`): the analytic parts
    (kinematics, contact geometry, the state update) translated from CasADi SX by
    `bipedsym.pipeline.onnx_graph`, the network as MatMul/Add/Tanh (Relu for the neural simulator) on
    (N, k) tensors, every tensor of one dtype; checked with onnxruntime against the model's own step
    (`check_model_onnx`: `step_error` within `MODEL_TOLERANCE` of the range of each output's
    increment, beyond the dtype's rounding; the neural simulator in float32 also against its compiled
    step). The physics and the grey box are C only (`NO_ONNX_PHYSICS`: ONNX has no linear solve, and
    the RK4 step written out is too large). C (`model_c_sources`): CasADi's code of the step's
    function, CodeGenerator's ``prefix``
    the function's name, so every model's C links with every other.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Sequence
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, TypedDict

import casadi as ca
import numpy as np

from bipedsym import __version__, _io
from bipedsym._generated import numpy_model
from bipedsym.model import backends, mjcf
from bipedsym.model.equations import N_PARAMS
from bipedsym.model.ops import cholesky_solve
from bipedsym.model.params import Params
from bipedsym.sim import compiled
from bipedsym.sim.ground import WINDOW, ContactParams
from bipedsym.sim.run import SAMPLE_DT, STEP_DT
from bipedsym.sim.vector_field import (
    ANCHOR,
    COMMAND,
    COMMAND_FIELDS,
    JOINTS,
    LIMIT_BOUND,
    N_COMMAND,
    N_CONTACT,
    N_FORCES,
    N_INFO,
    N_JOINTS,
    N_Q,
    N_STATE,
    N_WINDOWS,
    PENETRATION,
    QD,
    SLIDING,
    TIP_X,
    TOUCHING,
    WINDOWS,
    Q,
)

#: The files of an export, in the order they are moved in (the manifest, which vouches for the others, last).
NAMES = ("c", "biped.xml", "surrogate.onnx", "models", "manifest.json")
FORMAT = "bipedsym.export/1"
#: CasADi's code-generator options, all in one place.
CODEGEN: dict[str, bool | str] = {"with_header": True, "casadi_real": "double", "casadi_int": "long long int",
                                  "main": False, "mex": False}
#: Every exported C function's name begins with it (``bipedsym_rhs``, ``bipedsym_rhs_work``, ...), so that
#: the functions link beside a user's own ``rhs`` or ``energy``.
C_PREFIX = "bipedsym_"
#: The exported sample's integration: the data set's (`bipedsym.simulate`'s defaults).
SAMPLE_INTEGRATOR, SUBSTEPS = "rk4", round(SAMPLE_DT / STEP_DT)
N_CP = compiled.N_CP
#: The MJCF's integrator and step: the benchmark's first measurement, the data set's default.
MJCF_INTEGRATOR, MJCF_STEP_DT = "RK4", STEP_DT
#: The ONNX model's operator set and IR version: what ONNX 1.12 (2022) and later read.
ONNX_OPSET, ONNX_IR_VERSION = 17, 8
#: Largest difference allowed between the ONNX model and `Surrogate.step`, as a fraction of each coordinate's range.
ONNX_TOLERANCE = 1e-12
#: Inputs `check_onnx` runs the ONNX model on.
ONNX_CHECK_SAMPLES = 512
MOMENTS = numpy_model.MOMENTS
#: The tips in the order of the simulator's layouts (side 0, side 1: `bipedsym.sim.vector_field`).
SIDES = ("L", "R")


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


def _base_arguments() -> dict[str, dict]:
    args = generated_manifest()["arguments"]
    return {**args, "p": {**args["p"], "elements": parameters()}}


def arguments() -> dict[str, dict]:
    """{input or output name: its doc, size and elements (name, unit, meaning)}: the generated
    functions' inputs (p's from `Params`), then the sample's inputs and outputs."""
    return {**_base_arguments(), **_sample_arguments()}


def function_io(name: str) -> dict:
    """Inputs and outputs of the exported function `name` (`C_FUNCTIONS`): names, shapes, units, work sizes."""
    f = exported_function(name)
    entry = _function_entry(name)
    args = arguments()
    inputs = [{"name": n, "shape": [args[n]["size"]], "elements": [e["name"] for e in args[n]["elements"]],
               "units": [e["unit"] for e in args[n]["elements"]]} for n in f.name_in()]
    outputs = []
    for i in range(f.n_out()):
        rows, cols = f.size_out(i)
        out = entry["outputs"][i] if "outputs" in entry else {"shape": entry["shape"], "unit": entry["unit"]}
        outputs.append({"name": f.name_out(i), "shape": out["shape"], "unit": out["unit"],
                        "layout": f"dense {rows}x{cols}, column-major" if cols > 1 else
                        "one value" if rows == 1 else f"dense, {rows} entries"})
    work = {"sz_arg": int(f.sz_arg()), "sz_res": int(f.sz_res()), "sz_iw": int(f.sz_iw()), "sz_w": int(f.sz_w())}
    return {"doc": entry["doc"], "symbol": f.name(), "inputs": inputs, "outputs": outputs, "work": work}


# -- the functions beyond generated/: forward dynamics and the simulator's sample -----------------------


def forward_dynamics() -> ca.Function:
    """``forward_dynamics(q, qd, M, F, p) -> qdd``: q'' solving A(q) q'' = b(q, q', M, F), the generated
    `mass_matrix` and `rhs` with A solved as the simulator solves it (`bipedsym.model.ops.cholesky_solve`,
    straight-line code: A is symmetric positive definite)."""
    mass, rhs = backends.casadi_function("mass_matrix"), backends.casadi_function("rhs")
    q, qd, M, F, p = (ca.SX.sym(n, k) for n, k in (("q", N_Q), ("qd", N_Q), ("M", N_JOINTS), ("F", N_FORCES),
                                                     ("p", N_PARAMS)))
    qdd = cholesky_solve(mass(q, p), rhs(q, qd, M, F, p))
    return ca.Function(C_PREFIX + "forward_dynamics", [q, qd, M, F, p], [qdd], ["q", "qd", "M", "F", "p"], ["qdd"])


def sample() -> ca.Function:
    """``sample(x, contact, command, windows, p, cp) -> (x_next, contact_next, F_mean, M_mean, info)``:
    one sample period of `bipedsym.simulate` (`SAMPLE_DT`: `SUBSTEPS` RK4 steps of `STEP_DT`, the
    contact law and the PD law included), the very function the compiled loop runs
    (`bipedsym.sim.compiled.sample_function`)."""
    return compiled.sample_function(SUBSTEPS, SAMPLE_INTEGRATOR, STEP_DT, name=C_PREFIX + "sample")


def _sample_arguments() -> dict[str, dict]:
    """The sample's inputs and outputs beyond `arguments`, element by element (the layouts of
    `bipedsym.sim.vector_field`)."""
    args = _base_arguments()
    state: list[dict | None] = [None] * N_STATE
    state[Q], state[QD] = args["q"]["elements"], args["qd"]["elements"]
    contact: list[dict | None] = [None] * N_CONTACT
    command: list[dict | None] = [None] * N_COMMAND
    windows: list[dict | None] = [None] * N_WINDOWS
    info: list[dict | None] = [None] * N_INFO
    for k, side in enumerate(SIDES):
        contact[TOUCHING[k]] = {"name": f"touching_{side}", "unit": "1",
                                "meaning": f"1 while the {side} tip touches, else 0"}
        contact[ANCHOR[k]] = [{"name": f"anchor_{xy}{side}", "unit": "m",
                               "meaning": f"{xy} of the {side} tip's friction anchor"} for xy in ("x", "y")]
        windows[WINDOWS[k]] = [{"name": f"{side}_{xy}{i}", "unit": "m",
                                "meaning": f"{xy} of the {side} tip's terrain point {i}"}
                               for i in range(WINDOW) for xy in ("x", "y")]  # x and y point by point
        info[PENETRATION[k]] = {"name": f"penetration_{side}", "unit": "m",
                                "meaning": f"deepest penetration of the {side} tip"}
        info[SLIDING[k]] = {"name": f"sliding_{side}", "unit": "1", "meaning": f"1 if the {side} tip slid"}
        info[TIP_X[k]] = {"name": f"tip_x{side}", "unit": "m", "meaning": f"x of the {side} tip at the end"}
    joints = [e["name"] for e in args["q"]["elements"][JOINTS]]
    units = {"target": "rad", "kp": "N m/rad", "kd": "N m s/rad", "feedforward": "N m", "limit": "N m"}
    meaning = {"target": "PD target of", "kp": "PD stiffness of", "kd": "PD damping of",
               "feedforward": "moment added to the PD law at",
               "limit": f"largest |moment| ({LIMIT_BOUND:g}: none) at"}
    for field in COMMAND_FIELDS:
        command[COMMAND[field]] = [{"name": f"{field}_{j}", "unit": units[field], "meaning": f"{meaning[field]} {j}"}
                                   for j in joints]
    cp = [{"name": n, "unit": ContactParams.declared(n)[1], "meaning": ContactParams.declared(n)[2]}
          for n in ContactParams.names()]

    def arg(doc, elements):
        assert all(e is not None for e in elements), doc  # every entry of the layout is named
        return {"doc": doc, "size": len(elements), "elements": elements}

    return {"x": arg(f"({N_STATE},) the state [q, qd], m, rad, m/s, rad/s", state),
            "contact": arg(f"({N_CONTACT},) the contact state, per tip [touching, anchor x, anchor y]", contact),
            "command": arg(f"({N_COMMAND},) the joint command [target, kp, kd, feedforward, limit] x "
                           f"[beta_L, beta_R, gamma_L, gamma_R]: moments are the PD law, clipped to limit", command),
            "windows": arg(f"({N_WINDOWS},) per tip the {WINDOW} terrain points from Terrain.window_start(x "
                           f"of the tip), x and y point by point, the segment under the tip second (the "
                           f"simulator moves the window as the tip moves)", windows),
            "cp": arg(f"({N_CP},) the ground's constants, `bipedsym.sim.ground.ContactParams.as_array()`", cp),
            "x_next": arg(f"({N_STATE},) the state at the sample's end", state),
            "contact_next": arg(f"({N_CONTACT},) the contact state at the sample's end", contact),
            "F_mean": arg(f"({N_FORCES},) the tip forces, mean over the sample, N", args["F"]["elements"]),
            "M_mean": arg(f"({N_JOINTS},) the joint moments, mean over the sample, N m", args["M"]["elements"]),
            "info": arg(f"({N_INFO},) what the sample reports", info)}


#: What the manifest says of the functions beyond generated/'s.
_EXTRA_ENTRIES = {
    "forward_dynamics": {"doc": "q'' solving A(q) q'' = b(q, q', M, F), shape (..., 7), m/s^2 and rad/s^2",
                         "outputs": [{"shape": [N_Q], "unit": "m/s^2 in the rows of x0, y0; rad/s^2 in the rows "
                                                             "of the angles"}]},
    "sample": {"doc": f"one {SAMPLE_DT * 1e3:g} ms sample of bipedsym.simulate ({SUBSTEPS} RK4 steps of "
                      f"{STEP_DT * 1e3:g} ms, the compliant ground, the PD law): the data set's simulator",
               "outputs": [{"shape": [n], "unit": u} for n, u in
                           ((N_STATE, "m, rad, m/s, rad/s"), (N_CONTACT, "1 and m"), (N_FORCES, "N"),
                            (N_JOINTS, "N m"), (N_INFO, "m and 1"))]},
}
#: Every function the C export writes: generated/'s, then forward dynamics and the sample.
C_FUNCTIONS = (*backends.FUNCTIONS, *_EXTRA_ENTRIES)


def _function_entry(name: str) -> dict:
    if name in _EXTRA_ENTRIES:
        return _EXTRA_ENTRIES[name]
    return generated_manifest()["functions"][name]


@cache
def exported_function(name: str) -> ca.Function:
    """The CasADi function `name` of `C_FUNCTIONS` as the C export writes it, its symbol prefixed
    (``bipedsym_rhs``): a generated function re-wrapped under the new name (the same operations, in
    the same order), or `forward_dynamics` / `sample`."""
    if name == "forward_dynamics":
        return forward_dynamics()
    if name == "sample":
        return sample()
    if name not in backends.FUNCTIONS:
        raise ValueError(f"no exported function {name!r}; expected one of {', '.join(C_FUNCTIONS)}")
    f = backends.casadi_function(name)
    args = f.sx_in()
    return ca.Function(C_PREFIX + name, args, f.call(args), f.name_in(), f.name_out())


# -- C ------------------------------------------------------------------------------------------------


def _c_comment(name: str) -> str:
    io = function_io(name)
    args = arguments()
    symbol = io["symbol"]
    origin = (f"the generated function {name}" if name in backends.FUNCTIONS else
              f"bipedsym.pipeline.export.{name}()")
    lines = [
        f"bipedsym: {symbol} -- {io['doc']}.",
        "",
        f"GENERATED FILE - DO NOT EDIT. Written by `bipedsym export` (bipedsym {__version__}, CasADi "
        f"{ca.__version__})",  # type: ignore[attr-defined]  # casadi's stubs omit __version__, set at import
        f"with CasADi's code generator from {origin}; regenerate with",
        "`bipedsym export --out DIR`. Plain C, needs only <math.h> (link with -lm).",
        "",
        f"  int {symbol}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);",
        "",
        "arg[i] and res[i] point to dense arrays of casadi_real (double); a matrix is stored column-major,",
        "entry (i, j) of an R x C matrix at [i + j*R]. A null arg[i] counts as zeros, a null res[i] is not",
        f"written. arg and res hold {symbol}_SZ_ARG and {symbol}_SZ_RES pointers (the entries past the",
        "inputs and outputs are the function's own work space); iw and w are work arrays of",
        f"{symbol}_SZ_IW and {symbol}_SZ_W entries (NULL where 0); mem is 0. Returns 0.",
        "",
        "Inputs:",
    ]

    def elements(arg) -> list[str]:
        width = max(len(e["name"]) for e in arg["elements"])
        return [f"      [{k:2d}] {e['name']:<{width}} {e['unit']:<9} {e['meaning']}"
                for k, e in enumerate(arg["elements"])]

    for i, inp in enumerate(io["inputs"]):
        arg = args[inp["name"]]
        lines.append(f"  arg[{i}] {inp['name']}[{arg['size']}]: {arg['doc'].split(') ', 1)[-1]}")
        lines += elements(arg)
    lines.append("Outputs:" if len(io["outputs"]) > 1 else "Output:")
    for i, out in enumerate(io["outputs"]):
        lines.append(f"  res[{i}] {out['name']}: {out['layout']}; {out['unit']}")
        if len(io["outputs"]) > 1 and out["name"] in args:
            lines += elements(args[out["name"]])
    body = "\n".join(f" * {line}".rstrip() for line in lines)
    if "*/" in body:  # pragma: no cover - a meaning that would end the comment
        raise ValueError(f"the documentation of {name} contains '*/'")
    return f"/*\n{body}\n */\n"


def c_sources(name: str) -> tuple[str, str]:
    """(NAME.c, NAME.h) of the exported function `name` (`C_FUNCTIONS`): CasADi's code, symbols
    prefixed (`C_PREFIX`), with bipedsym's comment on top (the calling convention, every input's
    elements with units), the header with an include guard."""
    function = exported_function(name)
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


def mjcf_file(p: Params, cp: ContactParams | None = None) -> str:
    """biped.xml: `bipedsym.model.mjcf.mjcf` of p (RK4, 0.5 ms) with the torque motors and the contact
    matched to bipedsym's ground `cp` (default `ContactParams()`), under a comment naming its joints and
    actuators."""
    text = mjcf.mjcf(p, MJCF_INTEGRATOR, MJCF_STEP_DT, motors=True, contact=ContactParams() if cp is None else cp)
    qpos = ", ".join(_from_q(i, s) for i, s in zip(mjcf.QPOS_FROM_Q, mjcf.QPOS_SIGN, strict=True))
    ctrl = ", ".join(_from_q(i, s) for i, s in zip(mjcf.CTRL_FROM_Q, mjcf.CTRL_SIGN, strict=True))
    comment = (f"<!-- bipedsym five-link biped for MuJoCo, written by `bipedsym export` (bipedsym {__version__}); "
               f"the parameters are in manifest.json.\n     The robot moves in the x-z plane. qpos = qvel order: "
               f"{', '.join(mjcf.JOINTS)} = {qpos} of bipedsym's q;\n     ctrl: {', '.join(mjcf.SERVOS)} "
               f"(position targets, rad) = {ctrl}; {', '.join(mjcf.MOTORS)} (N m) = {', '.join(MOMENTS)}, the "
               f"paper's moments\n     (switch the servos off with opt.disableactuator = "
               f"{1 << mjcf.SERVO_GROUP} to drive the motors alone). -->\n")
    return comment + text


def _from_q(index: int, sign: float) -> str:
    """'-beta_L' for (3, -1): a MuJoCo joint's or actuator's value in bipedsym's coordinates."""
    return ("-" if sign < 0 else "") + numpy_model.COORDINATES[index]


def _mjcf_entry(p: Params, cp: ContactParams | None = None) -> dict:
    units = [e["unit"] for e in arguments()["q"]["elements"]]
    joints = [{"joint": j, "type": "slide" if units[i] == "m" else "hinge", "unit": units[i], "equals": _from_q(i, s)}
              for j, i, s in zip(mjcf.JOINTS, mjcf.QPOS_FROM_Q, mjcf.QPOS_SIGN, strict=True)]
    actuators = [{"actuator": n, "joint": j, "kind": "position", "group": mjcf.SERVO_GROUP, "unit": "rad",
                  "target_of": _from_q(i, s), "kp_N_m_per_rad": mjcf.KP, "kv_N_m_s_per_rad": mjcf.KD}
                 for n, j, i, s in zip(mjcf.SERVOS, mjcf.ACTUATORS, mjcf.CTRL_FROM_Q, mjcf.CTRL_SIGN, strict=True)]
    actuators += [{"actuator": n, "joint": j, "kind": "motor", "group": mjcf.MOTOR_GROUP, "unit": "N m",
                   "moment": m, "gear": s}
                  for n, j, m, s in zip(mjcf.MOTORS, mjcf.ACTUATORS, MOMENTS, mjcf.CTRL_SIGN, strict=True)]
    cp = ContactParams() if cp is None else cp
    return {"file": "biped.xml", "integrator": MJCF_INTEGRATOR, "timestep_s": MJCF_STEP_DT,
            "plane": "x-z (bipedsym's y is MuJoCo's z)", "coordinates": list(numpy_model.COORDINATES),
            "params": {f["name"]: {"value": getattr(p, f["name"]), "unit": f["unit"]} for f in parameters()},
            "qpos": joints, "qvel": "as qpos, the time derivatives (m/s, rad/s)", "ctrl": actuators,
            "sites": list(mjcf.SITES), "keyframes": list(mjcf.KEYFRAMES),
            "contact": {"matched_to": {n: getattr(cp, n) for n in cp.names()},
                        "tip_radius_m": mjcf.MATCHED_TIP_RADIUS, "floor_below_z0_m": mjcf.MATCHED_TIP_RADIUS},
            "note": "point-mass links with 1e-6 kg m^2 inertias where Params has I = 0; visual geoms weigh nothing; "
                    "MuJoCo's soft contact set to bipedsym's spring-damper ground "
                    "(bipedsym.model.mjcf.contact_constants; the floor a tip sphere's radius low); MuJoCo's XML "
                    "writer keeps 6 significant digits"}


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


def onnx_model(surrogate, dtype: str = "float64"):
    """The seven networks' one-step model as an `onnx.ModelProto`: M (N, 4), q_prev (N, 7) -> q (N, 7),
    float64 (or `dtype` "float32": every tensor but the gather index), what `Surrogate.step` computes
    (see the module docstring)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from bipedsym.model.equations import COORDINATES  # torch-free (networks.py imports torch)

    if dtype not in ("float32", "float64"):
        raise ValueError(f"dtype == {dtype!r}, must be 'float32' or 'float64'")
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
    f64 = TensorProto.DOUBLE if dtype == "float64" else TensorProto.FLOAT
    constants = {k: v if k == "gather_index" else v.astype(dtype) for k, v in constants.items()}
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


# -- every trained model: ONNX (float32, float64) and C of its step -----------------------------------

#: The folder of each exported model: OUT/models/<name>/.
MODELS_DIR = "models"
#: Largest difference allowed between a model's ONNX and its own step (`step_error`: beyond
#: `ROUNDING_SPACINGS` of the dtype's spacing at the value, as a fraction of the range of each output's
#: increment over the check's inputs), by the ONNX model's dtype. The manifest records what each export gives.
MODEL_TOLERANCE = {"float64": 1e-12, "float32": 1e-3}
#: What an output may differ by beyond its tolerance, in spacings of its dtype at its value: the step rounds
#: its inputs and, in a few operations (q_km1 + dt qd_km1 + d), its outputs to the dtype, which no
#: translation avoids (float32's spacing is 3.8e-6 m at 50 m). An error within it is not seen: the
#: manifest records the allowance as a fraction of the increment range (`allowance_of_range`), which for
#: float32 x0 at 50 m is far above `MODEL_TOLERANCE` (docs/export.md).
ROUNDING_SPACINGS = 4
#: Rows of the check: samples of a short walk of the model's robot (`check_rows`), half of them moved
#: `CHECK_SHIFT` m along x.
MODEL_CHECK_SAMPLES = 512
#: The walk the checks' inputs come from: seconds, flat metres before the rough ground, its roughness (m).
CHECK_WALK = {"duration": 6.0, "flat_until": 0.5, "amplitude": 0.02}
#: How far along x (m) the check's second half of rows lies (x0, the terrain, the tips' anchors and windows
#: moved): as far as the data sets' walks go (about 53 m in 60 s), where a float32 position is coarsest.
CHECK_SHIFT = 50.0
#: Why the physics and the grey box have no ONNX (the size of the physics' step written out:
#: scripts/export_numbers.py, results/export_numbers.md, docs/export.md).
NO_ONNX_PHYSICS = ("C only: ONNX has no linear-solve operator, and the RK4 step written out in scalar operations "
                   "(substeps x 4 stages, each with a 7x7 solve) is an ONNX model of tens of thousands of nodes "
                   "that onnxruntime takes seconds to load; its C code is small (docs/export.md gives the sizes)")


def model_name(model) -> str:
    """The name of a loaded model in an export (OUT/models/<name>/, the C symbol bipedsym_<name>_step):
    surrogate, state_model, rollout_model, neural_sim, physics, identified_physics or grey_box, with
    "_causal" for a causal variant."""
    from bipedsym.learn.neural_sim import NeuralSimulator
    from bipedsym.learn.physics_model import GreyBoxModel, PhysicsModel
    from bipedsym.learn.rollout_model import RolloutModel
    from bipedsym.learn.state_model import StateModel
    from bipedsym.learn.surrogate import Surrogate

    if isinstance(model, Surrogate):
        return "surrogate"
    if isinstance(model, NeuralSimulator):
        return "neural_sim"
    if isinstance(model, RolloutModel | StateModel | PhysicsModel):
        base = ("rollout_model" if isinstance(model, RolloutModel) else "state_model" if isinstance(model, StateModel)
                else "grey_box" if isinstance(model, GreyBoxModel)
                else "identified_physics" if getattr(model, "source_", {}).get("identified_from") else "physics")
        return base + ("_causal" if model.variant == "causal" else "")
    raise TypeError(f"{type(model).__name__} is not a model bipedsym exports")


#: What `load_model` reads, for its message: the file or manifest that marks each kind.
MODEL_FOLDERS = ("results/models (surrogate.json)", "results/state_model, results/state_model_causal, "
                 "results/rollout_model (state_model.json)", "results/neural_sim (neural_sim.json)",
                 "a saved PhysicsModel (physics_model.json) or GreyBoxModel (grey_box.json)",
                 "results/identified.json (the identified physics)")


def model_kind(path: str | Path) -> str | None:
    """Which loader reads `path` ("surrogate", "trained", "physics"), or None if it is no model: a
    .json file is the identified physics when it holds the fits of results/identified.json (one that
    cannot be read or parsed is left to the loader, which names what is wrong with it)."""
    from bipedsym.learn.physics_model import IDENTIFIED_FITS

    path = Path(path)
    if path.is_file():
        if path.suffix != ".json":
            return None
        try:
            report = _io.loads(path.read_bytes())
        except (OSError, ValueError):  # a damaged identified.json: `load_model` reports it
            return "physics"
        return "physics" if isinstance(report, dict) and any(f in report for f in IDENTIFIED_FITS) else None
    if any((path / m).is_file() for m in ("state_model.json", "neural_sim.json")):
        return "trained"
    if (path / "surrogate.json").is_file():
        return "surrogate"
    if any((path / m).is_file() for m in ("physics_model.json", "grey_box.json")):
        return "physics"
    return None


def load_model(path: str | Path):
    """The model at `path`: any folder `make train`/`make neural` write (`bipedsym.load_surrogate`), a
    saved physics or grey box, or results/identified.json (`bipedsym.learn.physics_model.load`); a
    ValueError naming the path and what is allowed for anything else. Needs no torch."""
    kind = model_kind(path)
    if kind is None:
        raise ValueError(f"{str(path)!r} is not a model folder; allowed: {'; '.join(MODEL_FOLDERS)}")
    if kind == "physics":
        from bipedsym.learn.physics_model import load

        return load(path)
    from bipedsym.learn.surrogate import load_surrogate

    return load_surrogate(path)


# The inputs a check runs on: rows of a short walk of the model's robot, each signal moved a little.

def _walk(p: Params, contact=None) -> tuple:
    """(trajectory, terrain) of `CHECK_WALK` for robot p (the data set's walking controller), cached per robot."""
    key = (tuple(p.as_array().tolist()), None if contact is None else tuple(contact.as_array().tolist()))
    if key not in _WALKS:
        from bipedsym.pipeline.dataset import DatasetSettings, make_walk

        settings = DatasetSettings(duration=CHECK_WALK["duration"], flat_until=CHECK_WALK["flat_until"],
                                   amplitude=CHECK_WALK["amplitude"])
        traj, terrain, _ = make_walk(settings, p, contact)
        _WALKS.clear()
        _WALKS[key] = (traj, terrain)
    return _WALKS[key]


_WALKS: dict = {}


def check_rows(p: Params, n: int = MODEL_CHECK_SAMPLES, seed: int = 0, contact=None,
               shift: float = 0.0) -> dict[str, np.ndarray]:
    """A walk's arrays (t, q, qd, M, F, command (N', ...) and the terrain's points) with every entry of
    q, qd, M, F and command moved by up to a tenth of its spread over the walk (uniform, `seed`), so
    that the check sees states near, not on, the data; N' = n + 2 rows from a random start; x0 and the
    terrain moved `shift` m along x. n: at most the walk's samples less 3."""
    traj, terrain = _walk(p, contact)
    most = len(traj.t) - 3
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 1 <= n <= most:
        raise ValueError(f"n == {n!r}, must be an integer from 1 to {most} (the {CHECK_WALK['duration']:g} s check "
                         f"walk's samples less 3)")
    rng = np.random.default_rng(seed)
    start = int(rng.integers(0, len(traj.t) - n - 2))
    rows = slice(start, start + n + 2)
    out: dict[str, np.ndarray] = {"t": traj.t[rows], "terrain": terrain.points + [float(shift), 0.0]}
    for name in ("q", "qd", "M", "F", "command"):
        a = np.asarray(getattr(traj, name), dtype=float)
        out[name] = a[rows] + 0.1 * a.std(axis=0) * rng.uniform(-1, 1, size=a[rows].shape)
    out["q"][:, 0] += shift
    return out


def _check_parts(n: int) -> tuple[tuple[int, float], ...]:
    """(rows, shift m) of the check's two halves: at the walk, and `CHECK_SHIFT` along x."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise ValueError(f"n == {n!r}, must be an integer >= 2 (half of the check's rows at the walk, half "
                         f"{CHECK_SHIFT:g} m along)")
    return (n - n // 2, 0.0), (n // 2, CHECK_SHIFT)


def _ground(rows, robot) -> np.ndarray:
    """The ground's height (N', 2) m under the left and right tips at each row's q."""
    from bipedsym.sim.ground import Terrain

    tips = backends.numpy_function("foot_positions")(rows["q"], robot)
    return Terrain(rows["terrain"]).height(tips[:, [0, 2]])


def _named(rows, names: list[str], robot) -> dict[str, np.ndarray]:
    """The step's named inputs (q_km1, M_k, ground_km1, ...) for the target rows 2 .. N'-1 of `rows`."""
    values = {**{k: rows[k] for k in ("q", "qd", "M", "F", "command")}, "ground": _ground(rows, robot)}
    out = {}
    for name in names:
        signal, lag = name.split("_k")
        back = int(lag[1:]) if lag else 0
        out[name] = values[signal][2 - back:len(rows["t"]) - back]
    return out


class _Step(TypedDict):
    """One model's step as the export sees it (`model_step`)."""

    name: str
    function: ca.Function  # the C export's CasADi function, named bipedsym_<name>_step
    inputs: dict[str, np.ndarray]  # the check's named inputs (n, width)
    reference: dict[str, np.ndarray]  # the model's own step on them (n, width), float64
    baseline: dict[str, np.ndarray]  # per output with one, the state carried on (q_km1 + dt qd_km1, qd_km1)
    against: str


def _carried(q: np.ndarray, qd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The state a step carries on without its model: q + dt q', q' (n, 7) each; what the network adds to it
    is the step's increment, the scale of the check (`output_span`)."""
    return q + dt * qd, qd


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def model_step(model, n: int = MODEL_CHECK_SAMPLES, seed: int = 0) -> _Step:
    """The model's step for the export: its CasADi function (`to_casadi`, for the neural simulator its
    inputs and outputs functions around the network) and the model's own step on n check inputs (n >= 2:
    half of them at a short walk, half moved `CHECK_SHIFT` m along x; the surrogate's spread over its
    training ranges, `onnx_check_inputs`)."""
    from bipedsym.learn.neural_sim import NeuralSimulator
    from bipedsym.learn.physics_model import GreyBoxModel, PhysicsModel
    from bipedsym.learn.surrogate import Surrogate

    name = model_name(model)
    parts = _check_parts(n)
    baseline: dict[str, np.ndarray] = {}
    if isinstance(model, Surrogate):  # the networks predict q itself, not an increment: the whole q is theirs
        f = model.to_casadi()
        M, q_prev = onnx_check_inputs(model, n, seed)
        inputs, reference = {"M": M, "q_prev": q_prev}, {"q": model.step(M, q_prev)}
        against = "bipedsym.learn.surrogate.Surrogate.step"
    elif isinstance(model, NeuralSimulator):
        f = _neural_function(model)
        inputs, reference = _neural_check(model, n, seed)
        x = inputs["x"]
        baseline["x_next"] = np.concatenate(_carried(x[:, Q], x[:, QD], model.sample_dt), axis=1)
        against = ("the neural step in float64 (neural_inputs, the network on its float32 weights, neural_outputs); "
                   "float32 also against the compiled NeuralStep.sample")
    elif isinstance(model, PhysicsModel):
        robot = model.robot()
        dt, n_sub = model.step_settings()
        f = model.to_casadi(dt=dt, n_sub=n_sub)
        p = Params(**dict(zip(Params.names(), robot.tolist(), strict=True)))
        inputs = _concat([_named(check_rows(p, k, seed + i, shift=shift), f.name_in(), robot)
                          for i, (k, shift) in enumerate(parts)])
        q_km1, qd_km1, M, F = (inputs[k] for k in f.name_in())
        q, qd = PhysicsModel.integrate(q_km1, qd_km1, M, F, robot, dt, n_sub)
        if isinstance(model, GreyBoxModel):
            d = model.residual_increments(q_km1, qd_km1, M, F)
            q, qd = q + d[:, :7], qd + d[:, 7:]
        reference = {"q_k": q, "qd_k": qd}
        baseline["q_k"], baseline["qd_k"] = _carried(q_km1, qd_km1, dt)
        extra = " and the residual networks" if isinstance(model, GreyBoxModel) else ""
        against = f"bipedsym.learn.physics_model.{type(model).__name__}'s step (NumPy RK4{extra})"
    else:  # StateModel, RolloutModel
        f = model.to_casadi()
        robot = np.asarray(model.robot_, dtype=float)
        p = Params(**dict(zip(Params.names(), robot.tolist(), strict=True)))
        rows = [check_rows(p, k, seed + i, shift=shift) for i, (k, shift) in enumerate(parts)]
        inputs = _concat([_named(r, f.name_in(), robot) for r in rows])
        state = np.concatenate([model.predict_state(r)[2:] for r in rows])
        reference = {"q_k": state[:, :7], "qd_k": state[:, 7:]}
        baseline["q_k"], baseline["qd_k"] = _carried(inputs["q_km1"], inputs["qd_km1"], model.dt_)
        against = f"bipedsym.learn.{type(model).__module__.rsplit('.', 1)[-1]}.{type(model).__name__}.predict_state"
    named = f"bipedsym_{name}_step"
    if f.is_a("SXFunction"):
        sx = f.sx_in()
        f = ca.Function(named, sx, f.call(sx), f.name_in(), f.name_out())
    else:
        mx = f.mx_in()
        f = ca.Function(named, mx, f.call(mx), f.name_in(), f.name_out())
    return {"name": name, "function": f, "inputs": inputs, "reference": reference, "baseline": baseline,
            "against": against}


def _neural_parts(model):
    """(neural_inputs, neural_outputs, the network's layers as float64 of its float32 weights)."""
    from bipedsym.learn import neural_sim

    layers = [(np.asarray(W, np.float32).astype(float), np.asarray(b, np.float32).astype(float))
              for W, b in model.network.weights]
    return neural_sim.inputs_function(), neural_sim.outputs_function(model.sample_dt), layers


def _neural_function(model) -> ca.Function:
    """The neural step as one CasADi function (MX: the network as matrix products, not scalar code):
    neural_outputs(x, ..., y) of y = the network (ReLU) on neural_inputs(x, ...), normalised as the
    compiled step normalises (`bipedsym/csrc/neural_step.c`), without its domain check."""
    inputs_f, outputs_f, layers = _neural_parts(model)
    net = model.network
    args = inputs_f.mx_in()
    h = (inputs_f(*args) - ca.DM(net.z_mean)) / ca.DM(net.z_scale)
    for i, (W, b) in enumerate(layers):
        h = ca.mtimes(ca.DM(W.T), h) + ca.DM(b)
        if i + 1 < len(layers):
            h = ca.fmax(h, 0.0)
    y = h * ca.DM(net.y_scale) + ca.DM(net.y_mean)
    return ca.Function("neural_sim_step", args, outputs_f(*args, y), inputs_f.name_in(), outputs_f.name_out())


def _neural_rows(model, n: int, seed: int) -> dict[str, np.ndarray]:
    """x, contact, command, windows (n, ...) of a walk of the model's robot and ground, q' moved a little;
    the last n // 2 rows moved `CHECK_SHIFT` m along x (x0, the tips' anchors, the windows' points)."""
    from bipedsym.learn.neural_data import walk_rows
    from bipedsym.sim.ground import ContactParams

    trained = model.trained_on()
    p = Params(**trained["params"]) if "params" in trained else Params()
    cp = ContactParams(**trained["contact"]) if "contact" in trained else ContactParams()
    traj, terrain = _walk(p, cp)
    rows = walk_rows(traj, terrain, p, cp)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(rows["x"]), n, replace=False)
    out = {k: rows[k][pick].copy() for k in ("x", "contact", "command", "windows")}
    out["x"][:, 7:] += 0.1 * rows["x"][:, 7:].std(axis=0) * rng.uniform(-1, 1, size=(n, 7))
    far = np.arange(n) >= n - n // 2
    out["x"][far, 0] += CHECK_SHIFT
    for side in range(len(SIDES)):
        out["contact"][far, ANCHOR[side].start] += CHECK_SHIFT
        out["windows"][far, WINDOWS[side].start:WINDOWS[side].stop:2] += CHECK_SHIFT  # the points' x
    out["p"], out["cp"] = np.tile(p.as_array(), (n, 1)), np.tile(cp.as_array(), (n, 1))
    return out


def _neural_check(model, n: int, seed: int) -> tuple[dict, dict]:
    """The check's inputs and the neural step on them in float64 (`_neural_parts`, row by row by CasADi)."""
    inputs_f, outputs_f, layers = _neural_parts(model)
    inputs = _neural_rows(model, n, seed)
    args = [inputs[k].T for k in inputs_f.name_in()]
    z = np.asarray(inputs_f.map(n)(*args)).T
    net = model.network
    h = (z - net.z_mean) / net.z_scale
    for i, (W, b) in enumerate(layers):
        h = h @ W + b
        h = np.maximum(h, 0.0) if i + 1 < len(layers) else h
    y = h * net.y_scale + net.y_mean
    outs = outputs_f.map(n)(*args, y.T)
    return inputs, {name: np.asarray(o).T for name, o in zip(outputs_f.name_out(), outs, strict=True)}


def model_onnx(model, step: _Step, dtype: str):
    """The model's step as an `onnx.ModelProto` of `dtype` ("float32" or "float64"), or None for the
    physics and the grey box (`NO_ONNX_PHYSICS`): named inputs and outputs of the step's function, the
    analytic parts by `bipedsym.pipeline.onnx_graph.Graph.function`, the network as dense layers."""
    from bipedsym.learn.neural_sim import NeuralSimulator
    from bipedsym.learn.physics_model import PhysicsModel
    from bipedsym.learn.surrogate import Surrogate
    from bipedsym.pipeline.onnx_graph import Graph

    if isinstance(model, PhysicsModel):
        return None
    if isinstance(model, Surrogate):
        return onnx_model(model, dtype)
    f, name = step["function"], step["name"]
    g = Graph(dtype)
    ins = {f.name_in(i): g.input(f.name_in(i), f.size1_in(i), _input_doc(f.name_in(i))) for i in range(f.n_in())}
    if isinstance(model, NeuralSimulator):
        inputs_f, outputs_f, layers = _neural_parts(model)
        (z,) = g.function(inputs_f, [ins[k] for k in inputs_f.name_in()], "inputs")
        net = model.network
        h = g.node("Div", [g.node("Sub", [z, g.constant(net.z_mean)], "z_sub"), g.constant(net.z_scale)], "z_div")
        for i, (W, b) in enumerate(layers):
            h = g.dense(h, W, b, "relu" if i + 1 < len(layers) else None, f"layer{i}")
        y = g.node("Add", [g.node("Mul", [h, g.constant(net.y_scale)], "y_mul"), g.constant(net.y_mean)], "y")
        outs = g.function(outputs_f, [*(ins[k] for k in outputs_f.name_in()[:-1]), y], "outputs")
        doc = "One sample of the neural simulator (bipedsym.learn.neural_sim): the next state, contact state, " \
              "mean forces and moments and the info row, as neural_outputs of the network on neural_inputs"
    else:
        features, update = model.casadi_parts()
        (x,) = g.function(features, [ins[k] for k in features.name_in()], "features")
        fused = model.fused_network
        d = g.dense(g.dense(x, fused.W1.T, fused.b1, "tanh", "hidden"), fused.W2.T, fused.b2, None, "increments")
        outs = g.function(update, [ins["q_km1"], ins["qd_km1"], d], "update")
        doc = f"One step of the {name.replace('_', ' ')} ({step['against']}): q_k, qd_k from the named inputs"
    for i, out in enumerate(outs):
        g.output(f.name_out(i), out, f.size1_out(i))
    meta = {"model": name, "inputs": ",".join(f.name_in()), "outputs": ",".join(f.name_out()), "dtype": dtype}
    return g.model(f"{name}_step", doc, meta, __version__)


def _input_doc(name: str) -> str:
    """An input's meaning for the ONNX model's doc strings: 'q_km1' -> 'q at sample k-1'."""
    signal, _, lag = name.partition("_k")
    return f"{signal} at sample k{'-' + lag[1:] if lag else ''}"


def check_model_onnx(model_bytes: bytes, step: _Step, dtype: str, model=None) -> dict:
    """The ONNX model run with onnxruntime on the step's check inputs against the model's own step:
    the largest difference as a fraction of each output's range there; a RuntimeError beyond
    `MODEL_TOLERANCE`. For the neural simulator in float32, also against its compiled step."""
    from bipedsym.pipeline.onnx_graph import run

    names = list(step["reference"])
    got = dict(zip(names, run(model_bytes, step["inputs"], names, dtype), strict=True))
    error = step_error(got, step, dtype)
    spacing = dtype_spacing(step, dtype)
    out: dict[str, Any] = {"against": step["against"], "by": "onnxruntime",
                           "samples": len(next(iter(step["inputs"].values()))), "shifted_by_m": CHECK_SHIFT,
                           "max_error_of_range": error, "tolerance": MODEL_TOLERANCE[dtype],
                           "rounding_spacings": ROUNDING_SPACINGS, "spacing_of_range": spacing,
                           "allowance_of_range": ROUNDING_SPACINGS * spacing}
    from bipedsym.learn.neural_sim import NeuralSimulator

    worst = error
    if isinstance(model, NeuralSimulator) and dtype == "float32":
        compiled, ok = neural_compiled(model, step["inputs"])
        vs = step_error({k: v[ok] for k, v in got.items()}, step, dtype, {k: v[ok] for k, v in compiled.items()})
        out["max_error_of_range_vs_compiled"], out["compiled_rows"] = vs, int(ok.sum())
        worst = max(worst, vs)
    if not worst <= MODEL_TOLERANCE[dtype]:
        raise RuntimeError(f"the {dtype} ONNX model of {step['name']} differs from its step by {out} of an output's "
                           f"range (allowed {MODEL_TOLERANCE[dtype]:g}); this is a bug in bipedsym.pipeline.export")
    return out


def output_span(reference: dict[str, np.ndarray],
                baseline: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Each output entry's range over the check (ptp), at least 1e-6 of its magnitude and 1e-12: the scale
    of the checks' tolerances (a constant entry, such as a flag that never changed, keeps a floor). With
    `baseline` (`model_step`'s), the range of the output less its baseline where it has one: of the
    increment the model adds to the state it carries on, so that the error is a fraction of the model's
    part, not of a position of 50 m. (The rounding allowance at the value stays in metres: for float32 x0
    at 50 m it is a sizeable fraction of that range, `dtype_spacing`.)"""
    base = baseline or {}
    out = {}
    for k, v in reference.items():
        v = v - base[k] if k in base else v
        out[k] = np.maximum(np.ptp(v, axis=0), np.maximum(1e-6 * np.abs(v).max(axis=0), 1e-12))
    return out


def _spacing(values: np.ndarray, dtype: str) -> np.ndarray:
    """The spacing of `dtype` at each of `values`, as float64."""
    return np.spacing(np.abs(np.asarray(values, dtype=dtype))).astype(float)


def step_error(got: dict[str, np.ndarray], step: _Step, dtype: str, want: dict[str, np.ndarray] | None = None) -> float:
    """The largest difference of the outputs `got` from `want` (default the step's reference), beyond
    `ROUNDING_SPACINGS` spacings of `dtype` at the value, as a fraction of each output entry's increment
    range (`output_span` of the step's reference less its baseline): what `MODEL_TOLERANCE` bounds. An
    error within the allowance counts 0: the check cannot see it (`ROUNDING_SPACINGS` × `dtype_spacing`
    of the range: for float32 x0 at 50 m a sizeable fraction of the state models' increment range,
    results/export_numbers.md)."""
    want = step["reference"] if want is None else want
    span = output_span(step["reference"], step["baseline"])
    worst = 0.0
    for k, w in want.items():
        w = np.asarray(w, float)
        beyond = np.abs(np.asarray(got[k], float) - w) - ROUNDING_SPACINGS * _spacing(w, dtype)
        worst = max(worst, float(np.max(np.maximum(beyond, 0.0) / span[k], initial=0.0)))
    return worst


def dtype_spacing(step: _Step, dtype: str) -> float:
    """The coarsest spacing of `dtype` at the step's outputs over the check, as a fraction of the output
    entry's increment range (`output_span`): the finest part of an increment the dtype can show (float32
    at the check's x0 of 50 m: a few per cent of the networks' x0 increments)."""
    span = output_span(step["reference"], step["baseline"])
    return float(max(np.max(_spacing(np.abs(v).max(axis=0), dtype) / span[k]) for k, v in step["reference"].items()))


def neural_compiled(model, inputs: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The compiled neural step (`NeuralStep.sample`, float32 network) on the check's rows: its outputs
    by name and which rows it took (a row outside the model's domain is refused)."""
    from bipedsym.learn.neural_sim import NeuralStep

    step = NeuralStep(model.network, model.sample_dt)
    names = ("x_next", "contact_next", "F_mean", "M_mean", "info")
    n = len(inputs["x"])
    outs = {k: np.zeros((n, w)) for k, w in zip(names, (14, 6, 4, 4, 6), strict=True)}
    ok = np.ones(n, bool)
    for i in range(n):
        try:
            row = step.sample(inputs["x"][i], inputs["contact"][i], inputs["command"][i], inputs["windows"][i],
                              inputs["p"][i], inputs["cp"][i])
        except ValueError:
            ok[i] = False
            continue
        for k, v in zip(names, row, strict=True):
            outs[k][i] = v
    return outs, ok


def model_c_sources(step: _Step) -> tuple[str, str]:
    """(C source, header) of the step's CasADi function bipedsym_<name>_step: CasADi's code, every other
    symbol prefixed by the function's name (CodeGenerator's "prefix"), under a comment with the calling
    convention and the inputs and outputs."""
    f = step["function"]
    name = f.name()
    with tempfile.TemporaryDirectory(prefix="bipedsym-export-") as tmp:
        generator = ca.CodeGenerator(f"{name}.c", {**CODEGEN, "prefix": f"{name}_"})
        generator.add(f)
        generator.generate(str(Path(tmp)) + "/")
        source = (Path(tmp) / f"{name}.c").read_text()
        header = (Path(tmp) / f"{name}.h").read_text()
    lines = [f"bipedsym: {name} -- one step of the exported model {step['name']} ({step['against']}).", "",
             f"GENERATED FILE - DO NOT EDIT. Written by `bipedsym export --models` (bipedsym {__version__}, CasADi "
             f"{ca.__version__}) with CasADi's code",  # type: ignore[attr-defined]  # casadi's stubs omit __version__
             "generator; regenerate with `bipedsym export --out DIR --models FOLDER`. Plain C, <math.h> (-lm).", "",
             f"  int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);", "",
             "arg[i] and res[i] point to dense arrays of double; iw and w are work arrays of",
             f"{name}_SZ_IW and {name}_SZ_W entries; mem is 0. Returns 0. Every symbol begins with {name}.", "",
             "Inputs:"]
    lines += [f"  arg[{i}] {f.name_in(i)}[{f.size1_in(i)}]" for i in range(f.n_in())]
    lines += ["Outputs:"] + [f"  res[{i}] {f.name_out(i)}[{f.size1_out(i)}]" for i in range(f.n_out())]
    lines += ["(elements and units: manifest.json, models/<name>)"]
    comment = "/*\n" + "\n".join(f" * {line}".rstrip() for line in lines) + "\n */\n"
    guard = f"{name.upper()}_H"
    return comment + source, f"{comment}#ifndef {guard}\n#define {guard}\n\n{header}\n#endif /* {guard} */\n"


def model_files(model, source: Path | None = None) -> tuple[dict[str, bytes], dict]:
    """{relative path under OUT: bytes} of one model's export (models/<name>/: <name>.f64.onnx,
    <name>.f32.onnx, c/bipedsym_<name>_step.c and .h) and its manifest entry (files, inputs and
    outputs, the checks, the SHA-256 of the model's own files)."""
    step = model_step(model)
    name, f = step["name"], step["function"]
    base = f"{MODELS_DIR}/{name}"
    files: dict[str, bytes] = {}
    onnx_entry: dict[str, dict | str] = {}
    for dtype, tag in (("float64", "f64"), ("float32", "f32")):
        proto = model_onnx(model, step, dtype)
        if proto is None:
            onnx_entry = {"none": NO_ONNX_PHYSICS}
            break
        data = proto.SerializeToString()
        files[f"{base}/{name}.{tag}.onnx"] = data
        onnx_entry[dtype] = {"file": f"{base}/{name}.{tag}.onnx", "opset": ONNX_OPSET, "ir_version": ONNX_IR_VERSION,
                             "nodes": len(proto.graph.node), "checked": check_model_onnx(data, step, dtype, model)}
    source_c, header = model_c_sources(step)
    files[f"{base}/c/{f.name()}.c"], files[f"{base}/c/{f.name()}.h"] = source_c.encode(), header.encode()
    entry: dict[str, Any] = {
        "model": type(model).__name__, "name": name, "step": step["against"],
        "inputs": [{"name": f.name_in(i), "shape": ["N", f.size1_in(i)]} for i in range(f.n_in())],
        "outputs": [{"name": f.name_out(i), "shape": ["N", f.size1_out(i)]} for i in range(f.n_out())],
        "onnx": onnx_entry,
        "c": {"function": f.name(), "source": f"{base}/c/{f.name()}.c", "header": f"{base}/c/{f.name()}.h",
              "codegen_options": {**CODEGEN, "prefix": f"{f.name()}_"},
              "work": {"sz_arg": int(f.sz_arg()), "sz_res": int(f.sz_res()), "sz_iw": int(f.sz_iw()),
                       "sz_w": int(f.sz_w())}},
        "from": None if source is None else str(source),
        "files_sha256": None if source is None else _source_hashes(Path(source)),
    }
    from bipedsym.learn.neural_sim import NeuralSimulator

    if isinstance(model, NeuralSimulator):
        entry["domain"] = {"note": "the compiled step refuses a sample whose inputs z (neural_inputs) leave "
                                   "[z_low, z_high]; the ONNX and C exports do not check it",
                           "z": [{"name": n, "low": float(lo), "high": float(hi)} for n, lo, hi in
                                 zip(_neural_input_names(), model.network.z_low, model.network.z_high, strict=True)]}
    return files, entry


def _neural_input_names() -> tuple[str, ...]:
    from bipedsym.learn.neural_sim import INPUT_NAMES

    return INPUT_NAMES


def _source_hashes(path: Path) -> dict[str, str]:
    if path.is_file():
        return {path.name: _io.file_sha256(path)}
    return {f.name: _io.file_sha256(f) for f in sorted(path.iterdir()) if f.is_file() and f.suffix in (".json", ".npz")}


# -- the whole folder -----------------------------------------------------------------------------------


def check_models(exported: Sequence[tuple[Any, str | Path | None]]) -> None:
    """A ValueError, before any work, for models that cannot be exported together: two of one kind
    (`model_name`: they would share models/<name>/), or a physics model without a step of its own
    (`bipedsym.learn.physics_model.PhysicsModel.step_settings`). `exported`: (model, source) pairs."""
    from bipedsym.learn.physics_model import PhysicsModel

    names = [model_name(m) for m, _ in exported]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        sources = [str(src) for (_, src), n in zip(exported, names, strict=True) if n == twice[0]]
        raise ValueError(f"the models {sources} are both {twice[0]!r}; export one of each kind at a time")
    for model, source in exported:
        if isinstance(model, PhysicsModel):
            try:
                model.step_settings()
            except ValueError as exc:
                raise ValueError(f"{str(source)!r}: {exc}") from None


def build(p: Params | None = None, surrogate=None, models: str | Path | None = None, *,
          trained: Sequence[tuple[Any, str | Path | None]] = (), cp: ContactParams | None = None) -> dict[str, bytes]:
    """{relative path: bytes} of every file of an export, manifest.json last: the robot `p` (default
    `Params()`) on the ground `cp` (default `ContactParams()`) in biped.xml; the `Surrogate` (None: no
    ONNX) loaded from the folder `models`, whose files' SHA-256 the manifest records, as
    surrogate.onnx and under models/surrogate/; every other model of `trained` ((model, the folder
    or file it was loaded from) pairs, `load_model`) under models/<name>/ (`model_files`)."""
    p = Params() if p is None else p
    exported = ([(surrogate, models)] if surrogate is not None else []) + list(trained)
    check_models(exported)
    files: dict[str, bytes] = {}
    functions = {}
    for name in C_FUNCTIONS:
        source, header = c_sources(name)
        files[f"c/{name}.c"], files[f"c/{name}.h"] = source.encode(), header.encode()
        functions[name] = {"source": f"c/{name}.c", "header": f"c/{name}.h", **function_io(name)}
    files["biped.xml"] = mjcf_file(p, cp).encode()
    onnx_entry = None
    if surrogate is not None:
        data = onnx_model(surrogate).SerializeToString()
        onnx_entry = _onnx_entry(surrogate, check_onnx(data, surrogate), None if models is None else Path(models))
        files["surrogate.onnx"] = data
    model_entries = {}
    for model, origin in exported:
        mine, entry = model_files(model, None if origin is None else Path(origin))
        files.update(mine)
        model_entries[entry["name"]] = entry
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
        "mjcf": _mjcf_entry(p, cp),
        "onnx": onnx_entry,
        "models": model_entries,
        "files": {rel: _io.sha256(data) for rel, data in sorted(files.items())},
    }
    files["manifest.json"] = _io.json_bytes(manifest)
    return files


def write(out: str | Path, p: Params | None = None, surrogate=None, models: str | Path | None = None, *,
          trained: Sequence[tuple[Any, str | Path | None]] = (), cp: ContactParams | None = None) -> dict:
    """Write the export (`build`) into the folder `out` as a whole; returns a summary (folder, files,
    the manifest's ONNX entry and its entries of the models)."""
    out = Path(out)
    files = build(p, surrogate, models, trained=trained, cp=cp)
    with _io.result_set(out, NAMES, tag="export") as stage:
        for rel, data in files.items():
            _io.write_bytes(stage / rel, data)
    manifest = json.loads(files["manifest.json"])
    return {"out": str(out), "files": list(files), "onnx": manifest["onnx"], "models": manifest["models"]}


def report(result: dict) -> str:
    """The summary of `write` in a few lines."""
    files = result["files"]
    n_c = sum(f.startswith("c/") and f.endswith(".c") for f in files)
    lines = [f"{result['out']}: {n_c} C functions (c/*.c, c/*.h), biped.xml (MuJoCo)"
             + (", surrogate.onnx" if "surrogate.onnx" in files else "") + ", manifest.json"]
    if result["onnx"] is not None:
        lines.append(f"ONNX checked against Surrogate.step with onnxruntime: largest difference "
                     f"{result['onnx']['checked']['max_error_of_range']:.2g} of a coordinate's range")
    for name, entry in result.get("models", {}).items():
        onnx = entry["onnx"]
        said = "C only (no ONNX: see manifest.json)" if "none" in onnx else ", ".join(
            f"{dtype} ONNX within {e['checked']['max_error_of_range']:.2g}" for dtype, e in onnx.items())
        lines.append(f"{MODELS_DIR}/{name}/: {entry['c']['function']} in C; {said} of each output's range "
                     f"(onnxruntime against {entry['step'].split(' (')[0]})" if "none" not in onnx else
                     f"{MODELS_DIR}/{name}/: {entry['c']['function']} in C; {said}")
    return "\n".join(lines)

