"""A learned dynamics step that stands in for the physics sample in the compiled loop.

The model needs only what a simulator knows at sample k: the state x (14,), the contact state (6,),
the controller's command (20,) and the terrain windows under the tips (32,), as the physics sample
takes them (`bipedsym.sim.vector_field` layouts). From these, `inputs_function` computes the
network's inputs z (`INPUT_NAMES`, N_IN): the robot-centric state (no x0; the torso centre's height
above the ground beneath it), the command's PD terms (error, kp, kd, feedforward and the PD moment at
the sample's start, clipped to its limit) and per tip its contact geometry in the frame of the ground
segment beneath it (height, velocities, slope, touching flag, stretch from its anchor, the ground
law's force at the start). The network predicts y (`OUTPUT_NAMES`, N_OUT): the increments of q beyond
sample_dt q', the increments of q', and the sample's mean tip forces. `outputs_function` turns them
into the sample's results the way the physics sample returns them: the next state, the contact state
carried by the ground law's own rules at the sample's end (`bipedsym.sim.vector_field.contact_update`:
touching iff penetrating, the anchor set on touch-down and moved while sliding), the forces (zero
for a tip off the ground at both ends), the mean PD moments (trapezoid of the sample's ends) and the
info row.

Both functions are written once here on the ground law's and the PD law's formulas, generated to C
by CasADi, and compiled with ``bipedsym/csrc/neural_step.c`` (the network in float32); training
computes its inputs through the same compiled code (`NeuralStep.inputs`), so a trained network sees
the same numbers in the loop as in its data.
"""

from __future__ import annotations

import ctypes
import io
import os
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from bipedsym import _io
from bipedsym.cbuild import WARNINGS, arch_flags, load_library, source_key, write_c_sources
from bipedsym.model import backends
from bipedsym.model.equations import COORDINATES, N_PARAMS
from bipedsym.model.ops import CasadiOps
from bipedsym.sim import compiled
from bipedsym.sim.ground import segment_frame, tip_force
from bipedsym.sim.vector_field import (
    ANCHOR,
    COMMAND,
    JOINTS,
    N_COMMAND,
    N_CONTACT,
    N_FORCES,
    N_INFO,
    N_JOINTS,
    N_Q,
    N_STATE,
    N_WINDOWS,
    QD,
    TOUCHING,
    WINDOWS,
    Q,
    contact_update,
    joint_moments,
)

N_CP = compiled.N_CP
FORMAT, MANIFEST = "bipedsym.NeuralSimulator/1", "neural_sim.json"
_JOINT_NAMES = COORDINATES[JOINTS]  # beta_L, beta_R, gamma_L, gamma_R: the joints, in M's order
_TIP_INPUTS = ("height", "xd_t", "yd_n", "slope", "touching", "stretch", "F_t", "F_n")

#: The network's inputs, in order: the torso centre's height above the ground beneath it (m), the
#: five angles (rad), q' (7), per joint the PD error, kp, kd, feedforward and start moment, per tip
#: (L, R) its contact geometry in the ground segment's frame (m, m/s, the slope's sine, 0/1, m, N).
INPUT_NAMES: tuple[str, ...] = (
    "y0_above_ground", *COORDINATES[2:], *(f"d{c}" for c in COORDINATES),
    *(f"{what}_{j}" for what in ("error", "kp", "kd", "feedforward", "M_start") for j in _JOINT_NAMES),
    *(f"{what}_{side}" for side in "LR" for what in _TIP_INPUTS),
)
#: The network's outputs: q[k+1] - q[k] - dt q'[k] (7, m or rad), q'[k+1] - q'[k] (7), the sample's
#: mean tip forces [F_Lx, F_Ly, F_Rx, F_Ry] (N).
OUTPUT_NAMES: tuple[str, ...] = (*(f"dq_{c}" for c in COORDINATES), *(f"dqd_{c}" for c in COORDINATES),
                                 "F_Lx", "F_Ly", "F_Rx", "F_Ry")
N_IN, N_OUT = len(INPUT_NAMES), len(OUTPUT_NAMES)
#: How far beyond the training inputs' range the domain reaches, as a fraction of the range (`Network.domain`).
DOMAIN_MARGIN = 0.5
Y_DQ, Y_DQD, Y_F = slice(0, N_Q), slice(N_Q, N_STATE), slice(N_STATE, N_STATE + N_FORCES)


_where: Any = CasadiOps.where  # casadi's stubs type if_else's branches as numbers only


def targets(rows: dict[str, np.ndarray], sample_dt: float) -> np.ndarray:
    """The network's outputs (n, N_OUT) of rows (`bipedsym.learn.neural_data.ROW_FIELDS`: x, x_next (n, 14),
    F (n, 4)): `OUTPUT_NAMES`, what a sample of `sample_dt` s made of each row's start."""
    x, x_next = rows["x"], rows["x_next"]
    Y = np.empty((len(x), N_OUT))
    Y[:, Y_DQ] = x_next[:, :N_Q] - x[:, :N_Q] - sample_dt * x[:, N_Q:]
    Y[:, Y_DQD] = x_next[:, N_Q:] - x[:, N_Q:]
    Y[:, Y_F] = rows["F"]
    return Y


class _CasadiModel:
    def __getattr__(self, name):
        return backends.casadi_function(name)


def _symbols():
    return (ca.SX.sym("x", N_STATE), ca.SX.sym("contact", N_CONTACT), ca.SX.sym("command", N_COMMAND),
            ca.SX.sym("windows", N_WINDOWS), ca.SX.sym("p", N_PARAMS), ca.SX.sym("cp", N_CP))


def _ground_height(window, x):
    """The height at abscissa x of the window's segment beneath it (its end segments extended)."""
    ox, oy, tx, ty, _, _ = segment_frame(CasadiOps, window, x)
    return oy + (x - ox) * ty / tx


def inputs_function() -> ca.Function:
    """neural_inputs(x, contact, command, windows, p, cp) -> z (N_IN,): the module docstring's inputs."""
    x, contact, command, windows, p, cp = _symbols()
    ops, model = CasadiOps, _CasadiModel()
    q, qd = x[Q], x[QD]
    cpv = [cp[i] for i in range(N_CP)]
    tips, tips_d = model.foot_positions(q, p), model.foot_velocities(q, qd, p)
    ground = (_ground_height(windows[WINDOWS[0]], q[0]) + _ground_height(windows[WINDOWS[1]], q[0])) / 2
    M0 = joint_moments(ops, command, q, qd)
    pd = [command[COMMAND["target"]] - q[JOINTS], command[COMMAND["kp"]], command[COMMAND["kd"]],
          command[COMMAND["feedforward"]], M0]
    per_tip = []
    for side in (0, 1):
        window = windows[WINDOWS[side]]
        pos, vel = (tips[2 * side], tips[2 * side + 1]), (tips_d[2 * side], tips_d[2 * side + 1])
        touching = contact[TOUCHING[side]]
        anchor = (contact[ANCHOR[side].start], contact[ANCHOR[side].start + 1])
        ox, oy, tx, ty, nx, ny = segment_frame(ops, window, pos[0])
        height = (pos[0] - ox) * nx + (pos[1] - oy) * ny
        stretch = ops.where(touching > 0.5, (pos[0] - anchor[0]) * tx + (pos[1] - anchor[1]) * ty, 0.0)
        Fx, Fy, *_ = tip_force(ops, cpv, window, pos, vel, touching, anchor)
        per_tip += [height, vel[0] * tx + vel[1] * ty, vel[0] * nx + vel[1] * ny, ty, touching, stretch,
                    Fx * tx + Fy * ty, Fx * nx + Fy * ny]
    z = ca.vertcat(q[1] - ground, q[2:], qd, *pd, *per_tip)
    assert z.shape[0] == N_IN
    return ca.Function("neural_inputs", [x, contact, command, windows, p, cp], [z],
                       ["x", "contact", "command", "windows", "p", "cp"], ["z"])


def inputs_jacobian_function() -> ca.Function:
    """neural_inputs_jacobian(x, contact, command, windows, p, cp) -> dz/dx (N_IN, N_STATE), dense,
    column-major as CasADi writes it: the inputs' sensitivity to the state, with the contact state, the
    command and the windows held (what a loss through several samples needs to reach the inputs)."""
    x, contact, command, windows, p, cp = _symbols()
    z = inputs_function()(x, contact, command, windows, p, cp)
    return ca.Function("neural_inputs_jacobian", [x, contact, command, windows, p, cp],
                       [ca.densify(ca.jacobian(z, x))], ["x", "contact", "command", "windows", "p", "cp"], ["dz_dx"])


def outputs_function(sample_dt: float) -> ca.Function:
    """neural_outputs(x, contact, command, windows, p, cp, y) -> (x_next, contact_next, F_mean, M_mean,
    info): a sample's results, as the physics sample returns them, from the network's outputs y."""
    x, contact, command, windows, p, cp = _symbols()
    y = ca.SX.sym("y", N_OUT)
    ops, model = CasadiOps, _CasadiModel()
    cpv = [cp[i] for i in range(N_CP)]
    q, qd = x[Q], x[QD]
    x_next = ca.vertcat(q + sample_dt * qd + y[Y_DQ], qd + y[Y_DQD])
    contact_next, step_info = contact_update(ops, model, x_next, contact, windows, p, cpv)
    F = []
    for side in (0, 1):
        # the ground never pulls, and a tip off the ground at both ends of the sample feels nothing
        on = ops.or_(contact[TOUCHING[side]] > 0.5, contact_next[TOUCHING[side]] > 0.5)
        F_t, F_n = y[Y_F.start + 2 * side], ca.fmax(y[Y_F.start + 2 * side + 1], 0.0)
        F += [_where(on, F_t, 0.0), _where(on, F_n, 0.0)]
    M = (joint_moments(ops, command, q, qd) + joint_moments(ops, command, x_next[Q], x_next[QD])) / 2
    tips = model.foot_positions(x_next[Q], p)
    info = ca.vertcat(step_info, tips[0], tips[2])
    return ca.Function("neural_outputs", [x, contact, command, windows, p, cp, y],
                       [x_next, contact_next, ca.vertcat(*F), M, info],
                       ["x", "contact", "command", "windows", "p", "cp", "y"],
                       ["x_next", "contact_next", "F_mean", "M_mean", "info"])


# The step's structs, field by field (name, C type): neural_state.h and the ctypes types are made from these.
NET_FIELDS = (("n_layers", "casadi_int"), ("sizes", "const casadi_int*"), ("weights", "const float*"),
              ("z_mean", "const double*"), ("z_scale", "const double*"), ("y_mean", "const double*"),
              ("y_scale", "const double*"), ("z_low", "const double*"), ("z_high", "const double*"))
WORK_FIELDS = (("net", "const neural_t*"), ("h0", "float*"), ("h1", "float*"), ("z", "double*"), ("y", "double*"),
               ("arg", "const double**"), ("res", "double**"), ("iw", "casadi_int*"), ("w", "double*"),
               ("refused", "casadi_int"))
_STRUCTS = (("neural_t", NET_FIELDS), ("neural_work_t", WORK_FIELDS))
_Net = compiled.ctypes_struct("NeuralNet", NET_FIELDS)
_Work = compiled.ctypes_struct("NeuralWork", WORK_FIELDS)


def state_header() -> str:
    """The C header ``neural_state.h``: N_NEURAL_IN, N_NEURAL_OUT and the step's structs."""
    return compiled.struct_header("neural_state.h", "BIPEDSYM_NEURAL_STATE_H", _STRUCTS,
                                  {"N_NEURAL_IN": N_IN, "N_NEURAL_OUT": N_OUT})


def _headers() -> dict[str, str]:
    return {**compiled.headers(), "neural_state.h": state_header()}


_SYMBOLS = ("neural_sample", "neural_mlp", "neural_mlp_rows", "neural_inputs_rows", "neural_inputs_jacobian_rows",
            "neural_work_size", "neural_net_size")


@cache
def _library(sample_dt: float) -> tuple[ctypes.CDLL, tuple[int, int, int, int]]:
    """The compiled step for samples of `sample_dt` s, and its generated code's work sizes
    (n_arg, n_res, n_iw, n_w)."""
    functions = (inputs_function(), outputs_function(sample_dt), inputs_jacobian_function())

    def write_sources(tmp: Path) -> list[Path]:
        cg = ca.CodeGenerator("neural_gen.c", {"with_header": False, "casadi_real": "double"})
        for f in functions:
            cg.add(f)
        cg.generate(str(tmp) + os.sep)
        write_c_sources(tmp, _headers())
        return [tmp / "neural_gen.c", tmp / "neural_step.c"]

    here = Path(__file__).resolve().parent.parent
    parts: list[bytes | str] = [(here / name).read_bytes() for name in
                                ("learn/neural_sim.py", "sim/vector_field.py", "sim/ground.py", "model/ops.py")]
    parts += source_key(_headers())
    parts.append(backends.casadi_path("rhs").parent.parent.joinpath("manifest.json").read_bytes())
    parts.append(f"{ca.__version__}|{sample_dt!r}")  # type: ignore[attr-defined]
    flags = ["-O3", *arch_flags(), "-ffp-contract=off", "-fno-math-errno", *WARNINGS]
    lib = load_library("neural_step", parts, write_sources, flags, symbols=_SYMBOLS,
                       hint="; the neural simulator needs compiled code")
    sizes = tuple(max(getattr(f, name)() for f in functions) for name in ("sz_arg", "sz_res", "sz_iw", "sz_w"))
    return lib, sizes  # type: ignore[return-value]


@dataclass(frozen=True)
class Network:
    """A trained perceptron's numbers: `weights` a list of (W (n_in, n_out), b (n_out,)) per layer,
    ReLU between layers, a linear output; the inputs normalised as (z - z_mean) / z_scale, the
    outputs y = out * y_scale + y_mean; its domain: every input within [z_low, z_high] (default
    everything; `domain` makes one from training inputs)."""

    weights: tuple[tuple[np.ndarray, np.ndarray], ...]
    z_mean: np.ndarray
    z_scale: np.ndarray
    y_mean: np.ndarray
    y_scale: np.ndarray
    z_low: np.ndarray = field(default_factory=lambda: np.full(N_IN, -np.inf))
    z_high: np.ndarray = field(default_factory=lambda: np.full(N_IN, np.inf))

    def __post_init__(self):
        sizes = [self.weights[0][0].shape[0]] + [W.shape[1] for W, _ in self.weights]
        if sizes[0] != N_IN or sizes[-1] != N_OUT:
            raise ValueError(f"a neural step's network maps {N_IN} inputs to {N_OUT} outputs, got {sizes[0]} -> "
                             f"{sizes[-1]}")
        for (W, b), (n_in, n_out) in zip(self.weights, zip(sizes[:-1], sizes[1:], strict=True), strict=True):
            if W.shape != (n_in, n_out) or b.shape != (n_out,):
                raise ValueError(f"layer shapes disagree: W {W.shape}, b {b.shape} after {n_in} inputs")
        for name, n in (("z_mean", N_IN), ("z_scale", N_IN), ("y_mean", N_OUT), ("y_scale", N_OUT)):
            a = getattr(self, name)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be {n} finite numbers, got shape {a.shape}")
        if np.any(self.z_scale <= 0) or np.any(self.y_scale <= 0):
            raise ValueError("z_scale and y_scale must be positive")
        for name in ("z_low", "z_high"):
            a = getattr(self, name)
            if a.shape != (N_IN,) or np.any(np.isnan(a)):
                raise ValueError(f"{name} must be {N_IN} numbers (infinite allowed), got shape {a.shape}")
        if np.any(self.z_low > self.z_high):
            raise ValueError("the domain's z_low exceeds z_high")

    @staticmethod
    def domain(Z: np.ndarray, margin: float = DOMAIN_MARGIN) -> tuple[np.ndarray, np.ndarray]:
        """(z_low, z_high) (N_IN,): the range of each input over the rows Z (n, N_IN), widened on each
        side by `margin` times the range plus a tenth of the margin times the input's magnitude (so
        that an input constant in the data, such as kd, keeps a little room)."""
        lo, hi = Z.min(axis=0), Z.max(axis=0)
        pad = margin * (hi - lo) + 0.1 * margin * np.maximum(np.abs(lo), np.abs(hi)) + 1e-9
        return lo - pad, hi + pad

    def digest(self) -> str:
        """SHA-256 of the weights, the normalisation and the domain (float64 bytes, in order)."""
        arrays = [a for W, b in self.weights for a in (W, b)]
        arrays += [self.z_mean, self.z_scale, self.y_mean, self.y_scale, self.z_low, self.z_high]
        return _io.sha256(b"".join(np.ascontiguousarray(a, dtype=float).tobytes() for a in arrays))

    @property
    def sizes(self) -> list[int]:
        return [self.weights[0][0].shape[0]] + [W.shape[1] for W, _ in self.weights]


class NeuralStep:
    """The compiled learned step for one robot (its own work arrays; the network's numbers those of
    `weights_of`, a step of the same network, when given): `sample(x, contact, command, windows, p,
    cp)` returns what the physics sample returns; `inputs(...)` the network's inputs of many rows;
    `address` and `state` the loop's dynamics_fn and its argument (`sample_loop.h`)."""

    def __init__(self, network: Network, sample_dt: float, *, weights_of: NeuralStep | None = None):
        self.network, self.sample_dt = network, sample_dt
        self._lib, (n_arg, n_res, n_iw, n_w) = _library(sample_dt)
        sizes = network.sizes
        self._shared: dict[str, np.ndarray]
        self._net: ctypes.Structure
        if weights_of is not None and weights_of.network is network and weights_of.sample_dt == sample_dt:
            # robots of one model share its read-only numbers (one copy in the cache, not one per robot)
            self._shared, self._net = weights_of._shared, weights_of._net
        else:
            flat = np.concatenate([np.concatenate([W.ravel(), b]) for W, b in network.weights]).astype(np.float32)
            self._shared = {"sizes": np.array(sizes, dtype=np.int64), "weights": np.ascontiguousarray(flat),
                            **{n: np.ascontiguousarray(getattr(network, n), dtype=float)
                               for n in ("z_mean", "z_scale", "y_mean", "y_scale", "z_low", "z_high")}}
            k = self._shared
            self._net = _Net(len(sizes) - 1, *(k[n].ctypes.data for n in ("sizes", "weights", "z_mean", "z_scale",
                                                                           "y_mean", "y_scale", "z_low", "z_high")))
        self._keep: dict[str, np.ndarray] = {  # this robot's own work arrays
            "h0": np.zeros(max(sizes), dtype=np.float32), "h1": np.zeros(max(sizes), dtype=np.float32),
            "z": np.zeros(N_IN), "y": np.zeros(N_OUT),
        }
        k = self._keep
        self._arg = (ctypes.c_void_p * max(n_arg, 7))()
        self._res = (ctypes.c_void_p * max(n_res, 5))()
        self._iw = (ctypes.c_longlong * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()
        self._work = _Work(ctypes.addressof(self._net), *(k[n].ctypes.data for n in ("h0", "h1", "z", "y")),
                           *(ctypes.addressof(b) for b in (self._arg, self._res, self._iw, self._w)), -1)
        #: the dynamics_fn `neural_sample` and its state, for the compiled loop (`sample_rows_t.dynamics`)
        self.address: int = ctypes.cast(self._lib.neural_sample, ctypes.c_void_p).value  # type: ignore[assignment]
        self.state: int = ctypes.addressof(self._work)

    def refusal(self) -> str:
        """Why the last sample was refused (the input outside the domain), or "" if none was."""
        i = self._work.refused
        if i < 0:
            return ""
        z, lo, hi = self._keep["z"][i], self.network.z_low[i], self.network.z_high[i]
        if not np.isfinite(z):
            return f"the neural simulator's input {INPUT_NAMES[i]} is {z} (a non-finite state or command)"
        return (f"the neural simulator's input {INPUT_NAMES[i]} == {z:.4g} lies outside its domain [{lo:.4g}, "
                f"{hi:.4g}] (each input's training range, widened): no training state or command was like it")

    def inputs(self, x, contact, command, windows, p, cp) -> np.ndarray:
        """The network's inputs (n, N_IN) of n rows of x (n, 14), contact (n, 6), command (n, 20),
        windows (n, 32), with one p (13,) and cp (6,)."""
        rows, pv, cpv = self._rows(x, contact, command, windows, p, cp)
        z = np.empty((len(rows[0]), N_IN))
        err = self._lib.neural_inputs_rows(ctypes.byref(self._work), ctypes.c_longlong(len(rows[0])),
                                           *(a.ctypes.data_as(ctypes.c_void_p) for a in (*rows, pv, cpv)),
                                           z.ctypes.data_as(ctypes.c_void_p))
        if err:
            raise RuntimeError("the neural step's generated input code reported an error")
        return z

    @staticmethod
    def _rows(x, contact, command, windows, p, cp):
        rows = [np.ascontiguousarray(a, dtype=float) for a in (x, contact, command, windows)]
        n = len(rows[0])
        for a, width, name in zip(rows, (N_STATE, N_CONTACT, N_COMMAND, N_WINDOWS),
                                  ("x", "contact", "command", "windows"), strict=True):
            if a.shape != (n, width):
                raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
        pv, cpv = (np.ascontiguousarray(a, dtype=float) for a in (p, cp))
        if pv.shape != (N_PARAMS,) or cpv.shape != (N_CP,):
            raise ValueError(f"p and cp must have shapes ({N_PARAMS},) and ({N_CP},), got {pv.shape}, {cpv.shape}")
        return rows, pv, cpv

    def inputs_jacobian(self, x, contact, command, windows, p, cp) -> np.ndarray:
        """dz/dx (n, N_IN, N_STATE) of n rows (arguments as `inputs`): each input's sensitivity to the
        state, the contact state, command and windows held."""
        rows, pv, cpv = self._rows(x, contact, command, windows, p, cp)
        J = np.empty((len(rows[0]), N_STATE, N_IN))  # CasADi's column-major (N_IN, N_STATE)
        err = self._lib.neural_inputs_jacobian_rows(ctypes.byref(self._work), ctypes.c_longlong(len(rows[0])),
                                                    *(a.ctypes.data_as(ctypes.c_void_p) for a in (*rows, pv, cpv)),
                                                    J.ctypes.data_as(ctypes.c_void_p))
        if err:
            raise RuntimeError("the neural step's generated Jacobian code reported an error")
        return J.transpose(0, 2, 1)

    def predict(self, z: np.ndarray) -> np.ndarray:
        """The network's outputs (n, N_OUT) for inputs z (n, N_IN), through the compiled network."""
        z = np.ascontiguousarray(z, dtype=float)
        if z.ndim != 2 or z.shape[1] != N_IN:
            raise ValueError(f"z must have shape (n, {N_IN}), got {z.shape}")
        y = np.empty((len(z), N_OUT))
        h0, h1 = (self._keep[n].ctypes.data_as(ctypes.c_void_p) for n in ("h0", "h1"))
        self._lib.neural_mlp_rows(ctypes.byref(self._net), h0, h1, ctypes.c_longlong(len(z)),
                                  z.ctypes.data_as(ctypes.c_void_p), y.ctypes.data_as(ctypes.c_void_p))
        return y

    def sample(self, x, contact, command, windows, p, cp):
        """One learned sample: (x_next (14,), contact_next (6,), F (4,), M (4,), info (6,)) from x (14,),
        contact (6,), command (20,), windows (32,), p (13,), cp (6,); ValueError for a sample's start
        outside the model's domain (`refusal`)."""
        rows, pv, cpv = self._rows(*(np.atleast_2d(np.asarray(a, dtype=float)) for a in (x, contact, command, windows)),
                                   p, cp)
        if len(rows[0]) != 1:
            raise ValueError(f"sample takes one state, got {len(rows[0])} rows")
        args = [*(r[0] for r in rows), pv, cpv]
        outs = [np.empty(n) for n in (N_STATE, N_CONTACT, N_FORCES, N_JOINTS, N_INFO)]
        fn = ctypes.cast(self.address, ctypes.CFUNCTYPE(ctypes.c_int, *([ctypes.c_void_p] * 12)))
        code = fn(self.state, *(a.ctypes.data for a in args), *(o.ctypes.data for o in outs))
        if code == compiled.DynamicsCode.OUT_OF_DOMAIN:
            raise ValueError(self.refusal())
        if code:
            raise RuntimeError("the neural step's generated code reported an error")
        return tuple(outs)


class NeuralSimulator:
    """A trained neural step as a simulator's dynamics: ``simulate(..., dynamics=model)`` runs it in
    the compiled loop in place of the physics (`compiled_dynamics`: one `NeuralStep` per robot).
    `network` the perceptron, `sample_dt` s the sample period it was trained on, `meta` what made it
    (data, settings, seeds; JSON-ready)."""

    def __init__(self, network: Network, sample_dt: float, meta: dict | None = None):
        self.network, self.sample_dt, self.meta = network, float(sample_dt), dict(meta or {})
        self._first: NeuralStep | None = None  # the step whose weights the others share

    def compiled_dynamics(self, sample_dt: float):
        """A fresh step (its own work arrays) as the loop's `bipedsym.sim.compiled.CompiledDynamics`;
        `sample_dt` s must be the model's own."""
        from bipedsym.sim.compiled import CompiledDynamics

        if abs(sample_dt - self.sample_dt) > 1e-12 * self.sample_dt:
            raise ValueError(f"sample_dt == {sample_dt} s, but this model steps {self.sample_dt} s samples")
        step = NeuralStep(self.network, self.sample_dt, weights_of=self._first)
        self._first = self._first or step
        return CompiledDynamics(step.address, step.state, keep=step, refusal=step.refusal)

    def trained_on(self) -> dict:
        """The body and ground the model learned ({"params": ..., "contact": ...} as their as_dict(), or
        {} for a model without that record): a run on others is refused (`simulate`)."""
        return {k: self.meta[k] for k in ("params", "contact") if isinstance(self.meta.get(k), dict)}

    def describe(self) -> dict:
        """What a trajectory's settings record of the dynamics that made it: the model's sizes, sample
        period, the SHA-256 of its weights, the version that trained it (its integrator and step_dt
        entries are the physics', unused by it)."""
        return {"name": "neural", "sizes": self.network.sizes, "sample_dt": self.sample_dt,
                "network_sha256": self.network.digest(), **{k: self.meta[k] for k in ("version",) if k in self.meta}}

    def save(self, folder: str | Path) -> Path:
        """Write the model folder: ``network.npz`` (float64 W0, b0, W1, ... and the normalisation) and
        the manifest ``neural_sim.json`` (format, sizes, inputs, outputs, sample_dt, meta, each file's
        SHA-256), manifest last (`bipedsym._io.write_folder`). Returns the manifest's path."""
        arrays: dict[str, np.ndarray] = {}
        for i, (W, b) in enumerate(self.network.weights):
            arrays[f"W{i}"], arrays[f"b{i}"] = W, b
        for name in ("z_mean", "z_scale", "y_mean", "y_scale", "z_low", "z_high"):
            arrays[name] = getattr(self.network, name)
        manifest = {"format": FORMAT, "sizes": self.network.sizes, "activation": "relu", "precision": "float32",
                    "inputs": list(INPUT_NAMES), "outputs": list(OUTPUT_NAMES), "sample_dt": self.sample_dt,
                    "meta": self.meta}
        return _io.write_folder(folder, {"network.npz": _io.npz_bytes(**arrays)}, MANIFEST, manifest)

    @classmethod
    def load(cls, folder: str | Path) -> NeuralSimulator:
        """The model `save` wrote; a ValueError naming the file for a folder of another format, other
        inputs or outputs, or a file that does not match the manifest."""
        what, remedy = "neural simulator", "run `make neural` again"
        _, meta = _io.read_manifest(folder, MANIFEST, what=what, remedy=remedy)
        where = Path(folder) / MANIFEST
        if meta.get("format") != FORMAT:
            raise ValueError(f"{where} has format {meta.get('format')!r}; this version reads {FORMAT!r}; {remedy}")
        for key, names in (("inputs", INPUT_NAMES), ("outputs", OUTPUT_NAMES)):
            if meta.get(key) != list(names):
                raise ValueError(f"{where} records other {key} than this version's {len(names)}; {remedy}")
        sample_dt = meta.get("sample_dt")
        if not (isinstance(sample_dt, float) and sample_dt > 0):
            raise ValueError(f"{where} sample_dt == {sample_dt!r}, must be a positive number of seconds; {remedy}")
        sizes = meta.get("sizes")
        if not (isinstance(sizes, list) and len(sizes) >= 2 and all(isinstance(n, int) and n > 0 for n in sizes)):
            raise ValueError(f"{where} sizes == {sizes!r}, must be a list of layer widths; {remedy}")
        raw = _io.read_listed(folder, MANIFEST, meta, "network.npz", what=what, remedy=remedy)
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as f:
                arrays = {k: np.asarray(f[k], dtype=float) for k in f.files}
            weights = tuple((arrays[f"W{i}"], arrays[f"b{i}"]) for i in range(len(sizes) - 1))
            network = Network(weights, *(arrays[k] for k in ("z_mean", "z_scale", "y_mean", "y_scale", "z_low",
                                                              "z_high")))
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{Path(folder) / 'network.npz'} does not hold the network {where} describes ({exc}); "
                             f"{remedy}") from None
        if network.sizes != sizes or not all(np.isfinite(W).all() and np.isfinite(b).all() for W, b in weights):
            raise ValueError(f"{Path(folder) / 'network.npz'}: layers {network.sizes} (or non-finite weights), "
                             f"{where} records {sizes}; {remedy}")
        return cls(network, sample_dt, meta.get("meta") if isinstance(meta.get("meta"), dict) else {})
