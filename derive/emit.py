"""Code emission: the derived expressions as a NumPy module and as serialized CasADi functions.

Both backends are emitted from the same common-subexpression elimination of the same SymPy
expressions, so they differ only in floating-point rounding. Nothing here depends on time, paths
or hash order, so emitting twice gives byte-identical files.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import sympy as sp
from sympy.printing.numpy import NumPyPrinter

from . import kinematics as kin
from . import lagrange
from .symbols import (
    COORDINATES,
    FORCES,
    KNOWN,
    LEG_TARGET,
    MOMENTS,
    PARAMETERS,
    REACH,
    F,
    M,
    leg_target,
    params,
    q,
    qd,
    qdd,
    reach,
)

GENERATOR = "derive (python -m derive)"

#: Inputs of the emitted functions, by name: (symbols, shape docstring).
INPUTS = {
    "q": (tuple(q), "(..., 7) generalised coordinates [x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R], m and rad"),
    "qd": (tuple(qd), "(..., 7) their time derivatives, m/s and rad/s"),
    "qdd": (tuple(qdd), "(..., 7) their second time derivatives, m/s^2 and rad/s^2 (regressor only)"),
    "M": (tuple(M), "(..., 4) joint moments [M_L1, M_R1, M_L2, M_R2], N m"),
    "F": (tuple(F), "(..., 4) tip forces [F_Lx, F_Ly, F_Rx, F_Ry], N"),
    "p": (tuple(params), f"(..., {len(params)}) body parameters {[e.name for e in PARAMETERS]}, SI units"),
    "k": (KNOWN, f"(..., {len(KNOWN)}) the regressor's known constants {[s.name for s in KNOWN]}, m and m/s^2"),
    "d": (tuple(leg_target), "(..., 2) a leg tip's place relative to the hip [d_x, d_y], m (leg_ik only)"),
    "reach": (tuple(reach), "(..., 2) the reach leg_ik clips to [reach_margin, reach_fraction], m and 1"),
}

#: The unit of each emitted function's output (the manifest's ``unit``; `bipedsym export` copies it).
#: Entries of a matrix or vector whose rows stand for different coordinates carry different units.
OUTPUT_UNITS = {
    "mass_matrix": "A[i, j]: kg where i and j are both positions (x0, y0), kg m where one is an angle, "
                   "kg m^2 where both are",
    "rhs": "N in the rows of x0, y0; N m in the rows of the angles",
    "foot_positions": "m",
    "foot_velocities": "m/s",
    "foot_jacobian": "1 (m/m) in the columns of x0, y0; m/rad in the columns of the angles",
    "joint_positions": "m",
    "center_of_mass": "m",
    "center_of_mass_velocity": "m/s",
    "kinetic_energy": "J",
    "potential_energy": "J",
    "energy": "J",
    "leg_ik": "rad",
    "regressor": "Y[i, j] theta[j] in N (rows x0, y0) or N m (rows of the angles); "
                 "theta's units in base_parameter_units",
    "regressor_known": "N in the rows of x0, y0; N m in the rows of the angles",
    "momentum_regressor": "Y_p[i, j] theta[j] in kg m/s (rows x0, y0) or kg m^2/s (rows of the angles)",
    "force_regressor": "Y_f[i, j] theta[j] in N (rows x0, y0) or N m (rows of the angles)",
    "base_parameters": "per entry, in base_parameter_units",
}


def _entries_of(name: str) -> list[dict[str, str]]:
    """The elements of input `name`: each one's symbol name, unit and meaning, in order."""
    by_name = {e.name: e for e in PARAMETERS}
    entries = {"q": COORDINATES, "qd": COORDINATES, "qdd": COORDINATES, "M": MOMENTS, "F": FORCES,
               "p": PARAMETERS, "k": tuple(by_name[s.name] for s in KNOWN), "d": LEG_TARGET, "reach": REACH}[name]
    suffix = {"qd": "/s", "qdd": "/s^2"}.get(name, "")
    prefix = {"qd": "rate of change of the ", "qdd": "second derivative of the "}.get(name, "")
    return [{"name": str(s), "unit": e.unit + suffix, "meaning": prefix + e.meaning}
            for s, e in zip(INPUTS[name][0], entries, strict=True)]


def arguments() -> dict[str, dict]:
    """Every input of the emitted functions, for the manifest: its doc, size and elements in order
    (for ``p``: the body parameters, the order `bipedsym.Params.as_array` gives them)."""
    return {name: {"doc": doc, "size": len(symbols), "elements": _entries_of(name)}
            for name, (symbols, doc) in INPUTS.items()}


#: The SI unit of each body parameter, as a SymPy product of base units (for `unit_of`).
_KG, _M, _S = sp.symbols("kg m s", positive=True)
_PARAMETER_UNITS = {"m": _M, "kg": _KG, "m/s^2": _M / _S**2, "kg m^2": _KG * _M**2}


def unit_of(expr: sp.Expr) -> str:
    """The unit of a polynomial in the body parameters, e.g. 'kg m^2' for I0 + 2*m1*r0**2; every term
    must have the same one."""
    units = {e.name: _PARAMETER_UNITS[e.unit] for e in PARAMETERS}
    found = set()
    for term in sp.Add.make_args(sp.expand(expr)):
        _, product = term.as_coeff_Mul()
        found.add(sp.powsimp(product.subs({s: units[s.name] for s in product.free_symbols})))
    if len(found) != 1:
        raise ValueError(f"{expr} mixes units {sorted(map(str, found))}")
    powers = found.pop().as_powers_dict()
    return " ".join(str(b) if e == 1 else f"{b}^{e}" for b in (_KG, _M, _S) if (e := powers.get(b, 0)))


@dataclass(frozen=True)
class Output:
    """One emitted function: its name, inputs, value (a SymPy matrix) and what it returns."""

    name: str
    inputs: tuple[str, ...]
    value: sp.Matrix
    doc: str
    result: str  # name of the CasADi function's output

    @property
    def shape(self) -> tuple[int, ...]:
        rows, cols = self.value.shape
        if (rows, cols) == (1, 1):
            return ()
        return (rows,) if cols == 1 else (rows, cols)


def outputs() -> list[Output]:
    """Every quantity the run time needs, in a fixed order."""
    Jt = lagrange.tip_jacobian()
    torso_top = kin.hip + kin.down(kin.theta_torso, -params[0])  # l0 up the torso from the hip
    points = [torso_top, kin.hip, kin.knee["L"], kin.tip["L"], kin.knee["R"], kin.tip["R"]]
    return [
        Output(
            "mass_matrix", ("q", "p"), lagrange.mass_matrix(), "A(q) of A q'' = b, shape (..., 7, 7), kg and kg m", "A"
        ),
        Output(
            "rhs",
            ("q", "qd", "M", "F", "p"),
            lagrange.rhs(),
            "b(q, q', M, F) of A q'' = b, shape (..., 7), N and N m",
            "b",
        ),
        Output("foot_positions", ("q", "p"), kin.tips, "leg tips [x_L, y_L, x_R, y_R], shape (..., 4), m", "tips"),
        Output(
            "foot_velocities",
            ("q", "qd", "p"),
            Jt * qd,
            "leg-tip velocities [xd_L, yd_L, xd_R, yd_R], shape (..., 4), m/s",
            "tips_d",
        ),
        Output(
            "foot_jacobian",
            ("q", "p"),
            Jt,
            "d[x_L, y_L, x_R, y_R]/dq, shape (..., 4, 7); F enters b as J^T F",
            "J",
        ),
        Output(
            "joint_positions",
            ("q", "p"),
            sp.Matrix([c for point in points for c in point]),
            "[torso top, hip, knee L, tip L, knee R, tip R] as (x, y) pairs, shape (..., 12), m",
            "points",
        ),
        Output(
            "center_of_mass",
            ("q", "p"),
            lagrange.center_of_mass(),
            "whole-robot centre of mass (x, y), shape (..., 2), m",
            "com",
        ),
        Output(
            "center_of_mass_velocity",
            ("q", "qd", "p"),
            lagrange.center_of_mass().jacobian(q) * qd,
            "velocity of the whole-robot centre of mass, shape (..., 2), m/s",
            "com_d",
        ),
        Output("kinetic_energy", ("q", "qd", "p"), sp.Matrix([lagrange.kinetic_energy()]), "T, shape (...), J", "T"),
        Output("potential_energy", ("q", "p"), sp.Matrix([lagrange.potential_energy()]), "V, shape (...), J", "V"),
        Output("energy", ("q", "qd", "p"), sp.Matrix([lagrange.energy()]), "T + V, shape (...), J", "E"),
        Output(
            "leg_ik",
            ("d", "p", "reach"),
            kin.leg_ik(),
            "[phi, gamma] that put a leg tip at d from the hip, shape (..., 2), rad: the thigh's world-frame "
            "forward angle (beta - alpha) and the knee flexion, the reach clipped to [|l1 - l2| + reach_margin, "
            "reach_fraction (l1 + l2)]",
            "phi_gamma",
        ),
    ]


def _cse(out: Output):
    entries = [(idx, e) for idx, e in _indexed(out) if e != 0]
    replacements, reduced = sp.cse([e for _, e in entries], symbols=sp.numbered_symbols("_c"), optimizations="basic")
    return replacements, [(idx, r) for (idx, _), r in zip(entries, reduced, strict=True)]


def _indexed(out: Output):
    """(index, expression) pairs; for symmetric A only the upper triangle."""
    rows, cols = out.value.shape
    symmetric = out.name == "mass_matrix"
    for i in range(rows):
        for j in range(cols):
            if symmetric and j < i:
                continue
            idx = (i, j) if len(out.shape) == 2 else ((i,) if out.shape else ())
            yield idx, out.value[i, j]


def header(comment: str, inputs_digest: str) -> str:
    return (
        f"{comment} GENERATED FILE - DO NOT EDIT.\n"
        f"{comment} Written by {GENERATOR} from derive/*.py (sha256 {inputs_digest[:16]}),\n"
        f"{comment} SymPy {sp.__version__}, CasADi {ca.__version__}. Regenerate with `make derive`.\n"
    )


def inputs_digest(derive_dir: Path) -> str:
    """Hash of the derivation's sources, so a generated file names the exact inputs it came from."""
    h = hashlib.sha256()
    for path in sorted(derive_dir.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


_printer = NumPyPrinter({"fully_qualified_modules": False, "allow_unknown_functions": False})


def numpy_module(outs: list[Output], digest: str, constants: dict[str, tuple[str, ...]] | None = None) -> str:
    """Source of `generated/numpy_model.py`: one vectorised function per output, and after the
    symbol-table tuples any further named tuples of strings in `constants`."""
    lines = [
        header("#", digest).rstrip("\n"),
        '"""Equations of motion of the five-link biped, as plain NumPy (no SymPy at run time).',
        "",
        "Every function broadcasts over leading axes of its inputs. Inputs:",
        "",
    ]
    for name, (_, doc) in INPUTS.items():
        lines.append(f"- {name}: {doc}")
    lines += [
        '"""',
        "",
        "from functools import reduce",
        "",
        "import numpy as np",
        "from numpy import arccos, arctan2, cos, maximum, minimum, sin, sqrt",
        "",
        f"COORDINATES = {tuple(e.name for e in COORDINATES)!r}",
        f"MOMENTS = {tuple(e.name for e in MOMENTS)!r}",
        f"FORCES = {tuple(e.name for e in FORCES)!r}",
        f"PARAMETERS = {tuple(e.name for e in PARAMETERS)!r}",
        *(f"{name} = {tuple(value)!r}" for name, value in (constants or {}).items()),
        "",
        "",
        "def _unstack(a):",
        "    return tuple(np.moveaxis(a, -1, 0))",
        "",
    ]
    for out in outs:
        replacements, entries = _cse(out)
        args = ", ".join(out.inputs)
        lines += ["", f"def {out.name}({args}):", f'    """{out.doc}."""']
        for name in out.inputs:
            symbols = INPUTS[name][0]
            lines.append(f"    {', '.join(map(str, symbols))}, = _unstack({name})")
        batch = ", ".join(f"{name}.shape[:-1]" for name in out.inputs)
        lines.append(f"    out = np.zeros(np.broadcast_shapes({batch}) + {out.shape!r})")
        for sym, expr in replacements:
            lines.append(f"    {sym} = {_printer.doprint(expr)}")
        for idx, expr in entries:
            sub = ", ".join(["..."] + [str(i) for i in idx])
            lines.append(f"    out[{sub}] = {_printer.doprint(expr)}")
            if out.name == "mass_matrix" and idx[0] != idx[1]:
                lines.append(f"    out[..., {idx[1]}, {idx[0]}] = out[..., {idx[0]}, {idx[1]}]")
        lines.append("    return out")
    lines.append("")
    return "\n".join(lines) + "\n"


def casadi_functions(outs: list[Output]) -> dict[str, ca.Function]:
    """One SX Function per output, with named inputs (q, qd, M, F, p) and one named output."""
    sx = {name: ca.SX.sym(name, len(symbols)) for name, (symbols, _) in INPUTS.items()}
    functions = {}
    for out in outs:
        replacements, entries = _cse(out)
        env = {}
        for name in out.inputs:
            for k, s in enumerate(INPUTS[name][0]):
                env[s] = sx[name][k]
        for sym, expr in replacements:
            env[sym] = _to_casadi(expr, env)
        rows, cols = out.value.shape
        value = ca.SX.zeros(rows, cols)
        for idx, expr in entries:
            i, j = (*idx, 0, 0)[:2]
            v = _to_casadi(expr, env)
            value[i, j] = v
            if out.name == "mass_matrix" and i != j:
                value[j, i] = v
        inputs = [sx[n] for n in out.inputs]
        functions[out.name] = ca.Function(out.name, inputs, [value], list(out.inputs), [out.result])
    return functions


_CASADI_FUNCS = {sp.sin: ca.sin, sp.cos: ca.cos, sp.acos: ca.acos, sp.Abs: ca.fabs}
#: n-ary SymPy functions, folded left to right into CasADi's binary ones.
_CASADI_FOLDS = {sp.Min: ca.fmin, sp.Max: ca.fmax, sp.atan2: ca.atan2}


def _to_casadi(expr: sp.Expr, env: dict):
    """Translate a SymPy expression into CasADi SX, reusing already-translated subexpressions."""
    if expr in env:
        return env[expr]
    if expr.is_Number:
        return float(expr)
    if expr.is_Add:
        args = [_to_casadi(a, env) for a in expr.args]
        total = args[0]
        for a in args[1:]:
            total = total + a
        return total
    if expr.is_Mul:
        args = [_to_casadi(a, env) for a in expr.args]
        total = args[0]
        for a in args[1:]:
            total = total * a
        return total
    if expr.is_Pow:
        base, exponent = expr.args
        if exponent == 2:
            b = _to_casadi(base, env)
            return b * b
        return _to_casadi(base, env) ** float(exponent)
    if expr.func in _CASADI_FUNCS:
        return _CASADI_FUNCS[expr.func](_to_casadi(expr.args[0], env))
    if expr.func in _CASADI_FOLDS:
        args = [_to_casadi(a, env) for a in expr.args]
        total = args[0]
        for a in args[1:]:
            total = _CASADI_FOLDS[expr.func](total, a)
        return total
    raise TypeError(f"no CasADi translation for {expr.func} in {expr}")


# -- the CasADi functions as Python source ----------------------------------------------------------------

#: How each SX operation of the functions is written back in Python: CasADi folds ``x + x`` into
#: OP_TWICE and ``x * x`` into OP_SQ when it builds them, so writing them so rebuilds the same operation.
_SX_BINARY = {ca.OP_ADD: "{} + {}", ca.OP_SUB: "{} - {}", ca.OP_MUL: "{} * {}", ca.OP_DIV: "{} / {}",
              ca.OP_FMIN: "ca.fmin({}, {})", ca.OP_FMAX: "ca.fmax({}, {})", ca.OP_ATAN2: "ca.atan2({}, {})"}
_SX_UNARY = {ca.OP_TWICE: "{0} + {0}", ca.OP_SQ: "{0} * {0}", ca.OP_NEG: "-{0}", ca.OP_SIN: "ca.sin({0})",
             ca.OP_COS: "ca.cos({0})", ca.OP_SQRT: "ca.sqrt({0})", ca.OP_INV: "1 / {0}", ca.OP_FABS: "ca.fabs({0})",
             ca.OP_ACOS: "ca.acos({0})"}


def _sx_function_source(f: ca.Function) -> list[str]:
    """The lines of one Python function that rebuilds the SX function `f` operation by operation, in
    `f`'s own order (its instruction list): the rebuilt function is `f`'s algorithm, so CasADi
    generates the same C from it and it computes the same bits."""
    names_in, names_out = f.name_in(), f.name_out()
    lines = [f"def {f.name()}() -> ca.Function:",
             f'    """{f.name()}({", ".join(names_in)}) -> {", ".join(names_out)}, as an SX function."""']
    lines.append("    a = [" + ", ".join(f"ca.SX.sym({n!r}, {f.size1_in(i)})" for i, n in enumerate(names_in)) + "]")
    outs = [ca.SX.zeros(f.sparsity_out(i)).shape for i in range(f.n_out())]
    lines += [f"    o{i} = ca.SX.zeros({r}, {c})" for i, (r, c) in enumerate(outs)]
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"    w{o[0]} = a[{i[0]}][{i[1]}]")
        elif op == ca.OP_OUTPUT:
            rows, cols = f.sparsity_out(o[0]).get_triplet()
            lines.append(f"    o{o[0]}[{rows[o[1]]}, {cols[o[1]]}] = w{i[0]}")
        elif op == ca.OP_CONST:
            lines.append(f"    w{o[0]} = ca.SX({f.instruction_constant(k)!r})")
        elif op in _SX_BINARY:
            lines.append(f"    w{o[0]} = " + _SX_BINARY[op].format(f"w{i[0]}", f"w{i[1]}"))
        elif op in _SX_UNARY:
            lines.append(f"    w{o[0]} = " + _SX_UNARY[op].format(f"w{i[0]}"))
        else:  # pragma: no cover - an operation the derivation does not produce today
            raise TypeError(f"{f.name()}: no Python form for the CasADi operation {op}")
    outputs = ", ".join(f"o{i}" for i in range(f.n_out()))
    lines.append(f"    return ca.Function({f.name()!r}, a, [{outputs}], {names_in!r}, {names_out!r})")
    return lines


def casadi_module(functions: dict[str, ca.Function], digest: str) -> str:
    """Source of `generated/casadi_model.py`: each CasADi function of `casadi_functions` as a Python
    function that rebuilds it from CasADi's SX operations, so that any CasADi release with SX loads
    them (the binary ``.casadi`` files of generated/casadi/ need the release that wrote them)."""
    lines = [
        header("#", digest).rstrip("\n"),
        '"""The CasADi functions of the five-link biped, rebuilt from their SX operations (no SymPy, and',
        "no binary file, at run time): `bipedsym.model.backends.casadi_function` calls these. Each is",
        "operation for operation the function serialized in generated/casadi/NAME.casadi.",
        '"""',
        "",
        "import casadi as ca",
        "",
        f"FUNCTIONS = {tuple(functions)!r}",
    ]
    for f in functions.values():
        lines += ["", "", *_sx_function_source(f)]
    return "\n".join(lines) + "\n"
